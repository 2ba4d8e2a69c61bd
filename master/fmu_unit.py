"""A thin fmpy wrapper around one FMI 2.0 co-simulation unit: raw
fmi2GetReal / fmi2SetReal on preallocated arrays, names resolved once."""
from __future__ import annotations

import ctypes
import hashlib
import itertools
import json
import os
import shutil
import tempfile
import weakref
import zipfile
from dataclasses import dataclass
from typing import NamedTuple
from xml.etree.ElementTree import iterparse

import numpy as np
from fmpy import extract
from fmpy.logging import addLoggerProxy
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real,
                       fmi2ValueReference)
from fmpy import calloc, free

from railquake.fmus.base import CONFIG
from railquake.fmus.native import COMPILED
from railquake.models.cache_dir import CACHE

_P_VR = ctypes.POINTER(fmi2ValueReference)
_P_R = ctypes.POINTER(fmi2Real)
# values per fmi2GetReal / fmi2SetReal call.  With pythonfmu's stock binary
# (the fallback, and a user's pythonfmu vehicle) long calls inside a step
# cost more per value than slices (a paper batch of 201 lanes: 57-150
# against 53-74 ms per step), so a block goes in slices.  With our units'
# FMI layer (values by buffer) slices and one call cost the same per value
# (the quick case's links, 3096-12 384 values: 4.1-5.9 ns read, 5.8-8.9 ns
# written either way, `bench_engines.py --part marshal`, docs/performance.md
# "Values by buffer"), and each call costs its fixed part (some 10 us): a
# block goes in one call (BUFFER_CHUNK values at most).
CHUNK = 8192
BUFFER_CHUNK = 1 << 24


_MESSAGES: dict = {}  # a unit's componentEnvironment -> its list of messages
_TOKENS = itertools.count(1)


def _log(env, _name, _status, _category, message) -> None:
    messages = _MESSAGES.get(env)
    if messages is not None:
        messages.append(message.decode("utf-8", "replace"))


_LOGGER = fmi2CallbackLoggerTYPE(_log)


class UnitError(RuntimeError):
    """An FMI call of a unit failed; carries the unit's last log messages."""


@dataclass
class Block:
    """Value references of a set of variables with a value buffer, and the
    (references, count, values) pointers of its slices of at most CHUNK."""

    vr: np.ndarray
    val: np.ndarray
    chunk: int = 0  # values per call (0: CHUNK)

    def __post_init__(self):
        vr, val, chunk = self.vr.ctypes.data, self.val.ctypes.data, self.chunk or CHUNK
        self.slices = [(ctypes.cast(vr + i * self.vr.itemsize, _P_VR),
                        min(chunk, len(self.vr) - i),
                        ctypes.cast(val + i * self.val.itemsize, _P_R))
                       for i in range(0, len(self.vr), chunk)]


class Variable(NamedTuple):
    """What the master needs of a ScalarVariable (fmpy's attribute names); a
    tuple, made from a cached row without per-field Python (read_variables)."""

    name: str
    valueReference: int
    type: str  # Real, Integer, Boolean, String
    causality: str
    start: str | None  # as written in the XML (fmpy gives a string too)


_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
# the variable tables of the FMUs loaded (read_variables), by content
VARIABLES_CACHE = CACHE / "variables"
_TABLE_FORMAT = 1


def read_variables(path) -> tuple:
    """(guid, modelIdentifier, [Variable]) of an FMU's modelDescription,
    parsed once per FMU content: the table is kept in VARIABLES_CACHE under
    the file's SHA-256 (a structure unit of 449 lanes has 153 904 variables:
    its 30 MB of XML took 3.4 s to parse in every process that loaded it,
    the kept table takes 0.9 s to read, idle; docs/performance.md).  A cache
    entry that cannot be read is parsed anew; one that cannot be written is
    skipped (a killed writer leaves at most a stray ``*.tmp``)."""
    digest = _digest(path)
    cached = _cached_variables(digest)
    if cached is not None:
        return cached
    got = parse_variables(path)
    _store_variables(digest, got)
    return got


def keep_variables(path) -> None:
    """Parse and keep an FMU's variable table unless it is kept already: the
    master before it starts its workers, which would otherwise each parse
    it side by side after a build."""
    digest = _digest(path)
    if not _table_path(digest).is_file():
        _store_variables(digest, parse_variables(path))


def _table_path(digest: str):
    """Where the variable table of the FMU of this SHA-256 is kept."""
    return VARIABLES_CACHE / f"{digest}.json"


def _digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _cached_variables(digest: str) -> tuple | None:
    try:
        with open(_table_path(digest)) as f:
            d = json.load(f)
        if d["format"] != _TABLE_FORMAT:
            return None
        variables = list(map(Variable._make, d["variables"]))
        if not all(type(v.valueReference) is int for v in variables):
            return None
        return d["guid"], d["ident"], variables
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _store_variables(digest: str, table: tuple) -> None:
    guid, ident, variables = table
    doc = {"format": _TABLE_FORMAT, "guid": guid, "ident": ident, "variables": variables}
    try:
        VARIABLES_CACHE.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=VARIABLES_CACHE, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(doc, f, separators=(",", ":"))
            os.replace(tmp, _table_path(digest))  # whole, or not at all
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass  # a cache that cannot be written: the next process parses again


def parse_variables(path) -> tuple:
    """(guid, modelIdentifier, [Variable]) parsed from an FMU's modelDescription.

    A streaming parse: fmpy's read_model_description builds and validates a
    full object model, about 3.5 kB per variable (a structure unit with
    201 lanes has 262 654 variables: 0.9 GB), where the master needs five
    attributes.  The units' conformance is checked with fmpy's reader in
    tests/test_fmus.py."""
    out, guid, ident = [], None, None
    with zipfile.ZipFile(path) as z, z.open("modelDescription.xml") as f:
        for event, el in iterparse(f, events=("start", "end")):
            if event == "start":
                if el.tag == "fmiModelDescription":
                    guid = el.get("guid")
                elif el.tag == "CoSimulation":
                    ident = el.get("modelIdentifier")
            elif el.tag == "ScalarVariable":
                typ = next(c for c in el if c.tag in _TYPES)
                out.append(Variable(el.get("name"), int(el.get("valueReference")), typ.tag,
                                    el.get("causality", "local"), typ.get("start")))
                el.clear()
    if guid is None or ident is None:
        raise ValueError(f"{path}: not an FMI 2.0 co-simulation FMU")
    return guid, ident, out


class UnitFile:
    """An FMU file read and extracted once, for instances one after another
    (a worker's batches): the modelDescription of a unit with many lanes
    takes seconds to parse.  The extraction folder goes with the object."""

    def __init__(self, path):
        self.path = str(path)
        self.guid, self.ident, self.variables = read_variables(self.path)
        self.vars = {v.name: v for v in self.variables}
        self._names: dict = {}
        self.dir = extract(self.path)
        self._cleanup = weakref.finalize(self, shutil.rmtree, self.dir, True)
        self.buffers = carries_buffer_layer(self.dir)

    def names(self, causality=None, kind=None) -> list:
        """Names of the variables of a causality and type (None: any), in
        the file's order; listed once per file (a batch's links ask for
        them again)."""
        key = (causality, kind)
        if key not in self._names:
            self._names[key] = [v.name for v in self.variables
                                if (causality is None or v.causality == causality)
                                and (kind is None or v.type == kind)]
        return list(self._names[key])

    def close(self) -> None:
        self._cleanup()


def carries_buffer_layer(folder) -> bool:
    """Whether the FMU extracted in ``folder`` carries our compiled FMI layer
    (values by buffer), as its railquake_fmu.json records (fmus.build); a
    user's FMU has no such file."""
    path = os.path.join(folder, "resources", CONFIG)
    try:
        with open(path) as fh:
            layer = json.load(fh).get("fmi_layer", "")
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(layer, str) and layer.startswith(COMPILED + " ")


class FmuUnit:
    def __init__(self, path, instance: str):
        """``path``: an FMU file, or a UnitFile already read (kept open)."""
        self.file = path if isinstance(path, UnitFile) else UnitFile(path)
        self._own_file = not isinstance(path, UnitFile)
        self.path, self.instance = self.file.path, instance
        self.variables, self.vars = self.file.variables, self.file.vars
        self.dir = self.file.dir
        self.fmu = None
        try:
            self.messages: list = []
            self._callbacks = self._make_callbacks()
            self.fmu = FMU2Slave(guid=self.file.guid, unzipDirectory=self.dir,
                                 modelIdentifier=self.file.ident, instanceName=instance)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
            self.fmu.setupExperiment(startTime=0.0)
            # the library's functions themselves (fmpy set their C types): a
            # status back, without fmpy's Python wrapper around every call
            self._get_real, self._set_real = self.fmu.dll.fmi2GetReal, self.fmu.dll.fmi2SetReal
        except BaseException:
            self.close()
            raise

    def _make_callbacks(self):
        """The callbacks, with the messages routed to this unit by its
        componentEnvironment: fmpy's logger proxy (which formats a message's
        printf arguments) keeps one target for the whole process, so every
        unit has the same logger, _log."""
        cb = fmi2CallbackFunctions()
        token = next(_TOKENS)
        _MESSAGES[token] = self.messages
        self._token = token
        cb.logger = _LOGGER
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = token
        try:
            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # noqa: BLE001 - the proxy only formats varargs
            pass
        return cb

    # ---------------------------------------------------------------- names
    def names(self, causality=None, kind=None) -> list:
        return self.file.names(causality, kind)

    def block(self, names, val=None) -> Block:
        """The Block of ``names``; ``val``: its value buffer (float64, one
        per name; default a new one), e.g. another unit's block of the same
        names, so that a link sets the values it read without a copy."""
        vr = np.array([self.vars[n].valueReference for n in names], dtype=np.uint32)
        if val is None:
            val = np.zeros(len(vr))
        elif val.shape != (len(vr),) or val.dtype != np.float64 or not val.flags.c_contiguous:
            raise ValueError("a block's buffer holds one float64 per name, contiguous")
        return Block(vr, val, BUFFER_CHUNK if self.file.buffers else CHUNK)

    # ---------------------------------------------------------------- I/O
    def get(self, b: Block) -> np.ndarray:
        c = self.fmu.component
        for p_vr, n, p_val in b.slices:
            if self._get_real(c, p_vr, n, p_val) > 1:
                raise UnitError(f"{self.instance}: {self.last_message('fmi2GetReal failed')}")
        return b.val

    def set(self, b: Block, values) -> None:
        if values is not b.val:  # (a link's blocks share one buffer)
            b.val[:] = values
        c = self.fmu.component
        for p_vr, n, p_val in b.slices:
            if self._set_real(c, p_vr, n, p_val) > 1:
                raise UnitError(f"{self.instance}: {self.last_message('fmi2SetReal failed')}")

    def set_values(self, values: dict) -> None:
        """Set parameters of any type by name (at set-up, not the hot path)."""
        by = {"Real": [], "Integer": [], "String": []}
        for name, val in values.items():
            v = self.vars[name]
            by[v.type].append((v.valueReference, val))
        for kind, items in by.items():
            if items:
                vrs, vals = zip(*items)
                getattr(self.fmu, f"set{kind}")(list(vrs), list(vals))

    def get_real(self, names) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vars[n].valueReference for n in names]))

    def last_message(self, default: str) -> str:
        return self.messages[-1] if self.messages else default

    # ---------------------------------------------------------------- steps
    def do(self, what: str, *args):
        try:
            return getattr(self.fmu, what)(*args)
        except Exception as e:  # fmpy raises on an error status
            raise UnitError(f"{self.instance}: {self.last_message(str(e))}") from None

    def close(self) -> None:
        """Terminate and free the instance, and remove its extraction folder
        unless it belongs to a UnitFile the caller keeps (the unit's Python
        modules stay loaded).  Calling it again does nothing."""
        fmu, self.fmu = self.fmu, None
        try:
            if fmu is not None and getattr(fmu, "component", None):
                try:
                    fmu.terminate()
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass
                fmu.freeInstance()  # also unloads the library
            elif fmu is not None:
                fmu.freeLibrary()
        finally:
            _MESSAGES.pop(getattr(self, "_token", None), None)
            if self.dir and self._own_file:
                self.file.close()
            self.dir = None
