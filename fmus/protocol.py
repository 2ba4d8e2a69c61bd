"""The unit protocol, declared once: the parameters of the three units (name,
type, unit, description, the scenario key each one overrides), what a master
sets before initialization, how values pass between the units, and the step
rule.  The units declare their parameters from here (``VectorSlave.parameters``),
our co-simulation master (master.cosim) and the SSP writer (master.ssp) set
them from here, so adding a parameter to a unit is one line in ``PARAMETERS``.

Variable names (motion, forces, irregularities, axle data, ...) are in
fmus.interface; per-axle data come from models.train.Train.axle_data.

Rules between units:

* **connection**: an output of one unit feeds the input of the same name of
  another (``connected``); a master may leave out the values the lane table
  makes zero at every instant (``exchanged``);
* **hand-over**: a calculated parameter of one unit is set as the parameter
  of the same name of another during initialization (``handed_over``): the
  vehicle's axle data and suspension Jacobians go to the structure, the
  structure's axle positions ``axle[k].x0`` to the excitation;
* **step**: a communication step is a whole number of internal steps
  (models.integrators.substeps).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import compress

import numpy as np

from railquake.models.excitation import LANE_KEYS, lane_table
from railquake.models.ground import vehicle_takes_ground
from railquake.models.parameters import SOURCES

from . import interface as nm


@dataclass(frozen=True)
class UnitParameter:
    """One parameter of a unit.  ``key``: the scenario key (section, name) it
    overrides when the unit builds its model (None: a protocol switch);
    ``per_lane``: one variable per lane (``name[l]``)."""

    name: str
    kind: str  # "real", "int" or "str"
    unit: str | None
    description: str
    key: tuple | None = None
    per_lane: bool = False
    default: object = None  # start value when there is no scenario key
    ground: bool = False  # only a vehicle that takes the ground acceleration needs it


_LANE_DOC = {"mode": "0 zero, 1 pseudo-excitation, 2 sample",
             "source": "pseudo: " + ", ".join(f"{i} {s}" for i, s in enumerate(SOURCES))
             + ", -1 all (the paper's combined Eq. 28)",
             "frequency_index": "pseudo: bin of the source's frequency grid",
             "part": "pseudo: 0 real, 1 imaginary part",
             "sample": "sample: number of the sample"}

SCENARIO = UnitParameter("scenario", "str", None, "scenario TOML (physics parameters)")
SPEED = UnitParameter("speed_kmh", "real", "km/h", "train speed", ("train", "speed_kmh"))
DT = UnitParameter("dt", "real", "s", "internal integration step (divides the "
                   "communication step)", ("solver", "dt"))
GRAVITY = UnitParameter("gravity", "int", None, "1: lane includes gravity (mean value / "
                        "sample)", per_lane=True, default=1)
INPUTS_AT_END_VEHICLE = UnitParameter(
    "inputs_at_step_end", "int", None, "1: inputs set before a step hold at its end "
    "(Gauss-Seidel master), 0: at its start (Jacobi, any FMI master)", default=0)
INPUTS_AT_END_STRUCTURE = UnitParameter(
    "inputs_at_step_end", "int", None, "1: excitation inputs set before a step hold at its "
    "end (the master stepped the excitation first), 0: at its start", default=0)
MOTION_AHEAD = UnitParameter(
    "motion_ahead", "int", None, "with inputs_at_step_end = 0: 1 the wheelset motion over a "
    "step runs to the structure's wheelset[k].*_ahead inputs (Hermite), 0 it is "
    "extrapolated from q, q', q'' (Taylor)", default=0)
GROUND_AT_END = UnitParameter(
    "ground_at_step_end", "int", None, "1: ground inputs set before a step hold at its end "
    "(the master stepped the excitation first), 0: at its start", default=0, ground=True)
LOOKAHEAD = UnitParameter(
    "lookahead", "int", None, "1 (for a Jacobi master, with the vehicle's motion_ahead = 1): "
    "the wheelset[k].*_ahead outputs come from a trial of the coming communication step, "
    "and the forces received at the start of a step are taken as evaluated with that "
    "prediction; 0: the outputs are the Taylor extrapolation of the motion", default=0)

PARAMETERS = {
    "vehicle": (SCENARIO, SPEED, DT, INPUTS_AT_END_VEHICLE, MOTION_AHEAD, GROUND_AT_END,
                GRAVITY),
    "structure": (
        SCENARIO, SPEED,
        UnitParameter("front_gap", "real", "m", "front axle to the bridge at t = 0",
                      ("train", "front_gap")),
        DT,
        UnitParameter("span", "real", "m", "span length", ("bridge", "span")),
        UnitParameter("pier_height", "real", "m", "pier height", ("bridge", "pier_height")),
        UnitParameter("n_spans", "int", None, "number of spans", ("bridge", "n_spans")),
        INPUTS_AT_END_STRUCTURE, LOOKAHEAD, GRAVITY),
    "excitation": (
        UnitParameter("scenario", "str", None, "scenario TOML (spectra, grids, seed)"),
        SPEED,
        UnitParameter("dbga", "real", "g", "design basic ground acceleration",
                      ("seismic", "dbga")),
        UnitParameter("grade", "str", None, "track irregularity spectrum: low or high "
                      "interference", ("irregularity", "grade")),
        UnitParameter("seed", "int", None, "root seed of the samples", ("mcm", "seed")),
        *(UnitParameter(k, "int", None, _LANE_DOC[k], per_lane=True, default=0)
          for k in LANE_KEYS)),
}

# how a master steps the units; each asks for other protocol switches
MASTERS = ("gauss-seidel", "jacobi", "external")


def start_value(par: UnitParameter, p: dict, text: str):
    """The start value of a parameter in a unit built for scenario p."""
    if par.name == "scenario":
        return text
    if par.key is not None:
        return p[par.key[0]][par.key[1]]
    return par.default


def overrides(kind: str, value_of) -> dict:
    """The scenario overrides {(section, key): value} of a unit's current
    parameter values (``value_of(name)``), for models.parameters.resolve."""
    return {par.key: value_of(par.name) for par in PARAMETERS[kind] if par.key is not None}


def setup_values(p: dict, text: str, master: str, gravity, table: dict) -> dict:
    """{unit kind: {variable: value}}: what a master sets before
    initialization for a batch of lanes (``gravity`` 0/1 per lane, ``table``
    the integer lane table of models.excitation.lanes).

    ``master``: "gauss-seidel" or "jacobi" (our master, which steps the
    excitation first, so the structure's excitation inputs hold at the end
    of a step), or "external" (a generic Jacobi master such as libcosim:
    every input holds at the start of a step).  For Jacobi stepping the
    structure publishes its prediction of the coming step (``lookahead``)
    and the vehicle integrates towards it (``motion_ahead``); docs/ssp.md."""
    if master not in MASTERS:
        raise ValueError(f"master {master!r} is not one of {MASTERS}")
    n = len(gravity)
    gs = master == "gauss-seidel"
    common = {"scenario": text, "speed_kmh": float(p["train"]["speed_kmh"])}
    grav = {nm.lane("gravity", l, n): int(gravity[l]) for l in range(n)}
    dt = {"dt": float(p["solver"]["dt"])}
    # a vehicle with wave passage takes no ground input (models.ground)
    ground = {"ground_at_step_end": int(master != "external")} if vehicle_takes_ground(p) \
        else {}
    return {
        "vehicle": {**common, **grav, **dt, "inputs_at_step_end": int(gs),
                    "motion_ahead": int(not gs), **ground},
        "structure": {**common, **grav, **dt, "inputs_at_step_end": int(master != "external"),
                      "lookahead": int(not gs)},
        "excitation": {**common, **{nm.lane(k, l, n): int(table[k][l])
                                    for k in LANE_KEYS for l in range(n)}},
    }


def gravity_run_values(p: dict, text: str, master: str = "external") -> dict:
    """setup_values for the mean-value (gravity-only) run on one lane."""
    return setup_values(p, text, master, [1], lane_table(1))


def for_unit(values: dict, variables) -> dict:
    """The set-up values a unit declares: a parameter that belongs to the
    ground input (``UnitParameter.ground``) is left out for a vehicle that
    takes no ground acceleration (a user's FMU under seismic.formulation =
    "paper"; fmus.vehicle_contract); any other missing name stays, and
    setting it fails."""
    optional = {par.name for pars in PARAMETERS.values() for par in pars if par.ground}
    return {n: v for n, v in values.items() if n in variables or n not in optional}


def connected(outputs, inputs, skip: str | None = None) -> list:
    """Names of the inputs fed by an output of the same name (in the order of
    ``inputs``; names containing ``skip`` left out)."""
    outs = set(outputs)
    return [n for n in inputs if n in outs and not (skip and skip in n)]


def exchanged(names, lanes: int, excited: dict, idle) -> list:
    """The connected names (``connected``) whose values can differ from
    zero, for a master that passes only those: an irregularity or ground
    value of a source on a lane that does not excite it (``excited``:
    models.excitation.excited_sources) is 0.0 at every instant, and so is
    every value of an idle lane (``idle``: no excitation and no gravity: its
    state stays at rest).  A value left out stays at its start value, 0, in
    the unit that takes it (docs/performance.md, "The FMU boundary")."""
    lane, source, sources = _lanes_and_sources(tuple(names), lanes)
    idle = np.asarray(idle, dtype=bool)
    per_lane = lane >= 0
    keep = ~(per_lane & idle[lane])
    if sources:  # [source, lane]: whether the lane excites the source
        excites = np.array([np.asarray(excited[s], dtype=bool) for s in sources])
        carries = per_lane & (source >= 0)
        keep &= ~(carries & ~excites[source, lane])
    return list(compress(names, keep.tolist()))


@lru_cache(maxsize=16)
def _lanes_and_sources(names: tuple, lanes: int) -> tuple:
    """Per name its lane (-1: not per lane) and the index of its excitation
    source in ``sources`` (-1: none), and the sources met: parsed once per
    unit's names (a batch's links have some 10^5), not once per batch; a
    name's source once per name without its lane (nm.split_lane)."""
    sources: dict = {}
    source_at: dict = {}  # base name -> source index

    def source(base: str) -> int:
        if base not in source_at:
            src = nm.source_of(base)
            source_at[base] = -1 if src is None else sources.setdefault(src, len(sources))
        return source_at[base]

    lane, src = [], []
    for n in names:
        base, k = nm.split_lane(n, lanes)
        lane.append(-1 if k is None else k)
        src.append(source(base))
    return np.array(lane, dtype=np.intp), np.array(src, dtype=np.intp), list(sources)


def handed_over(calculated, parameters) -> list:
    """Names of the calculated parameters that set a parameter of the same
    name of another unit during initialization."""
    params = set(parameters)
    return [n for n in calculated if n in params]
