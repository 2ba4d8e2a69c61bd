"""A vectorized pythonfmu slave: every variable lives in a numpy array indexed
by value reference, so get/set never loop over variables in Python.

Our compiled FMI layer (fmus.native) calls ``get_real_into(vr, out)`` and
``set_real_from(vr, values)`` (likewise for Integer) with buffers over the
caller's arrays: one numpy gather/scatter each, no Python object per value.
pythonfmu 0.7's stock binary, the fallback, calls ``get_real(vrs: list) ->
list`` and ``set_real(vrs, values)`` (likewise for Integer and String), the
same gather/scatter behind a list conversion.  A serialized FMU state is
data (JSON and .npz, ``state_to_bytes``), never a pickle.
The ScalarVariable objects pythonfmu needs for the modelDescription, and
the declarations of a lane block's variables (``LaneRows``), are only
created when the FMU is built (``to_xml``), so instantiating a unit with
10^5 variables costs no per-variable Python either.  ``to_xml``
also adds what pythonfmu does not write: units (UnitDefinitions) and the
InitialUnknowns of calculated parameters.

Outputs are computed on demand, per group (``output_group``): a ``get``
after a ``set`` or a step computes the groups it reads, once, so outputs with
direct feedthrough reflect the latest inputs.  ``inputs_fresh`` tells the
units whether an input was set since the last step (so the inputs belong to
the current instant) or not (a master that reads outputs right after
fmi2DoStep, before it sets the new inputs: the units then evaluate the
feedthrough with their own extrapolation of the inputs).  Reading an output
never changes the unit's trajectory.

Parameters set in initialization mode (FMI 2.0 allows it for fixed
parameters) are honoured: the unit builds its model again before it next
computes anything.
"""
from __future__ import annotations

import bisect
import functools
import io
import json
import os
import types
from collections import OrderedDict
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu import Integer, Real, String

from .common import scenario_params
from .interface import lane as lane_name
from .protocol import PARAMETERS, overrides, start_value

C, V, I = Fmi2Causality, Fmi2Variability, Fmi2Initial
CONFIG = "railquake_fmu.json"


class Var:
    __slots__ = ("name", "kind", "causality", "variability", "initial", "unit", "start",
                 "description")

    def __init__(self, name, kind, causality, variability, initial, unit, start, description):
        self.name, self.kind, self.causality = name, kind, causality
        self.variability, self.initial, self.unit = variability, initial, unit
        self.start, self.description = start, description


class LaneRows:
    """Real variables declared by ``lane_block``, consecutive references:
    per name a row of ``lanes`` variables, lane fastest, alike (``like``)
    but for the name and the row's unit.  Their Vars are made only when the
    FMU is built (``vars``): a quick unit of 449 lanes declares up to
    153 904 variables when it is first instantiated in a process, and a
    Var for each took about a second in all."""

    __slots__ = ("names", "lanes", "like", "units")

    def __init__(self, names, lanes: int, like: Var):
        self.names, self.lanes, self.like = list(names), lanes, like
        self.units = [like.unit] * len(self.names)  # per row (set_unit)

    def __len__(self) -> int:
        return len(self.names) * self.lanes

    def vars(self):
        v = self.like
        for name, unit in zip(self.names, self.units):
            for lane in range(self.lanes):
                yield Var(lane_name(name, lane, self.lanes), v.kind, v.causality,
                          v.variability, v.initial, unit, v.start, v.description)


def _initial(causality, initial):
    """A variable's initial attribute: outputs start known (exact) unless
    said otherwise, as fmpy requires without InitialUnknowns."""
    return I.exact if initial is None and causality == C.output else initial


def _span(v) -> tuple:
    """(smallest, one past the largest) of the references v; (0, 0) if none."""
    return (int(v.min()), int(v.max()) + 1) if len(v) else (0, 0)


def run_of(idx) -> slice | None:
    """slice(lo, hi) if the indices ``idx`` (any shape, in C order) are lo,
    lo + 1, ..., hi - 1, else None."""
    v = np.ravel(idx)
    if len(v) == 0 or not np.array_equal(v, np.arange(v[0], v[0] + len(v))):
        return None
    return slice(int(v[0]), int(v[0]) + len(v))


def block_view(values: np.ndarray, idx) -> np.ndarray:
    """values[idx] as a view of values, the shape of idx, for a block whose
    references are a run (``run_of``; VectorSlave.lane_block declares one):
    a unit reads its inputs there without a copy and writes its outputs by
    slice.  The value array is allocated once per instance, so a view made
    in build() stays valid."""
    run = run_of(idx)
    if run is None:
        raise ValueError("the variables of a block are not contiguous")
    return values[run].reshape(np.shape(idx))


class Slots:
    """Variables at indices ``idx`` (any shape) of a values array: read as a
    view of it and written through one where they are a run (``run_of``: a
    lane block declared in one go), else by index.  A view is valid until
    the next set; a caller does not keep it."""

    __slots__ = ("idx", "run", "shape")

    def __init__(self, idx):
        self.idx = np.asarray(idx)
        self.run, self.shape = run_of(self.idx), self.idx.shape

    def read(self, values) -> np.ndarray:
        return values[self.idx] if self.run is None else values[self.run].reshape(self.shape)

    def write(self, values, x) -> None:
        if self.run is None:
            values[self.idx] = x
        else:
            values[self.run].reshape(self.shape)[...] = x


class SlaveError(RuntimeError):
    """An error of the unit's model, already logged (``fmi_logged``: our
    FMI layer does not log it a second time)."""

    fmi_logged = True


class VectorSlave(Fmi2Slave):
    """Base of the three units.  Subclasses declare variables in __init__
    (``real``/``integer``/``string``, ``output_group``) and implement
    ``build``, ``initial_state`` and ``advance``."""

    author = "railquake"
    license = "MIT"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _declared_once(cls, cls.__dict__["__init__"])

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.config = read_config(self.resources)
        self.lanes = int(self.config.get("lanes", 1))
        # per type its declarations in reference order: a Var, or LaneRows
        # for many; _count: the references given
        self._decl = {"real": [], "int": [], "str": []}
        self._count = {"real": 0, "int": 0, "str": 0}
        self._index = {}  # name -> (type, reference) of the variables declared one by one
        self._first: list = []  # the first reference of each Real declaration (_entry_at)
        self._r = self._i = None
        self._s: list = []
        self._groups: list = []  # (lo, hi, compute) of output index ranges
        self._dirty: set = set()
        self._phase = "instantiated"
        self._rebuild = False  # a parameter was set in initialization mode
        self.inputs_set = False  # an input has been set at all
        self.inputs_fresh = True  # an input was set since the last step (or no step yet)

    # ---------------------------------------------------------------- declare
    def real(self, name, causality, variability=V.continuous, initial=None, unit=None,
             start=0.0, description=None) -> int:
        return self._declare("real", name, causality, variability, initial, unit,
                             float(start), description)

    def integer(self, name, causality, variability=V.fixed, initial=None, start=0,
                description=None) -> int:
        return self._declare("int", name, causality, variability, initial, None, int(start),
                             description)

    def string(self, name, causality, variability=V.fixed, start="", description=None) -> int:
        return self._declare("str", name, causality, variability, None, None, str(start),
                             description)

    def _declare(self, kind, name, causality, variability, initial, unit, start, desc):
        i = self._count[kind]
        self._index[name] = (kind, i)
        self._decl[kind].append(Var(name, kind, causality, variability,
                                    _initial(causality, initial), unit, start, desc))
        self._count[kind] = i + 1
        return i

    def set_unit(self, indices, unit) -> None:
        """The unit of the Real variables at ``indices`` (any shape), as the
        modelDescription gives it: variables declared one by one, or whole
        rows of a lane block."""
        idx = np.ravel(indices)
        while len(idx):
            entry, lo = self._entry_at(int(idx[0]))
            if isinstance(entry, Var):
                entry.unit, idx = unit, idx[1:]
                continue
            L, first = entry.lanes, int(idx[0]) - lo
            rows = min(len(idx), len(entry) - first) // L  # whole rows from idx[0]
            if first % L or rows == 0 or run_of(idx[:rows * L]) is None:
                raise ValueError("a unit is set for whole rows of a lane block")
            entry.units[first // L:first // L + rows] = [unit] * rows
            idx = idx[rows * L:]

    def _entry_at(self, i: int):
        """The Real declaration holding reference i, and its first reference."""
        decl = self._decl["real"]
        if len(self._first) != len(decl):  # (declared since: the first references anew)
            self._first = np.cumsum([0] + [1 if isinstance(e, Var) else len(e)
                                           for e in decl[:-1]]).tolist()
        k = bisect.bisect_right(self._first, i) - 1
        if not 0 <= i < self._count["real"]:
            raise IndexError(f"no Real variable {i}")
        return decl[k], self._first[k]

    def lane_block(self, names, causality, variability=V.continuous, initial=None, unit=None,
                   start=0.0, description=None) -> np.ndarray:
        """Declare a Real per (name, lane), lane fastest; returns indices
        (len(names), lanes), a run.  (As ``real`` for each, declared as one
        LaneRows: the Vars are made only for the modelDescription.)"""
        lo = self._count["real"]
        rows = LaneRows(names, self.lanes, Var(None, "real", causality, variability,
                                               _initial(causality, initial), unit,
                                               float(start), description))
        self._decl["real"].append(rows)
        self._count["real"] = lo + len(rows)
        return np.arange(lo, lo + len(rows)).reshape(len(rows.names), self.lanes)

    def parameters(self, kind: str, p0: dict, text: str, ground: bool = True) -> None:
        """Declare the unit's parameters of the protocol (fmus.protocol:
        PARAMETERS[kind]) with start values from the build scenario p0 (TOML
        ``text``); ``ground`` False: without those of the ground input (a
        vehicle that takes none, UnitParameter.ground)."""
        self.kind = kind
        declare = {"real": lambda n, par, v: self.real(n, C.parameter, V.fixed, unit=par.unit,
                                                       start=v, description=par.description),
                   "int": lambda n, par, v: self.integer(n, C.parameter, start=v,
                                                         description=par.description),
                   "str": lambda n, par, v: self.string(n, C.parameter, start=v,
                                                        description=par.description)}
        self.lane_params = {}
        for par in PARAMETERS[kind]:
            if par.ground and not ground:
                continue
            v = start_value(par, p0, text)
            if par.per_lane:
                self.lane_params[par.name] = np.array(
                    [declare[par.kind](lane_name(par.name, l, self.lanes), par, v)
                     for l in range(self.lanes)])
            else:
                declare[par.kind](par.name, par, v)

    def parameter(self, name: str):
        """The current value of a (scalar) variable by name."""
        kind, i = self._index[name]
        return {"real": lambda: float(self._r[i]), "int": lambda: int(self._i[i]),
                "str": lambda: self._s[i]}[kind]()

    def lane_parameter(self, name: str) -> np.ndarray:
        """The current values of a per-lane Integer parameter, (lanes,)."""
        return self._i[self.lane_params[name]].copy()

    def scenario_params(self, extra: dict | None = None) -> dict:
        """The resolved parameters the unit builds its model from: its
        ``scenario`` text with its scalar parameters (and ``extra``
        {(section, key): value}) as overrides."""
        over = overrides(self.kind, self.parameter)
        over.update(extra or {})
        return scenario_params(self.parameter("scenario"), over)

    def output_group(self, indices, compute) -> None:
        """Outputs at ``indices`` (a contiguous range of Real indices) are
        computed by ``compute()`` when first read after a change."""
        idx = np.asarray(indices).ravel()
        self._groups.append((int(idx.min()), int(idx.max()) + 1, compute))

    def finish_declarations(self) -> None:
        """Allocate the arrays (call at the end of the subclass __init__)."""
        self._r = self._column("real", lambda v: v.start, float)
        self._i = self._column("int", lambda v: v.start, np.int64)
        self._s = [v.start for v in self._decl["str"]]
        self._nr, self._ni = len(self._r), len(self._i)
        is_ = lambda kind, c: self._column(kind, lambda v: v.causality == c, bool)
        self._input_r = is_("real", C.input)
        self._inputs_upto = np.concatenate([[0], np.cumsum(self._input_r)])
        self._param = {k: is_(k, C.parameter) for k in ("real", "int", "str")}

    def _column(self, kind: str, of, dtype) -> np.ndarray:
        """``of(var)`` of every variable of a type, in reference order (a
        lane block's from its ``like``)."""
        parts = [np.full(1 if isinstance(e, Var) else len(e),
                         of(e if isinstance(e, Var) else e.like), dtype=dtype)
                 for e in self._decl[kind]]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)

    def declared(self, kind: str) -> list:
        """The Vars of a type in reference order, lane blocks' made now."""
        out = []
        for e in self._decl[kind]:
            if isinstance(e, Var):
                out.append(e)
            else:
                out.extend(e.vars())
        return out

    def idx(self, name: str) -> int:
        return self._index[name][1]

    # ---------------------------------------------------------------- get/set
    # Our compiled FMI layer (fmus.native) calls the *_into / *_from methods
    # with the value references (64-bit integers) and the values as buffers
    # over the caller's arrays, valid during the call only: nothing here
    # keeps them; lo and hi are the smallest reference and one past the
    # largest (0, 0 for none).  ``vr`` None: the references are the run lo,
    # lo + 1, ..., hi - 1 in this order (a master's block of variables
    # declared one after the other), copied as a slice, not gathered.
    # pythonfmu's stock binary calls the list methods below.
    def get_real_into(self, vr, out, lo: int, hi: int) -> None:
        self._refresh_range(lo, hi)
        o = np.frombuffer(out, dtype=np.float64)
        if vr is None:
            o[...] = self._r[self._real_run(lo, hi)]
        else:
            o[...] = self._r[np.frombuffer(vr, dtype=np.intp)]

    def set_real_from(self, vr, values, lo: int, hi: int) -> None:
        v = self._real_run(lo, hi) if vr is None else np.frombuffer(vr, dtype=np.intp)
        self._set_real(v, np.frombuffer(values, dtype=np.float64), lo, hi)

    def get_integer_into(self, vr, out, lo: int, hi: int) -> None:
        o = np.frombuffer(out, dtype=np.int32)
        o[...] = self._i[self._int_index(self._run(vr, lo, hi), lo, hi)]

    def set_integer_from(self, vr, values, lo: int, hi: int) -> None:
        self._set_integer(self._run(vr, lo, hi), np.frombuffer(values, dtype=np.int32), lo, hi)

    def _real_run(self, lo: int, hi: int) -> slice:
        """The Real variables lo, ..., hi - 1 (a run of references) as a slice."""
        if hi > self._nr:
            raise IndexError("a value reference that is not a Real variable")
        return slice(lo, hi)

    @staticmethod
    def _run(vr, lo: int, hi: int) -> np.ndarray:
        """The references of a call (``vr`` None: the run lo, ..., hi - 1)."""
        return np.arange(lo, hi, dtype=np.intp) if vr is None else np.frombuffer(vr, dtype=np.intp)

    def get_real(self, vrs):
        v = np.asarray(vrs, dtype=np.intp)
        self._refresh_range(*_span(v))
        return self._r[v].tolist()

    def _refresh_range(self, lo: int, hi: int) -> None:
        """Compute the stale output groups that references in [lo, hi) read."""
        self._rebuild_if_needed()
        if self._dirty and self._phase in ("initialization", "running") and lo < hi:
            # in declaration order, each group at most once: a group brought
            # up to date by another (compute_group) is not computed again (in
            # initialization mode a computation can be an iteration step, so
            # the number of them must not depend on the set's order)
            for g in self._groups:
                if g in self._dirty and g[0] < hi and lo < g[1]:
                    self._dirty.discard(g)
                    g[2]()

    def _changed(self) -> None:
        self._dirty = set(self._groups)

    def compute_group(self, compute) -> None:
        """Bring the output group computed by ``compute`` up to date (for an
        output computed from another group's values)."""
        for g in list(self._dirty):
            if g[2] == compute:
                self._dirty.discard(g)
                compute()

    def set_real(self, vrs, values):
        v = np.asarray(vrs, dtype=np.intp)
        self._set_real(v, values, *_span(v))

    def _set_real(self, v, values, lo: int, hi: int) -> None:
        """``v``: the references (an index array, or the slice of a run)."""
        self._r[v] = values  # an unknown reference raises IndexError
        if self._sets_input(v, lo, hi):
            self.inputs_set = self.inputs_fresh = True
        self._set_parameters("real", v)

    def _sets_input(self, v, lo: int, hi: int) -> bool:
        """Whether the Real references ``v`` (valid ones, in [lo, hi); a
        slice: all of them) include an input: from the count of inputs below
        each reference where [lo, hi) holds only inputs or none (the master's
        sets) or ``v`` is all of [lo, hi), else by looking at each."""
        inputs = self._inputs_upto[hi] - self._inputs_upto[lo] if lo < hi else 0
        if inputs == 0:
            return False
        if inputs == hi - lo or isinstance(v, slice):
            return True
        return bool(np.take(self._input_r, v, mode="clip").any())

    def _int_index(self, vrs, lo: int, hi: int) -> np.ndarray:
        """Positions in the Integer array of value references ``vrs``, all in
        [lo, hi)."""
        if lo < hi and (lo < self._nr or hi > self._nr + self._ni):
            raise IndexError("a value reference that is not an Integer variable")
        return np.asarray(vrs, dtype=np.intp) - self._nr

    def get_integer(self, vrs):
        v = np.asarray(vrs, dtype=np.intp)
        return self._i[self._int_index(v, *_span(v))].tolist()

    def set_integer(self, vrs, values):
        v = np.asarray(vrs, dtype=np.intp)
        self._set_integer(v, values, *_span(v))

    def _set_integer(self, vrs, values, lo: int, hi: int) -> None:
        v = self._int_index(vrs, lo, hi)
        self._i[v] = values
        self._set_parameters("int", v)

    def get_string(self, vrs):
        off = self._nr + self._ni
        return [self._s[v - off] for v in vrs]

    def set_string(self, vrs, values):
        off = self._nr + self._ni
        for v, s in zip(vrs, values):
            self._s[v - off] = s
        self._set_parameters("str", np.asarray(vrs, dtype=np.intp) - off)

    def _set_parameters(self, kind, idx) -> None:
        """After a set: outputs are stale; a parameter set in initialization
        mode means the model must be built again."""
        if self._phase == "initialization" and self._param[kind][idx].any():
            self._rebuild = True
        self._changed()

    def _rebuild_if_needed(self) -> None:
        if self._rebuild and self._phase == "initialization":
            self._rebuild = False
            self._guard(self.build)
            self._changed()

    def get_boolean(self, vrs):
        raise TypeError("railquake units have no Boolean variables")

    def set_boolean(self, vrs, values):
        raise TypeError("railquake units have no Boolean variables")

    # ---------------------------------------------------------------- lifecycle
    def enter_initialization_mode(self):
        self._guard(self.build)
        self._phase = "initialization"
        self._changed()

    def exit_initialization_mode(self):
        self._rebuild_if_needed()
        self._guard(self.initial_state)
        self._phase = "running"
        self._changed()

    def do_step(self, current_time, step_size):
        ok = self._guard(lambda: self.advance(current_time, step_size))
        self.inputs_fresh = False
        self._changed()
        return ok

    def _guard(self, fn) -> bool:
        """Run fn; an exception becomes one logged error line (fmi2Error)."""
        try:
            fn()
            return True
        except Exception as e:  # noqa: BLE001 - the FMI boundary
            msg = f"{self.__class__.__name__}: {type(e).__name__}: {e}"
            self.log(msg, Fmi2Status.error)
            raise SlaveError(msg) from e

    # hooks
    def build(self):
        pass

    def initial_state(self):
        pass

    def advance(self, t, h):
        raise NotImplementedError

    # ---------------------------------------------------------------- state
    def _get_fmu_state(self):
        return {"r": self._r.copy(), "i": self._i.copy(), "s": list(self._s),
                "phase": self._phase, "inputs": (self.inputs_set, self.inputs_fresh),
                "extra": self.extra_state()}

    def _set_fmu_state(self, state):
        self._r[:] = state["r"]
        self._i[:] = state["i"]
        self._s[:] = state["s"]
        self._phase = state["phase"]
        self.inputs_set, self.inputs_fresh = state["inputs"]
        self.restore_extra_state(state["extra"])
        self._changed()

    def extra_state(self):
        return None

    def restore_extra_state(self, extra):
        pass

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        return state_from_bytes(data)

    # ---------------------------------------------------------------- XML
    def to_xml(self, model_options=dict()):
        """Build time: materialize the variables, then add units and the
        InitialUnknowns of calculated parameters to pythonfmu's XML."""
        self.vars = OrderedDict()
        vr = 0
        units = set()
        declared = {kind: self.declared(kind) for kind in ("real", "int", "str")}
        for kind, cls in (("real", Real), ("int", Integer), ("str", String)):
            for v in declared[kind]:
                if v.unit in ("-", ""):
                    v.unit = None  # dimensionless
                kw = dict(causality=v.causality, variability=v.variability,
                          description=v.description)
                if v.initial is not None:
                    kw["initial"] = v.initial
                sv = cls(v.name, **kw)
                sv.value_reference = vr
                self.vars[vr] = sv
                vr += 1
                if v.unit:
                    units.add(v.unit)
        root = super().to_xml(model_options)
        unit_of = {v.name: v.unit for v in declared["real"] if v.unit}
        for sv in root.iter("ScalarVariable"):
            u = unit_of.get(sv.get("name"))
            real = sv.find("Real")
            if u and real is not None:
                real.set("unit", u)
        if units:
            ud = Element("UnitDefinitions")
            for u in sorted(units):
                ud.append(_unit_element(u))
            pos = list(root).index(root.find("CoSimulation")) + 1
            root.insert(pos, ud)
        for sv in root.iter("ScalarVariable"):
            string = sv.find("String")
            if string is not None and string.get("start"):
                string.set("start", protect_whitespace(string.get("start")))
        calc = [i + 1 for i, sv in enumerate(root.iter("ScalarVariable"))
                if sv.get("causality") == "calculatedParameter"]
        if calc:
            structure = root.find("ModelStructure")
            init = SubElement(structure, "InitialUnknowns")
            for i in calc:
                SubElement(init, "Unknown", attrib={"index": str(i)})
        return root


# Newlines, tabs and carriage returns in an attribute value must be written as
# character references, or an XML parser normalizes them to spaces (XML 1.0
# section 3.3.3): the scenario TOML would lose its line structure.  pythonfmu
# serializes with minidom, which writes them raw, so to_xml marks them with
# private-use characters and the build replaces those by references.
_WHITESPACE = {"\n": ("\ue00a", "&#10;"), "\r": ("\ue00d", "&#13;"), "\t": ("\ue009", "&#9;")}


def protect_whitespace(text: str) -> str:
    if any(mark in text for mark, _ in _WHITESPACE.values()):
        raise ValueError("a string start value contains a private-use marker character")
    for ch, (mark, _) in _WHITESPACE.items():
        text = text.replace(ch, mark)
    return text


def reference_whitespace(xml: str) -> str:
    """The serialized modelDescription with the marks of protect_whitespace
    as character references."""
    for mark, ref in _WHITESPACE.values():
        xml = xml.replace(mark, ref)
    return xml


_BASE = {"m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "rad": {"rad": 1},
         "N": {"kg": 1, "m": 1, "s": -2}}
_SPECIAL = {"g": ({"m": 1, "s": -2}, 9.81), "km/h": ({"m": 1, "s": -1}, 1 / 3.6)}


def _exponents(name: str):
    """SI base-unit exponents and factor of a unit such as 'N.m.s/rad' or
    'm/s2' (tokens joined by '.', one '/', trailing digit = power)."""
    if name in _SPECIAL:
        return _SPECIAL[name]
    out: dict = {}
    num, _, den = name.partition("/")
    for sign, part in ((1, num), (-1, den)):
        for tok in filter(None, part.split(".")):
            power = 1
            if tok[-1].isdigit():
                tok, power = tok[:-1], int(tok[-1])
            for b, e in _BASE[tok].items():
                out[b] = out.get(b, 0) + sign * power * e
    return out, 1.0


def _unit_element(name: str) -> Element:
    """<Unit name=...><BaseUnit .../></Unit> with its SI exponents."""
    exps, factor = _exponents(name)
    attrib = {k: str(v) for k, v in exps.items() if v}
    if factor != 1.0:
        attrib["factor"] = repr(factor)
    u = Element("Unit", attrib={"name": name})
    SubElement(u, "BaseUnit", attrib=attrib)
    return u


# ---------------------------------------------------------------- FMU state as data
# A serialized FMU state is data, never code: the state's tree (dicts, lists,
# tuples, numbers, strings, None) as JSON and its numpy arrays in an .npz
# archive read with allow_pickle=False.  A blob from elsewhere can at worst
# be refused (fmi2Error) or restore a wrong state; it cannot run anything.
STATE_MAGIC = b"railquake FMU state 1\n"
_TREE = "tree"


def state_to_bytes(state) -> bytes:
    arrays: dict = {}
    tree = json.dumps(_pack(state, arrays), allow_nan=True).encode("utf-8")
    buf = io.BytesIO()
    buf.write(STATE_MAGIC)
    np.savez(buf, **{_TREE: np.frombuffer(tree, dtype=np.uint8)}, **arrays)
    return buf.getvalue()


def state_from_bytes(data: bytes):
    data = bytes(data)
    if not data.startswith(STATE_MAGIC):
        raise ValueError("not a railquake FMU state (serialized by another unit or tool)")
    with np.load(io.BytesIO(data[len(STATE_MAGIC):]), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    tree = json.loads(arrays.pop(_TREE).tobytes().decode("utf-8"))
    return _unpack(tree, arrays)


def _pack(x, arrays: dict):
    if isinstance(x, np.ndarray):
        if x.dtype.hasobject:
            raise TypeError("an FMU state array of Python objects")
        name = f"a{len(arrays)}"
        arrays[name] = x
        return {"$a": name}
    if isinstance(x, np.generic):
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    if isinstance(x, tuple):
        return {"$t": [_pack(v, arrays) for v in x]}
    if isinstance(x, list):
        return [_pack(v, arrays) for v in x]
    if isinstance(x, dict):
        if all(isinstance(k, str) and not k.startswith("$") for k in x):
            return {k: _pack(v, arrays) for k, v in x.items()}
        return {"$d": [[_pack(k, arrays), _pack(v, arrays)] for k, v in x.items()]}
    raise TypeError(f"an FMU state holds a {type(x).__name__}, not data")


def _unpack(x, arrays: dict):
    if isinstance(x, list):
        return [_unpack(v, arrays) for v in x]
    if not isinstance(x, dict):
        return x
    if len(x) == 1 and "$a" in x:
        return arrays[x["$a"]]
    if len(x) == 1 and "$t" in x:
        return tuple(_unpack(v, arrays) for v in x["$t"])
    if len(x) == 1 and "$d" in x:
        return {_key(_unpack(k, arrays)): _unpack(v, arrays) for k, v in x["$d"]}
    return {k: _unpack(v, arrays) for k, v in x.items()}


def _key(k):
    return tuple(k) if isinstance(k, list) else k


# The declarations of a unit depend on its class and its configuration only
# (the resources' railquake_fmu.json): the first instance of a process makes
# them (some 1300 variables per lane on the paper train), later instances of
# the same unit take a copy of the result.  One entry per class.
_DECLARED: dict = {}
_PER_INSTANCE = ("instance_name", "resources", "visible", "log_queue", "guid")
_SHARED = ("_decl", "_index", "_count")  # read-only once declared, large: not copied


def _declared_once(cls, init):
    @functools.wraps(init)
    def __init__(self, **kwargs):
        if type(self) is not cls:  # a subclass's __init__ runs (and caches) the whole
            return init(self, **kwargs)
        key = json.dumps(read_config(kwargs.get("resources")), sort_keys=True)
        cached = _DECLARED.get(cls)
        if cached is None or cached[0] != key:
            init(self, **kwargs)
            _DECLARED[cls] = (key, {k: v if k in _SHARED else _fresh(v, self, None)
                                    for k, v in self.__dict__.items()
                                    if k not in _PER_INSTANCE})
            return
        Fmi2Slave.__init__(self, **kwargs)
        for k, v in cached[1].items():
            self.__dict__[k] = v if k in _SHARED else _fresh(v, None, self)

    return __init__


class _Method:
    """A method of the instance, unbound (kept in the cache of declarations)."""

    __slots__ = ("func",)

    def __init__(self, func):
        self.func = func


def _fresh(v, src, dst):
    """A copy of an attribute of a unit (from ``src`` for the cache, or from
    the cache for ``dst``): arrays, lists, dicts and sets copied (values and
    state are an instance's own), the instance's methods (the output groups)
    unbound for the cache and bound to ``dst`` from it; other objects shared
    (declarations, channel layouts: read-only after __init__)."""
    if isinstance(v, np.ndarray):
        return v.copy()
    if isinstance(v, types.MethodType) and src is not None and v.__self__ is src:
        return _Method(v.__func__)
    if isinstance(v, _Method):
        return types.MethodType(v.func, dst)
    if isinstance(v, tuple):
        return tuple(_fresh(x, src, dst) for x in v)
    if isinstance(v, list):
        return [_fresh(x, src, dst) for x in v]
    if isinstance(v, dict):
        return {k: _fresh(x, src, dst) for k, x in v.items()}
    if isinstance(v, set):
        return {_fresh(x, src, dst) for x in v}
    return v


def read_config(resources) -> dict:
    if resources is None:
        return {}
    path = os.path.join(resources, CONFIG)
    if not os.path.exists(path):
        return {}
    with open(path) as fh:
        return json.load(fh)
