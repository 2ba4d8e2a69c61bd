"""A user's vehicle FMU (``[cosim] vehicle_fmu = "path/to/Vehicle.fmu"``) in
place of the built-in vehicle unit.

* ``attached`` (the step between loading a scenario and running or checking
  it: ``railquake run``, ``sweep``, ``check``): the path, relative to the
  scenario file, made absolute, and the FMU's modelDescription checked
  against the vehicle interface (fmus.vehicle_contract: names, types,
  causality, variability, units, the number of axles against the train)
  before anything runs; the first mismatch is one line naming
  ``cosim.vehicle_fmu`` (exit code 2).  Loading a scenario
  (master.scenario.load) opens no FMU.
* The lane rule: a user's FMU has one lane (plain variable names); the
  co-simulation instantiates it once per lane of a batch beside the batched
  structure and excitation units (master.vehicle_instances).  Only an FMU
  whose modelDescription sets ``canBeInstantiatedOnlyOncePerProcess`` runs
  every lane as a one-lane co-simulation of its own (master.cosim.CosimEngine,
  with one-lane structure and excitation units: slow).  Results are those of
  a multi-lane run either way: the lanes are independent.
* The units it runs beside (``unit_paths``): only the structure and the
  excitation are built (the built-in vehicle unit is not), from the
  scenario text without ``cosim.vehicle_fmu`` (``units_text``), which no
  unit reads: they are the units of the same scenario with the built-in
  vehicle, and moving or renaming the user's FMU does not rebuild them.
* Report channels are optional: those of the scenario's train the FMU does
  not output are left out of the results (``report_outline``), with a
  one-line notice when it is attached.

The FMU is native code (here: Python) running with the user's permissions:
the check is of its interface, it does not make the FMU safe
(docs/vehicle_interface.md); an FMU is only loaded from a scenario, never
from a results file.
"""
from __future__ import annotations

import copy
import dataclasses
import re
import sys
import zipfile
from pathlib import Path
from xml.etree.ElementTree import iterparse

from fmpy import read_model_description

from railquake.fmus.build import build_all
from railquake.fmus.vehicle_contract import required
from railquake.models.channels import structure_side_channels
from railquake.models.ground import vehicle_takes_ground
from railquake.models.outline import Outline, outline
from railquake.models.parameters import ParameterError
from railquake.models.train import build_train

from .variable_table import read_variables
from .scenario import Scenario, to_toml

KEY = "cosim.vehicle_fmu"


def fmu_path(p: dict) -> Path | None:
    """The user's vehicle FMU of resolved parameters, or None (built-in)."""
    s = p["cosim"]["vehicle_fmu"]
    return Path(s) if s else None


def units_text(p: dict) -> str:
    """The scenario text of the master's units: what they are built with,
    carry, are given as their ``scenario`` parameter and, for other tools,
    are keyed by in the FMU cache (fmus.build; a run's units: units_key).
    That is p's text with ``cosim.vehicle_fmu`` blank: no unit reads it (the
    master swaps the vehicle unit), so where a user's FMU lies keys no
    rebuild of the structure and excitation units."""
    return to_toml(_units_params(p))


def _units_params(p: dict) -> dict:
    """p with ``cosim.vehicle_fmu`` blank (a copy when it was not)."""
    if not p["cosim"]["vehicle_fmu"]:
        return p
    q = copy.deepcopy(p)
    q["cosim"]["vehicle_fmu"] = ""
    return q


def units_key(p: dict) -> str:
    """The FMU cache key of the units this master runs: units_text without
    ``train.speed_kmh``, which the master sets on every unit before each
    batch (fmus.protocol.setup_values), with the scenario text itself.  So a
    sweep over the speed builds its units once, not once per case (70 s a
    case at 201 paper lanes on the AMD machine: the builds 18 + 29 + 13 s,
    their variable tables 9 s).  Their start values are those of the case
    that built them; units for other tools (build-fmus, ssd, the system FMU)
    carry their own and are keyed by the whole text (a key of this form
    never equals one: it has no speed)."""
    q = copy.deepcopy(_units_params(p))
    del q["train"]["speed_kmh"]
    return "# the units of railquake's master (speed set per batch)\n" + to_toml(q)


def unit_paths(p: dict, lanes: int, fmu_dir=None, log=None, master: bool = False) -> dict:
    """{kind: FMU path} of a co-simulation of p with units of ``lanes`` lanes:
    the structure and excitation units built (or found) in the cache
    ``fmu_dir``, and as the vehicle the user's FMU, or else the built-in unit
    (built only then).  ``master``: units only this master runs, keyed by
    units_key (else by their whole scenario text, start values included)."""
    user = fmu_path(p)
    kinds = ("structure", "excitation") if user else None
    paths = build_all(units_text(p), lanes, fmu_dir, p["train"]["vehicle_model"], log, kinds,
                      units_key(p) if master else None)
    if user:
        paths["vehicle"] = user
    return paths


def unit_lanes(p: dict) -> int:
    """Lanes of the master's units: one with a user's vehicle FMU that can be
    instantiated only once per process (lane by lane), else run.lanes."""
    path = fmu_path(p)
    return 1 if path and once_per_process(path) else max(1, p["run"]["lanes"])


def once_per_process(path) -> bool:
    """The FMU's modelDescription sets canBeInstantiatedOnlyOncePerProcess."""
    with zipfile.ZipFile(path) as z, z.open("modelDescription.xml") as f:
        for _, el in iterparse(f):
            if el.tag == "CoSimulation":
                return el.get("canBeInstantiatedOnlyOncePerProcess", "false") == "true"
    return False


def absent_channels(p: dict) -> list:
    """The report channels of the scenario's train the user's vehicle FMU does
    not output (none for the built-in vehicle)."""
    path = fmu_path(p)
    if path is None:
        return []
    have = {v.name for v in read_variables(path)[2] if v.causality == "output"}
    return [name for name, _ in train_interface(p)[1] if name not in have]


def report_outline(p: dict) -> Outline:
    """models.outline.outline without the channels the vehicle FMU lacks: what
    the engine records and the results file holds."""
    out, absent = outline(p), set(absent_channels(p))
    return dataclasses.replace(out, channels=[c for c in out.channels
                                              if c.name not in absent])


def require_cosim(p: dict, engine: str) -> None:
    """The monolithic engine has the built-in vehicles only."""
    if engine != "cosim" and fmu_path(p):
        raise ParameterError(f"{KEY} = {str(fmu_path(p))!r} needs --engine cosim (the "
                             f"{engine} engine has only the built-in vehicle models)")


def attach(p: dict, base_dir=None) -> dict:
    """Parameters with ``cosim.vehicle_fmu`` made absolute (relative to
    ``base_dir``, the scenario's folder) and the FMU checked; a new mapping
    (p is not changed), p itself without a user's FMU."""
    path = fmu_path(p)
    if path is None:
        return p
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    path = path.resolve()
    check(path, p)
    out = copy.deepcopy(p)
    out["cosim"]["vehicle_fmu"] = str(path)
    for line in notices(out):
        print(f"railquake: note: {KEY}: {path.name}: {line}", file=sys.stderr)
    return out


def attached(sc: Scenario) -> Scenario:
    """The scenario with its user's vehicle FMU found relative to the
    scenario file and checked (``attach``); sc is not changed."""
    return dataclasses.replace(sc, params=attach(sc.params, sc.path.parent if sc.path else None))


def notices(p: dict) -> list:
    """What a run with the user's FMU does differently, one line each."""
    out = []
    absent = absent_channels(p)
    if absent:
        out.append(f"has no {', '.join(absent)}: left out of the results")
    if once_per_process(fmu_path(p)) and p["run"]["lanes"] > 1:
        out.append("canBeInstantiatedOnlyOncePerProcess=\"true\": every lane runs as a "
                   "one-lane co-simulation of its own (one-lane structure and excitation "
                   "units; many times slower than one instance per lane)")
    return out


def _fail(path: Path, msg: str):
    raise ParameterError(f"{KEY}: {path.name}: {msg}")


def check(path: Path, p: dict) -> None:
    """The first mismatch between the FMU and the vehicle interface for the
    scenario p, as a ParameterError naming the key."""
    if not path.is_file():
        _fail(path, f"no such file ({path})")
    try:
        with zipfile.ZipFile(path) as z:
            if "modelDescription.xml" not in z.namelist():
                _fail(path, "not an FMU (no modelDescription.xml)")
        md = read_model_description(str(path), validate=False)
    except zipfile.BadZipFile:
        _fail(path, "not an FMU (not a zip file)")
    except ParameterError:
        raise
    except Exception as e:  # noqa: BLE001 - any unreadable model description
        _fail(path, f"cannot read its modelDescription: {e}")
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        _fail(path, f"must be an FMI 2.0 co-simulation FMU (it is FMI {md.fmiVersion}"
                    f"{', model exchange only' if md.coSimulation is None else ''})")
    if p["cosim"]["ordering"] not in ("gauss-seidel", "jacobi"):
        _fail(path, f"unknown cosim.ordering {p['cosim']['ordering']!r}")
    n_axles, channels = train_interface(p)
    have = {v.name: v for v in md.modelVariables}
    found = sorted({int(m.group(1)) for n in have
                    for m in [re.match(r"wheelset\[(\d+)\]\.F[zy]$", n)] if m})
    if len(found) != n_axles:
        _fail(path, f"has {len(found)} axles (wheelset[k].Fz outputs), the train has "
                    f"{n_axles} (train.n_trailers, train.n_motor_cars; "
                    f"{n_axles // 4} cars of 4 axles)")
    if "gravity" not in have and any(n.startswith("gravity[") for n in have):
        _fail(path, "has lane-indexed variables (gravity[0], ...): a vehicle FMU must "
                    "have one lane (plain names)")
    # with the earthquake on, the vehicle takes the ground acceleration: for
    # the effective force ("consistent") and for its absolute accelerations;
    # with wave passage none (its bodies move in absolute coordinates)
    ground = bool(p["seismic"]["enabled"]) and vehicle_takes_ground(p)
    for req in required(n_axles, channels, p["cosim"]["ordering"] == "jacobi", ground):
        v = have.get(req.name)
        if v is None and req.optional:  # a report channel: left out of the results
            continue
        if v is None:
            _fail(path, f"has no {req.causality} {req.name!r} ({req.type}"
                        f"{', ' + req.unit if req.unit else ''}: {req.why})")
        if v.type != req.type:
            _fail(path, f"{req.name} is {v.type}, must be {req.type}")
        if v.causality != req.causality:
            _fail(path, f"{req.name} has causality {v.causality}, must be {req.causality}")
        if v.variability != req.variability:
            _fail(path, f"{req.name} has variability {v.variability}, must be "
                        f"{req.variability}")
        unit = _unit(v)
        if req.unit is not None and unit != req.unit:
            _fail(path, f"{req.name} has unit {unit or 'none'}, must be {req.unit}")


def _unit(v) -> str | None:
    if v.unit:
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) if dt is not None else None


def train_interface(p: dict) -> tuple[int, list]:
    """(number of axles, [(channel, unit)] the vehicle computes) of the
    scenario's train: the report channels that the structure side does not."""
    train = build_train(p)
    structure = {c.name for c in structure_side_channels(p, train)}
    return train.n_axles, [(c.name, c.unit) for c in outline(p, train).channels
                           if c.name not in structure]
