"""``railquake build-fmus --system``: the coupled system as one FMI 2.0
co-simulation FMU, for hosts that take a single unit (no SSP support).

The FMU is an fmpy *container FMU* (``fmpy.container_fmu``, fmpy 0.3.32): a
prebuilt binary (a Rust program, x86_64-linux among others) that holds the
three units under ``resources/`` and, driven by ``resources/container.json``:

* at fmi2Instantiate instantiates the units and sets the start values of its
  variables on the unit variables they map to;
* at fmi2EnterInitializationMode enters initialization on every unit, in
  the order of the components;
* at fmi2ExitInitializationMode applies every connection once, in the order
  of the list, then exits initialization on every unit;
* at every fixed step of ``fixedInternalStepSize`` steps every unit from
  the same instant (a Jacobi master; ``parallelDoStep`` only runs those
  steps in threads), then applies every connection, in the order of the list.

What is taken from our own masters rather than derived again: the wiring
(``master.ssp.connections``, the rule of ``master.cosim.link``), the set-up
values of a generic (Jacobi) master (``master.ssp.setup_values``: excitation
inputs valid at the start of a step, the structure's look-ahead with the
vehicle's ``motion_ahead``) and what our master hands over in initialization
mode (``master.ssp.handover_values``).  The container has no hand-over: it
cannot read a unit's calculated parameters and set them on another unit
between their fmi2EnterInitializationMode calls.  Those values follow from
the scenario alone (the vehicle's axle data and suspension Jacobians, the
structure's axle positions at t = 0), so they are computed now, at build
time, and become start values the container sets at instantiation, before
any unit enters initialization: what the units receive is bit for bit what
our master hands over.  They are not declared in the modelDescription (a
host has no business changing them; container value references past the
declared ones), like the set-up values of the coupling protocol.

The order of the connections is chosen for the running steps: the vehicle's
suspension forces are read before the vehicle receives the new wheelset
motion, so they are evaluated with the structure's prediction the vehicle
integrated towards, which is what the structure's look-ahead assumes (a
Jacobi master that reads every output before it sets the new inputs, as
libcosim and our ``cosim.ordering = "jacobi"``).  So a pass cannot iterate
the static state of vehicle and structure in initialization mode as our
master does (a second vehicle -> structure transfer would, when running,
carry forces evaluated with the new motion).  Instead the wheelset motion
our master's static iteration ends with is computed at build time as well
(``static_motion``) and becomes the start value of the vehicle's inputs:
at fmi2ExitInitializationMode the vehicle delivers the forces of that
static state, and the repeated transfers at the end of the sequence (no-ops
when running) make the structure solve its static state under them.
docs/ssp.md gives what this reaches and what remains.

Declared variables: ``time``; the report channels of vehicle and structure
(every output that no other unit consumes) with their units, per lane; the
parameters that can still change after building (``PARAMETERS``: each maps
to every unit that has it; per lane the gravity switch and the excitation's
lane description); the structure's calculated ``duration`` (the stop time).
"""
from __future__ import annotations

import hashlib
import tempfile
import uuid
import zipfile
from pathlib import Path

from attrs import evolve  # fmpy's model description classes are attrs classes
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Configuration, Connection
from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                    ModelVariable, Unknown)

from railquake.fmus import interface as nm
from railquake.fmus import protocol
from railquake.models.excitation import LANE_KEYS, lane_table
from railquake.models.parameters import ParameterError

from . import errors, ssp, user_vehicle
from .cosim import enter_initialization, link, static_state
from .fmu_unit import FmuUnit
from .outpath import keep_users_file
from .scenario import load

FMU_DIR = None  # the FMU cache of fmus.build
# components in the order the container enters and exits initialization
COMPONENTS = ("excitation", "structure", "vehicle")
# connections in the order the container applies them (module docstring)
# the ground (excitation -> vehicle) after the vehicle's forces are read: an
# input set on the vehicle before that read would make it take its motion
# inputs, still those of the step's start, as current (fmus.base.inputs_fresh)
CONNECTION_SEQUENCE = (("excitation", "structure"), ("vehicle", "structure"),
                       ("structure", "vehicle"), ("excitation", "vehicle"),
                       # no-ops when running (same values again); at
                       # initialization the structure solves its static
                       # state again, now under the vehicle's forces
                       ("excitation", "structure"), ("structure", "vehicle"))
GROUND_PAIR = ("excitation", "vehicle")
# scalar parameters a host may change after building: none of them changes
# what is handed over at initialization (tests/test_system_fmu.py checks it)
PARAMETERS = ("speed_kmh", "dbga", "grade", "seed")
LANE_PARAMETERS = ("gravity",) + LANE_KEYS  # per lane, name[l] with lanes > 1
CALCULATED = ("duration",)
_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def system_fmu_path(out_dir, scenario_name: str) -> Path:
    return Path(out_dir) / f"{scenario_name}_system.fmu"


def build_system_fmu(scenario, lanes: int = 1, out_dir="build/fmus", fmu_dir=FMU_DIR,
                     log=None) -> Path:
    """Write ``out_dir/<scenario>_system.fmu`` for ``lanes`` lanes and return
    its path.  ``scenario``: a master.scenario.Scenario or a file path; the
    three units are built (or reused) under ``fmu_dir``."""
    sc = ssp._scenario(scenario)
    if int(lanes) < 1:
        raise ValueError(f"lanes must be at least 1 (got {lanes})")
    lanes = int(lanes)
    if lanes > 1 and user_vehicle.fmu_path(sc.params):
        raise ParameterError(f"{user_vehicle.KEY}: a user's vehicle FMU has one lane, so the "
                             f"system FMU holds it for one lane only: use --lanes 1 (got "
                             f"{lanes})")
    # the units (and cache keys) of build-fmus and run; a user's vehicle FMU in
    # place of the built-in unit (master.user_vehicle)
    paths = user_vehicle.unit_paths(sc.params, lanes, fmu_dir, log)
    units = {kind: ssp.Unit(kind, paths[kind]) for kind in COMPONENTS}
    values, duration = start_values(sc, units, lanes)
    step = float(sc.params["cosim"]["step"])
    out = system_fmu_path(out_dir, sc.name)
    out.parent.mkdir(parents=True, exist_ok=True)
    _write(sc.name, units, values, lanes, duration, step, out)
    return out


# ---------------------------------------------------------------------- values
def start_values(sc, units: dict, lanes: int):
    """({unit: {variable: value}}, duration): the set-up values of a generic
    master and the values our master hands over at initialization; the
    structure's calculated duration."""
    values = protocol.setup_values(sc.params, sc.text, "external", [1] * lanes,
                                   lane_table(lanes))
    # a user's vehicle without the ground input declares none of its parameters
    values = {k: protocol.for_unit(v, units[k].vars) for k, v in values.items()}
    veh, st, duration = ssp.handover_values(units, values)
    values["structure"].update(veh)
    values["excitation"].update(st)
    values["vehicle"].update(static_motion(units, values))
    return values, duration


def static_motion(units: dict, values: dict) -> dict:
    """The wheelset motion (structure outputs -> vehicle inputs) at the end
    of our master's static iteration of vehicle and structure in
    initialization mode, for the units with ``values``: the start values of
    the vehicle's inputs, so that the vehicle's first forces are those of
    the static state.  The first two steps of master.cosim's initialization
    sequence, then the structure's motion once more."""
    u = {k: FmuUnit(units[k].path, f"system-{k}") for k in COMPONENTS}
    try:
        for k in COMPONENTS:
            u[k].set_values(values[k])
        to_veh, forces = link(u["structure"], u["vehicle"]), link(u["vehicle"], u["structure"])
        enter_initialization(u)
        static_state(u, (link(u["excitation"], u["structure"]),
                         link(u["excitation"], u["vehicle"])), to_veh, forces)
        to_veh.transfer()
        return dict(zip(to_veh.names, (float(x) for x in to_veh.get.val)))
    finally:
        for unit in u.values():
            unit.close()


# ---------------------------------------------------------------------- model
def exposed_parameters(units: dict, lanes: int) -> list:
    """Names of the declared parameters, each with the units it maps to."""
    out = []
    names = list(PARAMETERS) + [nm.lane(b, l, lanes) for b in LANE_PARAMETERS
                                 for l in range(lanes)]
    for name in names:
        owners = [k for k in COMPONENTS if name in units[k].vars
                  and units[k].vars[name].causality == "parameter"]
        if not owners:
            raise ValueError(f"no unit has a parameter {name}")
        out.append((name, owners))
    return out


def report_channels(units: dict, conns: list) -> list:
    """(unit, name) of every output no other unit consumes, in the units'
    order: the report channels (the excitation's outputs all feed the
    structure)."""
    fed = {(src, name) for src, name, _dst in conns}
    return [(k, v.name) for k in COMPONENTS for v in units[k].md.modelVariables
            if v.causality == "output" and (k, v.name) not in fed]


def _write(name: str, units: dict, values: dict, lanes: int, duration: float,
           step: float, out: Path) -> None:
    comps = {k: Component(name=k, filename=units[k].path, modelDescription=units[k].md)
             for k in COMPONENTS}
    conns = ssp.connections(units)
    declared, mappings, outputs, calc = _variables(units, values, comps, conns, lanes)
    md = _model_description(name, units, values, lanes, duration, step, declared,
                            outputs, calc)
    config = Configuration(parallelDoStep=False, modelDescription=md,
                           components=[comps[k] for k in COMPONENTS],
                           connections=_connections(units, comps, conns),
                           variableMappings=mappings)
    tmp_out = out.with_name(out.name + ".tmp")
    with tempfile.TemporaryDirectory(prefix="railquake_system_", dir=out.parent) as tmp:
        built = Path(tmp) / "built.fmu"
        (Path(tmp) / "unzipped").mkdir()  # create_container_fmu empties it first
        create_container_fmu(config, Path(tmp) / "unzipped", built)
        _repack(built, tmp_out)
    tmp_out.replace(out)  # an existing FMU is replaced only by a complete one


def _variables(units, values, comps, conns, lanes):
    """The container's variables: (declared ModelVariables, {container
    variable: [(component, unit variable)]}, the outputs, the calculated
    parameters).  Declared first, in value reference order; then the
    start-only variables (set-up and hand-over values a host does not see)."""
    # value reference 0 is the time (the binary's convention), in no mapping;
    # canHandleMultipleSetPerTimeInstant is Model Exchange only
    declared = [ModelVariable(name="time", type="Real", causality="independent",
                              variability="continuous", description="simulation time",
                              canHandleMultipleSetPerTimeInstant=False)]
    mappings = {}

    def declare(var, targets, **attrs):
        own = evolve(var, valueReference=None, canHandleMultipleSetPerTimeInstant=False,
                     **attrs)
        declared.append(own)
        mappings[own] = [(comps[k], units[k].vars[var.name]) for k in targets]
        return own

    outputs = [declare(units[k].vars[n], [k]) for k, n in report_channels(units, conns)]
    for n, owners in exposed_parameters(units, lanes):
        v = units[owners[0]].vars[n]
        declare(v, owners, start=_literal(v, values[owners[0]].get(n, v.start)))
    calc = [declare(units["structure"].vars[n], ["structure"]) for n in CALCULATED]
    shown = {(c.name, v.name) for targets in mappings.values() for c, v in targets}
    for kind in COMPONENTS:
        for n, val in values[kind].items():
            if (kind, n) not in shown:
                v = units[kind].vars[n]
                mappings[evolve(v, valueReference=None, start=_literal(v, val))] = \
                    [(comps[kind], v)]
    return declared, mappings, outputs, calc


def _connections(units, comps, conns) -> list:
    """fmpy Connections in CONNECTION_SEQUENCE, one per unit pair and type."""

    by_pair = {}
    for s, n, d in conns:
        by_pair.setdefault((s, d), {}).setdefault(units[s].vars[n].type, []).append(n)
    # the ground (excitation -> vehicle) only under uniform ground motion: with
    # wave passage the vehicle takes none (models.ground.vehicle_takes_ground)
    if not set(CONNECTION_SEQUENCE) - {GROUND_PAIR} <= set(by_pair) <= set(CONNECTION_SEQUENCE):
        raise ValueError(f"the units' connections {sorted(by_pair)} are not those of "
                         f"the container's sequence {sorted(set(CONNECTION_SEQUENCE))}")
    # fmpy writes a connection's type as the variable's FMI 2 type; the
    # binary expects its own names (Float64, Int32)
    return [Connection(comps[src], [evolve(units[src].vars[n], type=_TYPES[t]) for n in names],
                       comps[dst], [evolve(units[dst].vars[n], type=_TYPES[t]) for n in names])
            for src, dst in CONNECTION_SEQUENCE
            for t, names in by_pair.get((src, dst), {}).items()]


def _model_description(name, units, values, lanes, duration, step, declared, outputs,
                       calc):
    # the token (guid) changes with anything built in: a host's cache of an
    # older build is never taken for this one
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"railquake:{name}:" + _digest(
        units, values, step))) + "}"
    md = ModelDescription(
        fmiVersion="2.0", modelName=f"railquake_{name}_system", instantiationToken=token,
        description=f"railquake {name}: train, slab track and bridge, excitation coupled "
        f"in one FMU ({lanes} lane{'s' if lanes > 1 else ''}; docs/ssp.md)",
        generationTool="railquake (fmpy container FMU)",
        defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=repr(float(duration)),
                                            stepSize=repr(step)),
        coSimulation=CoSimulation(modelIdentifier="container_fmu", needsExecutionTool=True,
                                  fixedInternalStepSize=step),
        unitDefinitions=_unit_definitions(units, declared),
        modelVariables=declared)
    md.outputs = [Unknown(variable=v) for v in outputs]
    md.initialUnknowns = [Unknown(variable=v) for v in outputs + calc
                          if v.initial != "exact"]
    return md


def _literal(var, value) -> str:
    if var.type == "Real":
        return repr(float(value))
    if var.type == "Integer":
        return str(int(value))
    if var.type == "Boolean":
        return "true" if value else "false"
    return str(value)


def _unit_definitions(units: dict, declared: list) -> list:
    used = {v.unit for v in declared if v.unit}
    out = {}
    for k in COMPONENTS:
        for u in units[k].md.unitDefinitions:
            if u.name in used:
                out.setdefault(u.name, u)
    return [out[n] for n in sorted(out)]


def _digest(units: dict, values: dict, step: float) -> str:
    h = hashlib.sha256(repr(step).encode())
    for k in COMPONENTS:
        h.update(units[k].path.read_bytes())
        h.update(repr(sorted(values[k].items())).encode())
    return h.hexdigest()


def _repack(built: Path, out: Path) -> None:
    """The container FMU without the stray ``Container.zip`` entry fmpy 0.3.32
    archives into it (shutil.make_archive writes the zip inside the folder
    it zips)."""
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != "Container.zip":
                dst.writestr(info, src.read(info), compress_type=zipfile.ZIP_DEFLATED)


def not_fmu(path: Path) -> str | None:
    """None for a zip archive (an FMU this project wrote may be replaced),
    else what the file is (master.outpath.keep_users_file)."""
    return None if zipfile.is_zipfile(path) else "that is not an FMU"


def system_command(args) -> int:
    """``railquake build-fmus --system``: the three units into the cache
    (build/fmus), the system FMU into ``--out``; a bad option is one line
    naming it (exit code 2)."""
    if not args.scenario:
        raise ParameterError("build-fmus --system needs --scenario (the scenario it couples)")
    if args.lanes < 1:
        raise ParameterError(f"--lanes must be at least 1 (got {args.lanes})")
    sc = user_vehicle.attached(load(args.scenario))  # a user's vehicle FMU found, checked
    keep_users_file(args.out, system_fmu_path(args.out, sc.name).name, not_fmu)
    path = build_system_fmu(sc, args.lanes, args.out, log=errors.say)
    print(f"system     {path} ({args.lanes} lane{'s' if args.lanes > 1 else ''}, "
          f"{sc.name}; docs/ssp.md)")
    return 0
