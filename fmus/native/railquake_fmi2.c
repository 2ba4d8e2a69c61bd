/* railquake's FMI 2.0 co-simulation export layer.
 *
 * The binary inside the railquake units' FMUs, in place of pythonfmu's stock
 * one.  It runs the unit's pythonfmu slave (a fmus.base.VectorSlave) in the
 * Python of the process, as the stock binary does, with one difference where
 * it matters: fmi2GetReal/SetReal/GetInteger/SetInteger hand the slave the
 * value references and the values as buffers over the caller's arrays
 * (memoryviews that numpy wraps without a copy), through the slave's
 * get_real_into(vr, out, lo, hi) / set_real_from(vr, values, lo, hi) and
 * the Integer pair, not as Python lists of one object per value (vr None:
 * the references are the run lo, ..., hi - 1, call_buffers).
 *
 * Python: the layer needs the CPython major.minor it was compiled against
 * (RQ_PY_VERSION).  In a process that runs another Python, fmi2Instantiate
 * logs one line and returns NULL.  Where the process has no Python yet (a C
 * host), the layer initializes the one it was linked with and never
 * finalizes it (finalizing an interpreter with numpy loaded is not safe).
 *
 * Errors: a Python exception in the slave is fmi2Error, with the slave's
 * message through the FMI logger (warnings and errors are always logged;
 * other messages when logging is on).  Messages are passed as the logger's
 * format with '%' doubled, as FMI 2.0 defines the message argument.
 *
 * The FMI 2.0 types and signatures below are written from the FMI 2.0.x
 * standard (section 2.1 and 4.2).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <ctype.h>
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------- FMI 2.0 types */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum {
    fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated
} fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))
#define STR2(x) #x
#define STR(x) STR2(x)
#define RQ_PY_VERSION STR(PY_MAJOR_VERSION) "." STR(PY_MINOR_VERSION)

/* ------------------------------------------------------------- one instance */
typedef struct {
    char *name;
    fmi2CallbackFunctions cb;
    int logging_on;
    char **categories; /* fmi2SetDebugLogging's list (none: all) */
    size_t n_categories;
    PyObject *cls, *slave, *queue;
    int buffers;       /* the slave has the buffer methods */
    PyObject *strings; /* the bytes objects behind fmi2GetString's last answer */
    char *resources;
    int visible;
    long long *refs;   /* the value references widened for numpy's indexing */
    size_t n_refs;
    double time;       /* the last communication point reached */
} Unit;

/* method names, interned once (under the GIL) */
static PyObject *s_get_real_into, *s_set_real_from, *s_get_integer_into, *s_set_integer_from,
    *s_get_real, *s_set_real, *s_get_integer, *s_set_integer, *s_get_boolean, *s_set_boolean,
    *s_get_string, *s_set_string, *s_release, *s_do_step, *s_fmi_logged, *s_msg, *s_status,
    *s_category;

static pthread_mutex_t init_lock = PTHREAD_MUTEX_INITIALIZER;

/* ------------------------------------------------------------- logging */
static void log_raw(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                    const char *category, const char *msg)
{
    if (cb == NULL || cb->logger == NULL)
        return;
    size_t n = strlen(msg), extra = 0;
    for (size_t i = 0; i < n; i++)
        extra += msg[i] == '%';
    char *fmt = malloc(n + extra + 1);
    if (fmt == NULL)
        return;
    char *o = fmt;
    for (size_t i = 0; i < n; i++) {
        *o++ = msg[i];
        if (msg[i] == '%')
            *o++ = '%';
    }
    *o = '\0';
    cb->logger(cb->componentEnvironment, name ? name : "", status, category, fmt);
    free(fmt);
}

static int wanted(const Unit *u, fmi2Status status, const char *category)
{
    if (status >= fmi2Warning)
        return 1;
    if (!u->logging_on)
        return 0;
    if (u->n_categories == 0)
        return 1;
    for (size_t i = 0; i < u->n_categories; i++)
        if (category && strcmp(u->categories[i], category) == 0)
            return 1;
    return 0;
}

static void log_unit(const Unit *u, fmi2Status status, const char *category, const char *msg)
{
    if (wanted(u, status, category))
        log_raw(&u->cb, u->name, status, category, msg);
}

/* The slave's queued messages (pythonfmu's LogMsg: status, category, msg) to
 * the FMI logger, then the queue emptied.  Needs the GIL. */
static void drain(Unit *u)
{
    if (u->queue == NULL || !PyList_Check(u->queue))
        return;
    Py_ssize_t n = PyList_GET_SIZE(u->queue);
    if (n == 0)
        return;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = PyList_GET_ITEM(u->queue, i);
        PyObject *msg = PyObject_GetAttr(m, s_msg);
        PyObject *st = PyObject_GetAttr(m, s_status);
        PyObject *cat = PyObject_GetAttr(m, s_category);
        long status = st ? PyLong_AsLong(st) : fmi2OK;
        const char *text = (msg && PyUnicode_Check(msg)) ? PyUnicode_AsUTF8(msg) : NULL;
        const char *category = (cat && PyUnicode_Check(cat)) ? PyUnicode_AsUTF8(cat) : NULL;
        if (PyErr_Occurred())
            PyErr_Clear();
        if (status < fmi2OK || status > fmi2Pending)
            status = fmi2Error;
        log_unit(u, (fmi2Status)status, category, text ? text : "(a message that is not text)");
        Py_XDECREF(msg);
        Py_XDECREF(st);
        Py_XDECREF(cat);
    }
    if (PyList_SetSlice(u->queue, 0, n, NULL) < 0)
        PyErr_Clear();
}

/* The pending Python exception as one logged fmi2Error line (unless the
 * slave logged it already: an exception with fmi_logged = True), cleared. */
static fmi2Status failed(Unit *u, const char *what)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    drain(u);
    int logged = 0;
    if (value != NULL) {
        PyObject *flag = PyObject_GetAttr(value, s_fmi_logged);
        logged = flag != NULL && PyObject_IsTrue(flag) == 1;
        Py_XDECREF(flag);
        PyErr_Clear();
    }
    if (!logged) {
        PyObject *text = value ? PyObject_Str(value) : NULL;
        const char *t = text ? PyUnicode_AsUTF8(text) : NULL;
        const char *tn = type ? ((PyTypeObject *)type)->tp_name : "error";
        if (t == NULL)
            PyErr_Clear();
        size_t len = strlen(what) + strlen(tn) + (t ? strlen(t) : 0) + 8;
        char *line = malloc(len);
        if (line != NULL) {
            snprintf(line, len, "%s: %s: %s", what, tn, t ? t : "");
            log_unit(u, fmi2Error, "logStatusError", line);
            free(line);
        }
        Py_XDECREF(text);
    }
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    return fmi2Error;
}

/* ------------------------------------------------------------- Python */
static int intern_names(void)
{
#define NAME(var, s) if ((var = PyUnicode_InternFromString(s)) == NULL) return -1
    if (s_release != NULL)
        return 0;
    NAME(s_get_real_into, "get_real_into");
    NAME(s_set_real_from, "set_real_from");
    NAME(s_get_integer_into, "get_integer_into");
    NAME(s_set_integer_from, "set_integer_from");
    NAME(s_get_real, "get_real");
    NAME(s_set_real, "set_real");
    NAME(s_get_integer, "get_integer");
    NAME(s_set_integer, "set_integer");
    NAME(s_get_boolean, "get_boolean");
    NAME(s_set_boolean, "set_boolean");
    NAME(s_get_string, "get_string");
    NAME(s_set_string, "set_string");
    NAME(s_do_step, "do_step");
    NAME(s_fmi_logged, "fmi_logged");
    NAME(s_msg, "msg");
    NAME(s_status, "status");
    NAME(s_category, "category");
    NAME(s_release, "release");
#undef NAME
    return 0;
}

/* The process's Python: the version this layer was compiled for, initialized
 * (by us if nobody did).  0 and one logged line if not. */
static int python_ready(const fmi2CallbackFunctions *cb, const char *name)
{
    const char *(*version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
#ifdef RQ_LINKED_LIBPYTHON
    if (version == NULL)
        version = Py_GetVersion; /* the libpython this layer was linked with */
#endif
    if (version == NULL) {
        log_raw(cb, name, fmi2Error, "logStatusError",
                "railquake FMU: no Python in this process; the unit needs CPython "
                RQ_PY_VERSION " (load it from that Python, or preload its libpython)");
        return 0;
    }
    const char *v = version();
    size_t n = strlen(RQ_PY_VERSION);
    if (strncmp(v, RQ_PY_VERSION, n) != 0 || isdigit((unsigned char)v[n])) {
        char line[512];
        char running[32];
        size_t k = strcspn(v, " ");
        snprintf(running, sizeof running, "%.*s", (int)(k < 31 ? k : 31), v);
        snprintf(line, sizeof line,
                 "railquake FMU: this unit's FMI layer was compiled for CPython " RQ_PY_VERSION
                 " and the process runs Python %s: load it from Python " RQ_PY_VERSION
                 " or rebuild it with this Python (railquake build-fmus)", running);
        log_raw(cb, name, fmi2Error, "logStatusError", line);
        return 0;
    }
    pthread_mutex_lock(&init_lock);
    if (!Py_IsInitialized()) {
#ifdef RQ_LIBPYTHON
        /* a host without Python loaded ours as this library's dependency, in
         * its local scope: extension modules (numpy) need it global */
        dlopen(RQ_LIBPYTHON, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
#endif
        Py_InitializeEx(0);
        PyEval_SaveThread(); /* the GIL is taken per call (PyGILState_Ensure) */
    }
    pthread_mutex_unlock(&init_lock);
    return 1;
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    c = tolower(c);
    return (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
}

/* A file URI (file:///p, file:/p, file://localhost/p) or a plain path, with
 * %XX decoded, as a malloc'd path. */
static char *resource_path(const char *uri)
{
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0)
        p += 16;
    else if (strncmp(p, "file://", 7) == 0)
        p += 7;
    else if (strncmp(p, "file:", 5) == 0)
        p += 5;
    char *out = malloc(strlen(p) + 1), *o = out;
    if (out == NULL)
        return NULL;
    for (; *p; p++) {
        int a, b;
        if (*p == '%' && (a = hexval(p[1])) >= 0 && (b = hexval(p[2])) >= 0) {
            *o++ = (char)(a * 16 + b);
            p += 2;
        } else {
            *o++ = *p;
        }
    }
    *o = '\0';
    size_t n = strlen(out);
    while (n > 1 && out[n - 1] == '/')
        out[--n] = '\0';
    return out;
}

/* The first line of resources/<file>, malloc'd (NULL if unreadable). */
static char *first_line(const char *dir, const char *file)
{
    size_t n = strlen(dir) + strlen(file) + 2;
    char *path = malloc(n);
    if (path == NULL)
        return NULL;
    snprintf(path, n, "%s/%s", dir, file);
    FILE *f = fopen(path, "r");
    free(path);
    if (f == NULL)
        return NULL;
    char buf[512];
    char *line = fgets(buf, sizeof buf, f) ? strdup(buf) : NULL;
    fclose(f);
    if (line != NULL)
        line[strcspn(line, "\r\n")] = '\0';
    return line;
}

/* The slave class: resources/slavemodule.txt names the module (pythonfmu's
 * file), resources/slaveclass.txt the class (written by fmus.build). */
static PyObject *slave_class(const char *resources)
{
    char *module = first_line(resources, "slavemodule.txt");
    char *name = first_line(resources, "slaveclass.txt");
    PyObject *cls = NULL;
    if (module == NULL || name == NULL) {
        PyErr_Format(PyExc_FileNotFoundError,
                     "%s has no slavemodule.txt or slaveclass.txt", resources);
    } else {
        PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
        PyObject *dir = PyUnicode_DecodeFSDefault(resources);
        if (sys_path != NULL && dir != NULL && PySequence_Contains(sys_path, dir) == 0)
            PyList_Insert(sys_path, 0, dir);
        Py_XDECREF(dir);
        PyObject *mod = PyErr_Occurred() ? NULL : PyImport_ImportModule(module);
        if (mod != NULL) {
            cls = PyObject_GetAttrString(mod, name);
            Py_DECREF(mod);
        }
    }
    free(module);
    free(name);
    return cls;
}

static void free_unit(Unit *u)
{
    if (u == NULL)
        return;
    Py_XDECREF(u->slave);
    Py_XDECREF(u->cls);
    Py_XDECREF(u->queue);
    Py_XDECREF(u->strings);
    for (size_t i = 0; i < u->n_categories; i++)
        free(u->categories[i]);
    free(u->categories);
    free(u->name);
    free(u->resources);
    free(u->refs);
    free(u);
}

/* A new slave object of u's class (fmi2Instantiate, fmi2Reset); 0 on success
 * with the GIL held. */
static int new_slave(Unit *u)
{
    PyObject *args = PyTuple_New(0);
    PyObject *kw = Py_BuildValue("{s:s,s:s,s:O}", "instance_name", u->name, "resources",
                                 u->resources, "visible", u->visible ? Py_True : Py_False);
    PyObject *slave = (args && kw) ? PyObject_Call(u->cls, args, kw) : NULL;
    Py_XDECREF(args);
    Py_XDECREF(kw);
    PyObject *queue = slave ? PyObject_CallMethod(slave, "_get_log_queue", NULL) : NULL;
    if (queue == NULL) {
        Py_XDECREF(slave);
        return -1;
    }
    Py_XDECREF(u->slave);
    Py_XDECREF(u->queue);
    u->slave = slave;
    u->queue = queue;
    u->buffers = PyObject_HasAttr(slave, s_get_real_into)
        && PyObject_HasAttr(slave, s_set_real_from)
        && PyObject_HasAttr(slave, s_get_integer_into)
        && PyObject_HasAttr(slave, s_set_integer_from);
    return 0;
}

/* ------------------------------------------------------------- buffers */
/* A memoryview over n bytes of the caller's memory.  p may be NULL when n is
 * 0 (an empty call). */
static PyObject *view(const void *p, size_t n, int flags)
{
    static char empty[8];
    return PyMemoryView_FromMemory(n ? (char *)p : empty, (Py_ssize_t)n, flags);
}

/* Release a view after the call: a slave that kept an array over the
 * caller's memory is an error (the memory is the caller's after the call). */
static int release(PyObject *mv)
{
    if (mv == NULL)
        return 0;
    PyObject *r = PyObject_CallMethodNoArgs(mv, s_release);
    Py_DECREF(mv);
    if (r == NULL)
        return -1;
    Py_DECREF(r);
    return 0;
}

/* slave.<method>(vr, values, lo, hi) with vr and values as buffers and lo,
 * hi the smallest reference and one past the largest (0, 0 for none); 0 on
 * success.  The value references arrive as 64-bit integers (numpy's index
 * type: indexing with 32-bit ones costs it a conversion of every index,
 * more than this loop), in a buffer of the instance's; lo and hi come out
 * of the same loop (numpy's min and max cost microseconds a call).  Where
 * the references are one run lo, lo + 1, ..., hi - 1 in this order (a
 * master's block of variables declared one after the other; is_run), vr is
 * None and no reference is copied: the slave copies a slice, not a gather
 * by index. */
static int is_run(const fmi2ValueReference *vr, size_t nvr)
{
    /* vr[i] == vr[0] + i for every i: the differences or-ed together, four
     * at a time (no branch per value; 64-bit, so a run cannot wrap) */
    unsigned long long acc = 0, v0 = vr[0];
    size_t i = 0;
    for (; i + 4 <= nvr; i += 4)
        acc |= (vr[i] ^ (v0 + i)) | (vr[i + 1] ^ (v0 + i + 1)) | (vr[i + 2] ^ (v0 + i + 2))
            | (vr[i + 3] ^ (v0 + i + 3));
    for (; i < nvr; i++)
        acc |= vr[i] ^ (v0 + i);
    return acc == 0;
}

static int call_buffers(Unit *u, PyObject *method, const fmi2ValueReference *vr, size_t nvr,
                        const void *values, size_t itemsize, int writable)
{
    fmi2ValueReference lo = nvr ? vr[0] : 0, hi = nvr ? vr[nvr - 1] : 0;
    int run = nvr && is_run(vr, nvr);
    PyObject *a = NULL;
    if (run) {
        Py_INCREF(Py_None);
        a = Py_None;
    } else {
        if (nvr > u->n_refs) {
            long long *grown = realloc(u->refs, nvr * sizeof(long long));
            if (grown == NULL) {
                PyErr_NoMemory();
                return -1;
            }
            u->refs = grown;
            u->n_refs = nvr;
        }
        for (size_t i = 0; i < nvr; i++) {
            fmi2ValueReference x = vr[i];
            u->refs[i] = x;
            lo = x < lo ? x : lo;
            hi = x > hi ? x : hi;
        }
        a = view(u->refs, nvr * sizeof(long long), PyBUF_READ);
    }
    PyObject *b = view(values, nvr * itemsize, writable ? PyBUF_WRITE : PyBUF_READ);
    PyObject *pl = PyLong_FromUnsignedLong(lo);
    PyObject *ph = PyLong_FromUnsignedLongLong(nvr ? (unsigned long long)hi + 1 : 0);
    PyObject *r = NULL;
    if (a != NULL && b != NULL && pl != NULL && ph != NULL)
        r = PyObject_CallMethodObjArgs(u->slave, method, a, b, pl, ph, NULL);
    Py_XDECREF(pl);
    Py_XDECREF(ph);
    int ok = r != NULL;
    Py_XDECREF(r);
    if (a == Py_None) {
        Py_DECREF(a);
        a = NULL;
    }
    if (ok) {
        if (release(a) < 0 || release(b) < 0)
            ok = 0;
    } else {
        /* keep the slave's exception; the views go without release */
        Py_XDECREF(a);
        Py_XDECREF(b);
    }
    return ok ? 0 : -1;
}

static PyObject *vr_list(const fmi2ValueReference *vr, size_t nvr)
{
    PyObject *l = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; l != NULL && i < nvr; i++) {
        PyObject *x = PyLong_FromUnsignedLong(vr[i]);
        if (x == NULL) {
            Py_CLEAR(l);
            break;
        }
        PyList_SET_ITEM(l, (Py_ssize_t)i, x);
    }
    return l;
}

/* slave.<method>(vrs) -> a sequence of nvr values, each through conv. */
static int call_get_list(Unit *u, PyObject *method, const fmi2ValueReference *vr, size_t nvr,
                         int (*conv)(PyObject *, void *, size_t), void *out)
{
    PyObject *l = vr_list(vr, nvr);
    PyObject *r = l ? PyObject_CallMethodObjArgs(u->slave, method, l, NULL) : NULL;
    Py_XDECREF(l);
    if (r == NULL)
        return -1;
    PyObject *seq = PySequence_Fast(r, "the slave's get_* must return a sequence");
    Py_DECREF(r);
    if (seq == NULL)
        return -1;
    int ok = PySequence_Fast_GET_SIZE(seq) == (Py_ssize_t)nvr;
    if (!ok)
        PyErr_Format(PyExc_ValueError, "the slave returned %zd values for %zu references",
                     PySequence_Fast_GET_SIZE(seq), nvr);
    for (size_t i = 0; ok && i < nvr; i++)
        ok = conv(PySequence_Fast_GET_ITEM(seq, (Py_ssize_t)i), out, i) == 0;
    Py_DECREF(seq);
    return ok ? 0 : -1;
}

static int conv_real(PyObject *o, void *out, size_t i)
{
    double d = PyFloat_AsDouble(o);
    ((fmi2Real *)out)[i] = d;
    return (d == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int conv_int(PyObject *o, void *out, size_t i)
{
    long v = PyLong_AsLong(o);
    ((fmi2Integer *)out)[i] = (fmi2Integer)v;
    return (v == -1 && PyErr_Occurred()) ? -1 : 0;
}

static int conv_bool(PyObject *o, void *out, size_t i)
{
    int v = PyObject_IsTrue(o);
    ((fmi2Boolean *)out)[i] = v > 0;
    return v < 0 ? -1 : 0;
}

/* slave.<method>(vrs, values) with values a list made by make. */
static int call_set_list(Unit *u, PyObject *method, const fmi2ValueReference *vr, size_t nvr,
                         PyObject *(*make)(const void *, size_t), const void *values)
{
    PyObject *l = vr_list(vr, nvr);
    PyObject *v = PyList_New((Py_ssize_t)nvr);
    int ok = l != NULL && v != NULL;
    for (size_t i = 0; ok && i < nvr; i++) {
        PyObject *x = make(values, i);
        ok = x != NULL;
        if (ok)
            PyList_SET_ITEM(v, (Py_ssize_t)i, x);
    }
    PyObject *r = ok ? PyObject_CallMethodObjArgs(u->slave, method, l, v, NULL) : NULL;
    Py_XDECREF(l);
    Py_XDECREF(v);
    Py_XDECREF(r);
    return r != NULL ? 0 : -1;
}

static PyObject *make_real(const void *v, size_t i) { return PyFloat_FromDouble(((const fmi2Real *)v)[i]); }
static PyObject *make_int(const void *v, size_t i) { return PyLong_FromLong(((const fmi2Integer *)v)[i]); }
static PyObject *make_bool(const void *v, size_t i) { return PyBool_FromLong(((const fmi2Boolean *)v)[i]); }
static PyObject *make_str(const void *v, size_t i)
{
    const char *s = ((const fmi2String *)v)[i];
    return PyUnicode_DecodeUTF8(s ? s : "", (Py_ssize_t)strlen(s ? s : ""), "replace");
}

/* ------------------------------------------------------------- entry */
#define UNIT(c) Unit *u = (Unit *)(c); if (u == NULL) return fmi2Error
#define ENTER PyGILState_STATE gil_ = PyGILState_Ensure()
#define LEAVE(status) do { fmi2Status s_ = (status); drain(u); PyGILState_Release(gil_); return s_; } while (0)

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    (void)fmuGUID;
    if (fmuType != fmi2CoSimulation) {
        log_raw(functions, instanceName, fmi2Error, "logStatusError",
                "railquake FMU: co-simulation only (fmi2CoSimulation)");
        return NULL;
    }
    if (fmuResourceLocation == NULL) {
        log_raw(functions, instanceName, fmi2Error, "logStatusError",
                "railquake FMU: no resource location");
        return NULL;
    }
    if (!python_ready(functions, instanceName))
        return NULL;
    Unit *u = calloc(1, sizeof(Unit));
    if (u == NULL)
        return NULL;
    u->resources = resource_path(fmuResourceLocation);
    u->name = strdup(instanceName ? instanceName : "");
    if (u->resources == NULL || u->name == NULL) {
        free(u->resources);
        free(u->name);
        free(u);
        return NULL;
    }
    if (functions != NULL)
        u->cb = *functions;
    u->logging_on = loggingOn == 1;
    u->visible = visible == 1;
    PyGILState_STATE gil = PyGILState_Ensure();
    int ok = intern_names() == 0 && (u->cls = slave_class(u->resources)) != NULL
        && new_slave(u) == 0;
    if (!ok) {
        failed(u, "fmi2Instantiate");
        free_unit(u);
        u = NULL;
    } else {
        drain(u);
    }
    PyGILState_Release(gil);
    return u;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    if (c == NULL)
        return;
    PyGILState_STATE gil = PyGILState_Ensure();
    free_unit((Unit *)c);
    PyGILState_Release(gil);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    UNIT(c);
    for (size_t i = 0; i < u->n_categories; i++)
        free(u->categories[i]);
    free(u->categories);
    u->categories = NULL;
    u->n_categories = 0;
    u->logging_on = loggingOn == 1;
    if (nCategories > 0 && categories != NULL) {
        u->categories = calloc(nCategories, sizeof(char *));
        if (u->categories == NULL)
            return fmi2Error;
        for (size_t i = 0; i < nCategories; i++)
            if (categories[i] != NULL)
                u->categories[u->n_categories++] = strdup(categories[i]);
    }
    return fmi2OK;
}

/* slave.<name>() with the usual status handling */
static fmi2Status call(Unit *u, const char *name)
{
    ENTER;
    PyObject *r = PyObject_CallMethod(u->slave, name, NULL);
    if (r == NULL)
        LEAVE(failed(u, name));
    Py_DECREF(r);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    UNIT(c);
    u->time = startTime;
    ENTER;
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : (Py_INCREF(Py_None), Py_None);
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : (Py_INCREF(Py_None), Py_None);
    PyObject *r = (stop && tol) ? PyObject_CallMethod(u->slave, "setup_experiment", "(dOO)",
                                                      startTime, stop, tol) : NULL;
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    if (r == NULL)
        LEAVE(failed(u, "fmi2SetupExperiment"));
    Py_DECREF(r);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    UNIT(c);
    return call(u, "enter_initialization_mode");
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    UNIT(c);
    return call(u, "exit_initialization_mode");
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    UNIT(c);
    return call(u, "terminate");
}

/* pythonfmu's meaning: a new slave object, as after fmi2Instantiate */
EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    UNIT(c);
    ENTER;
    if (new_slave(u) < 0)
        LEAVE(failed(u, "fmi2Reset"));
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    UNIT(c);
    ENTER;
    PyObject *t = PyFloat_FromDouble(currentCommunicationPoint);
    PyObject *h = PyFloat_FromDouble(communicationStepSize);
    PyObject *r = (t && h) ? PyObject_CallMethodObjArgs(u->slave, s_do_step, t, h, NULL) : NULL;
    Py_XDECREF(t);
    Py_XDECREF(h);
    if (r == NULL)
        LEAVE(failed(u, "fmi2DoStep"));
    int ok = PyObject_IsTrue(r);
    Py_DECREF(r);
    if (ok < 0)
        LEAVE(failed(u, "fmi2DoStep"));
    if (!ok)
        LEAVE(fmi2Discard);
    u->time = currentCommunicationPoint + communicationStepSize;
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    UNIT(c);
    log_unit(u, fmi2Error, "logStatusError", "railquake FMU: fmi2CancelStep is not supported");
    return fmi2Error;
}

/* ------------------------------------------------------------- values */
EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[])
{
    UNIT(c);
    ENTER;
    int r = u->buffers ? call_buffers(u, s_get_real_into, vr, nvr, value, sizeof(fmi2Real), 1)
                       : call_get_list(u, s_get_real, vr, nvr, conv_real, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2GetReal"));
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[])
{
    UNIT(c);
    ENTER;
    int r = u->buffers ? call_buffers(u, s_set_real_from, vr, nvr, value, sizeof(fmi2Real), 0)
                       : call_set_list(u, s_set_real, vr, nvr, make_real, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2SetReal"));
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Integer value[])
{
    UNIT(c);
    ENTER;
    int r = u->buffers
        ? call_buffers(u, s_get_integer_into, vr, nvr, value, sizeof(fmi2Integer), 1)
        : call_get_list(u, s_get_integer, vr, nvr, conv_int, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2GetInteger"));
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[])
{
    UNIT(c);
    ENTER;
    int r = u->buffers
        ? call_buffers(u, s_set_integer_from, vr, nvr, value, sizeof(fmi2Integer), 0)
        : call_set_list(u, s_set_integer, vr, nvr, make_int, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2SetInteger"));
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Boolean value[])
{
    UNIT(c);
    ENTER;
    int r = call_get_list(u, s_get_boolean, vr, nvr, conv_bool, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2GetBoolean"));
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[])
{
    UNIT(c);
    ENTER;
    int r = call_set_list(u, s_set_boolean, vr, nvr, make_bool, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2SetBoolean"));
}

/* The strings stay valid until the next fmi2GetString of this instance (FMI
 * 2.0: until the next call of the instance; longer does no harm). */
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                fmi2String value[])
{
    UNIT(c);
    ENTER;
    PyObject *l = vr_list(vr, nvr);
    PyObject *r = l ? PyObject_CallMethodObjArgs(u->slave, s_get_string, l, NULL) : NULL;
    Py_XDECREF(l);
    PyObject *seq = r ? PySequence_Fast(r, "get_string must return a sequence") : NULL;
    Py_XDECREF(r);
    if (seq == NULL)
        LEAVE(failed(u, "fmi2GetString"));
    if (PySequence_Fast_GET_SIZE(seq) != (Py_ssize_t)nvr) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "the slave returned another number of strings");
        LEAVE(failed(u, "fmi2GetString"));
    }
    PyObject *keep = PyList_New((Py_ssize_t)nvr);
    int ok = keep != NULL;
    for (size_t i = 0; ok && i < nvr; i++) {
        PyObject *b = PyUnicode_AsUTF8String(PySequence_Fast_GET_ITEM(seq, (Py_ssize_t)i));
        ok = b != NULL;
        if (ok) {
            PyList_SET_ITEM(keep, (Py_ssize_t)i, b);
            value[i] = PyBytes_AS_STRING(b);
        }
    }
    Py_DECREF(seq);
    if (!ok) {
        Py_XDECREF(keep);
        LEAVE(failed(u, "fmi2GetString"));
    }
    Py_XDECREF(u->strings);
    u->strings = keep;
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[])
{
    UNIT(c);
    ENTER;
    int r = call_set_list(u, s_set_string, vr, nvr, make_str, value);
    LEAVE(r == 0 ? fmi2OK : failed(u, "fmi2SetString"));
}

/* ------------------------------------------------------------- state */
/* An fmi2FMUstate is the Python object of the slave's _get_fmu_state. */
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    UNIT(c);
    if (state == NULL)
        return fmi2Error;
    ENTER;
    PyObject *s = PyObject_CallMethod(u->slave, "_get_fmu_state", NULL);
    if (s == NULL)
        LEAVE(failed(u, "fmi2GetFMUstate"));
    Py_XDECREF((PyObject *)*state);
    *state = s;
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    UNIT(c);
    if (state == NULL)
        return fmi2Error;
    ENTER;
    PyObject *r = PyObject_CallMethod(u->slave, "_set_fmu_state", "(O)", (PyObject *)state);
    if (r == NULL)
        LEAVE(failed(u, "fmi2SetFMUstate"));
    Py_DECREF(r);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    UNIT(c);
    if (state == NULL || *state == NULL)
        return fmi2OK;
    ENTER;
    Py_DECREF((PyObject *)*state);
    *state = NULL;
    LEAVE(fmi2OK);
}

/* the state's bytes (slave class's _fmu_state_to_bytes), a new reference */
static PyObject *state_bytes(Unit *u, fmi2FMUstate state)
{
    PyObject *b = PyObject_CallMethod(u->cls, "_fmu_state_to_bytes", "(O)", (PyObject *)state);
    if (b != NULL && !PyBytes_Check(b)) {
        Py_DECREF(b);
        PyErr_SetString(PyExc_TypeError, "_fmu_state_to_bytes must return bytes");
        return NULL;
    }
    return b;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    UNIT(c);
    if (state == NULL || size == NULL)
        return fmi2Error;
    ENTER;
    PyObject *b = state_bytes(u, state);
    if (b == NULL)
        LEAVE(failed(u, "fmi2SerializedFMUstateSize"));
    *size = (size_t)PyBytes_GET_SIZE(b);
    Py_DECREF(b);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state,
                                        fmi2Byte serializedState[], size_t size)
{
    UNIT(c);
    if (state == NULL || (serializedState == NULL && size > 0))
        return fmi2Error;
    ENTER;
    PyObject *b = state_bytes(u, state);
    if (b == NULL)
        LEAVE(failed(u, "fmi2SerializeFMUstate"));
    if ((size_t)PyBytes_GET_SIZE(b) != size) {
        Py_DECREF(b);
        PyErr_SetString(PyExc_ValueError, "the buffer is not the serialized state's size");
        LEAVE(failed(u, "fmi2SerializeFMUstate"));
    }
    memcpy(serializedState, PyBytes_AS_STRING(b), size);
    Py_DECREF(b);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *state)
{
    UNIT(c);
    if (state == NULL || (serializedState == NULL && size > 0))
        return fmi2Error;
    ENTER;
    PyObject *b = PyBytes_FromStringAndSize(size ? serializedState : "", (Py_ssize_t)size);
    PyObject *s = b ? PyObject_CallMethod(u->cls, "_fmu_state_from_bytes", "(O)", b) : NULL;
    Py_XDECREF(b);
    if (s == NULL)
        LEAVE(failed(u, "fmi2DeSerializeFMUstate"));
    Py_XDECREF((PyObject *)*state);
    *state = s;
    LEAVE(fmi2OK);
}

/* ------------------------------------------------------------- not supported */
static fmi2Status unsupported(fmi2Component c, const char *what)
{
    UNIT(c);
    char line[160];
    snprintf(line, sizeof line, "railquake FMU: %s is not supported", what);
    log_unit(u, fmi2Error, "logStatusError", line);
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[],
                                               size_t na, const fmi2ValueReference b[],
                                               size_t nb, const fmi2Real d[], fmi2Real o[])
{
    (void)a; (void)na; (void)b; (void)nb; (void)d; (void)o;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStatus");
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    UNIT(c);
    if (s == fmi2LastSuccessfulTime && value != NULL) {
        *value = u->time;
        return fmi2OK;
    }
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Integer *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Boolean *value)
{
    UNIT(c);
    if (s == fmi2Terminated && value != NULL) {
        *value = 0;
        return fmi2OK;
    }
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                      fmi2String *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
