"""Our units' compiled FMI 2.0 layer (railquake_fmi2.c): compiled with the
machine's C compiler against this Python's headers, cached, and put into the
units' FMUs by fmus.build in place of pythonfmu's stock binary.

The layer hands the slave buffers over the caller's arrays for the Real and
Integer get/set calls (fmus.base.VectorSlave.get_real_into and the rest);
the stock binary builds a Python list of one object per value.  Where there
is no compiler (``$CC``, else ``cc``), no Python headers, or the platform is
not Linux, or ``RAILQUAKE_FMI_LAYER=stock`` asks for it, the units carry the
stock binary and everything works as before, more slowly; one line says so.

The library is kept in ``<cache>/native/<key>/``; the key covers the C
source, the compiler (``cc --version``), the flags and the Python ABI
(SOABI and version), so a library is never used with another Python.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path

SOURCE = Path(__file__).resolve().with_name("railquake_fmi2.c")
LIBRARY = "librailquake_fmi2.so"
ENV = "RAILQUAKE_FMI_LAYER"  # "stock": pythonfmu's binary, whatever the machine has
COMPILED, STOCK = "railquake-buffer", "pythonfmu-stock"


@dataclass(frozen=True)
class Layer:
    """The FMI layer a unit carries: ``name`` COMPILED or STOCK, ``key`` of
    the compiled library (empty for the stock binary), its path, and why the
    stock binary was chosen (``reason``)."""

    name: str
    key: str = ""
    library: Path | None = None
    reason: str = ""

    @property
    def label(self) -> str:
        """What an FMU records (railquake_fmu.json ``fmi_layer``)."""
        return f"{self.name} {self.key}" if self.key else self.name

    @property
    def python(self) -> str:
        return f"CPython {sys.version_info[0]}.{sys.version_info[1]} " \
               f"({sysconfig.get_config_var('SOABI')})"


_NOTICED: set = set()


def notice(layer: Layer, log=None) -> None:
    """One line, once per process, when the units carry the stock binary."""
    if layer.name != STOCK or layer.reason in _NOTICED:
        return
    _NOTICED.add(layer.reason)
    line = (f"FMI layer: pythonfmu's stock binary ({layer.reason}); the units work, "
            "values cross as Python lists")
    (log or (lambda m: print(m, file=sys.stderr)))(line)


def platform_dir() -> str | None:
    """The FMU binaries folder the compiled layer is for (pythonfmu's name
    for it), or None where we do not compile one."""
    if sys.platform != "linux" or sys.maxsize <= 2 ** 32:
        return None
    return "linux64"


def compiler() -> list | None:
    cc = shlex.split(os.environ.get("CC", "cc"))
    return cc if cc and shutil.which(cc[0]) else None


def _flags() -> list:
    """Compile and link flags: this Python's headers; its libpython where it
    is shared (a C host without Python then gets the one the unit needs;
    a Python host already has it loaded)."""
    include = sysconfig.get_paths()["include"]
    flags = ["-O2", "-fPIC", "-shared", "-fvisibility=hidden", f"-I{include}"]
    libdir = sysconfig.get_config_var("LIBDIR")
    ldver = sysconfig.get_config_var("LDVERSION")
    soname = sysconfig.get_config_var("INSTSONAME")
    if sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and ldver:
        flags += ["-DRQ_LINKED_LIBPYTHON", f"-L{libdir}", f"-lpython{ldver}",
                  f"-Wl,-rpath,{libdir}"]
        if soname:
            flags.append(f'-DRQ_LIBPYTHON="{soname}"')
    return flags


def _version(cc: list) -> str:
    out = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=60)
    return out.stdout + out.stderr


def key(cc: list) -> str:
    h = hashlib.sha256()
    for part in (SOURCE.read_bytes(), _version(cc).encode(), " ".join(cc + _flags()).encode(),
                 str(sysconfig.get_config_var("SOABI")).encode(), sys.version.encode()):
        h.update(part)
        h.update(b"\0")
    return h.hexdigest()[:16]


def layer(cache, log=None) -> Layer:
    """The layer units built now carry: the compiled library in ``cache``
    (compiled now if missing), or the stock binary with a one-line notice."""
    if os.environ.get(ENV, "").strip().lower() == "stock":
        found = Layer(STOCK, reason=f"{ENV}=stock")
    elif platform_dir() is None:
        found = Layer(STOCK, reason=f"no compiled layer for {platform.system()}")
    elif (cc := compiler()) is None:
        found = Layer(STOCK, reason=f"no C compiler ({os.environ.get('CC', 'cc')})")
    elif not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
        found = Layer(STOCK, reason="no Python headers (Python.h)")
    else:
        found = _compiled(Path(cache), cc)
    notice(found, log)
    return found


def _compiled(cache: Path, cc: list) -> Layer:
    k = key(cc)
    lib = cache / "native" / k / LIBRARY
    if lib.exists():
        return Layer(COMPILED, k, lib)
    lib.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lib.with_name(LIBRARY + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # concurrent builders compile it once
        if not lib.exists():
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                part = Path(tmp) / LIBRARY
                out = subprocess.run([*cc, str(SOURCE), "-o", str(part), *_flags()],
                                     capture_output=True, text=True, timeout=300)
                if out.returncode != 0:
                    first = (out.stderr.strip().splitlines() or ["no message"])[0]
                    return Layer(STOCK, reason=f"{cc[0]} failed: {first}")
                part.replace(lib)
    finally:
        os.close(fd)
    return Layer(COMPILED, k, lib)
