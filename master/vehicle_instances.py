"""A user's one-lane vehicle FMU at batch speed: one instance per lane of a
batch (FMI 2.0 multiple instantiation: N instances of one extracted FMU in
one process, each with its own instance name), presented to the
co-simulation as one unit of N lanes, with the interface of
master.fmu_unit.FmuUnit that master.cosim uses (names with the lane index
``wheelset[3].Fz[2]``, blocks, get / set, do, set-up values, close).

A block of lane names keeps its values in the caller's order (``val``) and,
beside them, a scratch buffer in which every lane's values are contiguous:
per instance one fmi2GetReal / fmi2SetReal on its slice, through
preallocated ctypes pointers, and one numpy gather or scatter between the
two orders.  A lane without an instance (an idle padding lane: no
excitation, no gravity, its state stays at rest) reads 0 and ignores what
is set.  docs/vehicle_interface.md, "How your FMU is run".
"""
from __future__ import annotations

import ctypes

import numpy as np

from railquake.fmus import interface as nm
from railquake.fmus.protocol import PARAMETERS

from .fmu_unit import FmuUnit, UnitError, UnitFile
from .variable_table import Variable

_P_VR = ctypes.POINTER(ctypes.c_uint)
_P_R = ctypes.POINTER(ctypes.c_double)
# the parameters a batched vehicle unit has once per lane (gravity[l])
_PER_LANE = {par.name for par in PARAMETERS["vehicle"] if par.per_lane}


def per_lane(v: Variable) -> bool:
    """A variable of the one-lane FMU that a batched unit has once per lane:
    its inputs, outputs and per-lane parameters (the calculated parameters,
    the axle data and Jacobians, are the train's, the same in every lane)."""
    return v.causality in ("input", "output") or v.name in _PER_LANE


class LaneBlock:
    """A block of lane names: ``val`` in the caller's order, ``scratch`` the
    same values lane by lane, and per lane with an instance the (component,
    references, count, values) of its slice."""

    def __init__(self, where: list, units: dict):
        """where: (lane, value reference) of every name, in order."""
        lanes = np.array([l for l, _ in where], dtype=np.int64)
        self.order = np.argsort(lanes, kind="stable")  # scratch[j] = val[order[j]]
        self.vr = np.array([where[i][1] for i in self.order], dtype=np.uint32)
        self.val = np.zeros(len(where))
        self.scratch = np.zeros(len(where))
        sorted_lanes = lanes[self.order]
        vr0, val0 = self.vr.ctypes.data, self.scratch.ctypes.data
        self.calls = []
        for l in np.unique(sorted_lanes):
            if int(l) not in units:
                continue  # an idle lane: reads 0
            a, b = np.searchsorted(sorted_lanes, [l, l + 1])
            self.calls.append((units[int(l)], ctypes.cast(vr0 + 4 * int(a), _P_VR), int(b - a),
                               ctypes.cast(val0 + 8 * int(a), _P_R)))


class VehicleInstances:
    """N one-lane vehicle instances as one vehicle unit of ``lanes`` lanes;
    ``active[l]``: lane l gets an instance."""

    def __init__(self, file: UnitFile, lanes: int, active, name: str = "vehicle"):
        self.file, self.lanes, self.path, self.dir = file, lanes, file.path, file.dir
        self.instance = name
        self.units: dict = {}
        self.variables, self._where = [], {}
        for v in file.variables:
            for l in (range(lanes) if per_lane(v) else (None,)):
                lane_name = v.name if l is None else nm.lane(v.name, l, lanes)
                self.variables.append(Variable(lane_name, v.valueReference, v.type,
                                               v.causality, v.start))
                self._where[lane_name] = (l, v)
        self.vars = {v.name: v for v in self.variables}
        try:
            for l in range(lanes):
                if active[l]:
                    self.units[l] = _Instance(FmuUnit(file, f"{name}[{l}]"))
        except BaseException:
            self.close()
            raise
        self.first = next(iter(self.units.values()), None)

    # ---------------------------------------------------------------- names
    def names(self, causality=None, kind=None) -> list:
        return [v.name for v in self.variables
                if (causality is None or v.causality == causality)
                and (kind is None or v.type == kind)]

    def block(self, names) -> LaneBlock:
        return LaneBlock([(self._where[n][0], self._where[n][1].valueReference)
                          for n in names], self.units)

    # ---------------------------------------------------------------- I/O
    def get(self, b: LaneBlock) -> np.ndarray:
        for inst, p_vr, n, p_val in b.calls:
            if inst.get(inst.component, p_vr, n, p_val) > 1:
                inst.fail("fmi2GetReal")
        b.val[b.order] = b.scratch
        return b.val

    def set(self, b: LaneBlock, values) -> None:
        b.val[:] = values
        b.scratch[:] = b.val[b.order]
        for inst, p_vr, n, p_val in b.calls:
            if inst.set(inst.component, p_vr, n, p_val) > 1:
                inst.fail("fmi2SetReal")

    def set_values(self, values: dict) -> None:
        """Set-up values of the batched unit: a lane's (``gravity[l]``) to its
        instance, the others to every instance."""
        common, lane = {}, {l: {} for l in self.units}
        for name, val in values.items():
            l, v = self._where[name]
            if l is None:
                common[v.name] = val
            elif l in lane:
                lane[l][v.name] = val
        for l, inst in self.units.items():
            inst.unit.set_values({**common, **lane[l]})

    def get_real(self, names) -> np.ndarray:
        """Calculated parameters (the same in every instance): the first's."""
        return self.first.unit.get_real(names)

    # ---------------------------------------------------------------- steps
    def do(self, what: str, *args):
        if what == "doStep":
            t, h = args
            for inst in self.units.values():
                if inst.step(inst.component, t, h, 1) > 1:
                    inst.fail("fmi2DoStep")
            return None
        for inst in self.units.values():
            inst.unit.do(what, *args)
        return None

    def close(self) -> None:
        """Terminate and free every instance (the UnitFile stays the
        caller's).  Calling it again does nothing."""
        units, self.units = self.units, {}
        for inst in units.values():
            inst.unit.close()


class _Instance:
    """One lane's FmuUnit with the raw FMI functions of its library (the
    ctypes prototypes fmpy declared), for the per-step calls."""

    __slots__ = ("unit", "component", "get", "set", "step")

    def __init__(self, unit: FmuUnit):
        dll = unit.fmu.dll
        self.unit, self.component = unit, unit.fmu.component
        self.get, self.set, self.step = dll.fmi2GetReal, dll.fmi2SetReal, dll.fmi2DoStep

    def fail(self, what: str):
        raise UnitError(f"{self.unit.instance}: {self.unit.last_message(f'{what} failed')}")
