"""A thin fmpy wrapper around one FMI 2.0 co-simulation unit: raw
fmi2GetReal / fmi2SetReal on preallocated arrays, names resolved once."""
from __future__ import annotations

import ctypes
import itertools
import json
import os
import shutil
import weakref
from dataclasses import dataclass

import numpy as np
from fmpy import extract
from fmpy.logging import addLoggerProxy
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real,
                       fmi2ValueReference)
from fmpy import calloc, free

from railquake.fmus.base import CONFIG
from railquake.fmus.native import COMPILED

from .variable_table import read_variables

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


class UnitFile:
    """An FMU file read and extracted once, for instances one after another
    (a worker's batches): the modelDescription of a unit with many lanes
    takes seconds to parse.  The extraction folder goes with the object."""

    def __init__(self, path):
        self.path = str(path)
        # a VariableTable: Variables made only where one is asked for
        self.guid, self.ident, self.variables = read_variables(self.path)
        self.vars = self.variables.by_name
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
            self._names[key] = self.variables.names(causality, kind)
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
        vr = self.file.variables.references(names)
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
