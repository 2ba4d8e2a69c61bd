"""``railquake sweep SCENARIO --set KEY=V1,V2 [--set KEY=A:B:STEP] ...``: a
study of every combination of the given values, one results file per case.

* ``KEY`` is a dotted scenario key (``train.speed_kmh``); values are TOML
  literals (``true``, ``150``, ``"x"``; a bare word is a string) separated
  by commas, or an inclusive numeric range ``A:B:STEP``.
* Every case's parameters are resolved (models.parameters.resolve) before
  anything runs, so a bad key or value stops the study with one line naming
  the key (exit code 2).
* Case files are ``DIR/<key>=<value>__<key>=<value>.h5``, named after the
  changed values.  With ``--resume`` a complete file of the same run (its
  ``run_key``) is skipped and an incomplete one is resumed batch by batch
  (master.run.execute(..., resume=True)).
* ``DIR/sweep.json`` (the manifest) records the base scenario text, the keys,
  their values and the case files; ``railquake report DIR`` reads it.
"""
from __future__ import annotations

import itertools
import json
import math
import re
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import h5py
from tqdm import tqdm

from railquake.models.parameters import DEFAULTS, ParameterError, resolve

from . import errors, user_vehicle
from .fmu_trial import try_user_fmu
from .outpath import folder_out
from .preflight import validate
from .results import OutputLock, partial_path, refuse_discarding, run_key, unreadable
from .run import execute, executor_for
from .scenario import Scenario, load, to_toml

MANIFEST = "sweep.json"
MANIFEST_VERSION = 1


@dataclass
class Case:
    values: dict  # dotted key -> value
    scenario: Scenario
    file: str  # name inside the sweep folder


# ------------------------------------------------------------------ parsing
def parse_set(spec: str) -> tuple[str, list]:
    """``KEY=V1,V2`` or ``KEY=A:B:STEP`` -> (key, [values]); the key must be a
    known scenario key (values are checked later, with the scenario)."""
    key, eq, rhs = spec.partition("=")
    key = key.strip()
    if not eq or not rhs.strip():
        raise ParameterError(f"--set {spec!r}: expected KEY=V1,V2,... or KEY=A:B:STEP")
    sec, dot, name = key.partition(".")
    if not dot or sec not in DEFAULTS or name not in DEFAULTS[sec]:
        raise ParameterError(f"unknown key {key} (in --set {spec})")
    default = DEFAULTS[sec][name].value
    rhs = rhs.strip()
    if re.fullmatch(r"[^,:\"']+:[^,:\"']+:[^,:\"']+", rhs):
        return key, _range(key, rhs, default)
    return key, [_literal(v.strip()) for v in _split(rhs)]


def _split(rhs: str) -> list:
    """Commas outside quotes and brackets separate values."""
    parts, depth, quote, cur = [], 0, None, ""
    for ch in rhs:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    return parts + [cur]


def _literal(text: str):
    """A TOML literal; a bare word that is not one is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _range(key: str, rhs: str, default) -> list:
    try:
        a, b, step = (float(x) for x in rhs.split(":"))
    except ValueError:
        raise ParameterError(f"{key}: range {rhs!r} must be A:B:STEP of numbers") from None
    if not all(math.isfinite(x) for x in (a, b, step)):
        raise ParameterError(f"{key}: range {rhs!r} needs finite numbers A:B:STEP")
    if step <= 0 or b < a:
        raise ParameterError(f"{key}: range {rhs!r} needs STEP > 0 and B >= A")
    n = int(math.floor((b - a) / step + 1e-9))
    if n > 10000:
        raise ParameterError(f"{key}: range {rhs!r} has {n + 1} values (at most 10001)")
    vals = [round(a + i * step, 12) for i in range(n + 1)]
    if isinstance(default, int) and not isinstance(default, bool):
        if any(v != int(v) for v in vals):
            raise ParameterError(f"{key} must be an integer, got the range {rhs}")
        return [int(v) for v in vals]
    return vals


# ------------------------------------------------------------------ cases
def plan_cases(base: Scenario, sets: list[tuple[str, list]]) -> list[Case]:
    """Every combination, each resolved (and so validated) now."""
    if not sets:
        raise ParameterError("sweep: give at least one --set KEY=V1,V2,...")
    keys = [k for k, _ in sets]
    dup = [k for k in keys if keys.count(k) > 1]
    if dup:
        raise ParameterError(f"{dup[0]} is given by more than one --set")
    data = tomllib.loads(base.text) if base.text.strip() else {}
    cases, names = [], set()
    for combo in itertools.product(*(v for _, v in sets)):
        values = dict(zip(keys, combo))
        d = {sec: dict(t) for sec, t in data.items()}
        for k, v in values.items():
            sec, _, name = k.partition(".")
            d.setdefault(sec, {})[name] = v
        try:
            params = user_vehicle.attach(resolve(d), base.path.parent if base.path else None)
        except ParameterError as e:
            raise ParameterError(f"{e} (sweep case {case_label(values)})") from None
        # the stored values are the resolved ones (150 -> 150.0 for a float key),
        # in the case's scenario text too, so `=150` and `=150.0` are one run
        for k in keys:
            sec, _, name = k.partition(".")
            values[k] = d[sec][name] = params[sec][name]
        name = case_file(values)
        if name in names:
            raise ParameterError(f"{keys[0]}: two cases share the file name {name}")
        names.add(name)
        sc = Scenario(None, to_toml(d), params)
        cases.append(Case(values, sc, name))
    return cases


def format_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "+".join(map(str, v))
    return str(v)


def case_label(values: dict) -> str:
    return ", ".join(f"{k}={format_value(v)}" for k, v in values.items())


def case_file(values: dict) -> str:
    parts = [f"{k}={format_value(v)}" for k, v in values.items()]
    return re.sub(r"[^A-Za-z0-9_.=+-]", "-", "__".join(parts)) + ".h5"


# ------------------------------------------------------------------ manifest
def write_manifest(out: Path, base: Scenario, sets, cases, method: str, engine: str) -> Path:
    doc = {"version": MANIFEST_VERSION, "scenario": base.text,
           "scenario_name": base.name, "method": method, "engine": engine,
           "keys": [k for k, _ in sets],
           "values": {k: _unique(c.values[k] for c in cases) for k, _ in sets},
           "cases": [{"file": c.file, "values": c.values} for c in cases]}
    path = out / MANIFEST
    tmp = path.with_suffix(".json.part")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(path)  # a reader never sees half a manifest
    return path


def _unique(values) -> list:
    out = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def read_manifest(folder: Path) -> dict:
    """The manifest of a sweep folder (plain JSON: nothing is executed)."""
    path = Path(folder) / MANIFEST
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise ParameterError(f"{path}: cannot read the sweep manifest: {e.strerror}") \
            from None
    except json.JSONDecodeError as e:
        raise ParameterError(f"{path}: not a sweep manifest ({e})") from None
    if not isinstance(doc, dict) or "cases" not in doc or "keys" not in doc:
        raise ParameterError(f"{path}: not a sweep manifest (no 'cases' or 'keys')")
    return doc


# ------------------------------------------------------------------ running
def case_state(path: Path, scenario: Scenario, method: str, engine: str) -> str:
    """'missing', 'complete', 'partial' (same run, unfinished: the case file
    or, as a run leaves it, its ``.partial`` file next to it), 'other' (a
    file of a different run) or 'damaged: <why>' (not a readable file)."""
    for f_path in (path, partial_path(path)):
        if not f_path.exists():
            continue
        try:
            with h5py.File(f_path, "r") as f:
                if f.attrs.get("run_key") != run_key(scenario.text, method, engine):
                    return "other"
                if f_path == path and bool(f.attrs.get("complete")):
                    return "complete"
                return "partial"
        except OSError as e:
            return f"damaged: {f_path} is not a readable HDF5 results file " \
                f"({unreadable(f_path, e)})"
    return "missing"


def run_sweep(base: Scenario, sets, out: Path, method: str = "pem",
              engine: str = "cosim", workers: int = 0, resume: bool = False,
              progress: bool = True, log=errors.say, dask=None) -> list[Case]:
    """Every case of the study into ``out``, through one executor for all
    of them (its workers, or its Dask connection, kept from case to case)."""
    cases = plan_cases(base, sets)
    # every case checked as `railquake check` does, before anything is written
    plans = [validate(c.scenario, method, engine, dask) for c in cases]
    for p in {c.scenario.params["cosim"]["vehicle_fmu"]: c.scenario.params
              for c in cases}.values():
        try_user_fmu(p)  # each user FMU once, in a child process (master.fmu_trial)
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out / MANIFEST, what=f"the sweep folder {out}"):
        return _run_cases(cases, plans, base, sets, out, method, engine, workers, resume,
                          progress, log, dask)


def _run_cases(cases, plans, base, sets, out, method, engine, workers, resume, progress, log,
               dask) -> list[Case]:
    """The sweep, its folder locked (a second sweep on it is refused)."""
    states = [case_state(out / c.file, c.scenario, method, engine) if resume else "missing"
              for c in cases]
    if resume:
        bad = [c.file for c, s in zip(cases, states) if s == "other"]
        if bad:
            raise ParameterError(f"{out / bad[0]} is from a different scenario, method or "
                                 "engine; rerun without --resume to overwrite it")
        damaged = [s for s in states if s.startswith("damaged")]
        if damaged:
            raise ParameterError(f"--resume: {damaged[0].removeprefix('damaged: ')}; remove "
                                 "it or rerun without --resume")
    else:  # every case before any is run, not one at a time
        for c in cases:
            refuse_discarding(out / c.file)
    write_manifest(out, base, sets, cases, method, engine)
    lanes = [plan.lanes for plan in plans]
    todo = [i for i, s in enumerate(states) if s != "complete"]
    bar = tqdm(total=sum(lanes), unit="lane", disable=not progress, dynamic_ncols=True,
               desc=f"sweep: {len(cases)} cases")
    bar.update(sum(lanes[i] for i in range(len(cases)) if i not in todo))
    batches = max((len(plans[i].batches) for i in todo), default=1)
    try:
        with executor_for(workers, dask or base.params["run"]["dask"] or None,
                          batches) as executor:
            for i in todo:
                c = cases[i]
                bar.set_postfix_str(case_label(c.values))
                execute(c.scenario, method, engine, out / c.file, workers,
                        resume=states[i] == "partial", progress=False, executor=executor)
                bar.update(lanes[i])
    finally:
        bar.close()
    if log:
        log(f"{out}: {len(cases)} cases ({len(cases) - len(todo)} already complete), "
            f"manifest {MANIFEST}")
    return cases


def sweep_command(args) -> int:
    base = load(args.scenario)
    sets = [parse_set(s) for s in args.set or []]
    out = folder_out(args.out, f"results/{base.name}_sweep", make=False)
    t0 = time.perf_counter()
    try:
        run_sweep(base, sets, out, args.method, args.engine, args.workers, args.resume,
                  progress=not args.quiet, dask=args.dask)
    except BaseException as e:  # noqa: BLE001 - one line and the code (master.errors)
        return errors.handle(e, after=f"{out} keeps the finished cases and batches; continue "
                                      "with the same command and --resume")
    print(f"sweep done in {time.perf_counter() - t0:.1f} s; `railquake report {out}` "
          "for the study report")
    return 0
