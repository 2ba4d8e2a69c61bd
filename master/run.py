"""``railquake run``: plan the batches of a method, run them on an engine
(co-simulation of the FMUs, or the monolithic reference) through an executor
(this process, a process pool or a Dask cluster: master.executors), stream
every finished batch to the results file, then aggregate.

A batch (master.batch) is a group of lanes advanced together by one engine
call: the mean value (gravity only), pairs of PEM lanes (real and imaginary
part of one pseudo-excitation) or MCM samples.
"""
from __future__ import annotations

import os
import sys
import time
from contextlib import closing, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from railquake.models import excitation as ex
from railquake.models import safety
from railquake.models.analysis import Window, analysis_window
from railquake.models.outline import Outline
from railquake.models.parameters import ParameterError
from railquake.models.system import System

from . import errors, executors, user_vehicle
from .batch import Batch, BatchJob
from .dask_pool import DaskCluster
from .executors import Executor, worker_count
from .fmu_trial import try_user_fmu
from .variable_table import keep_variables
from .outpath import file_out
from .results import (REPLACES, OutputError, OutputLock, ResultsFile, check_out,
                      partial_path, refuse_discarding, resume_source, run_key)
from .scenario import Scenario, load
from .summary import print_summary


@dataclass
class Plan:
    batches: list
    names: list
    units: list
    time: np.ndarray
    freq_hz: np.ndarray
    pem_bins: dict  # source -> (pair rows, w, dw)
    n_pairs: int
    n_samples: int
    duration: float
    kappa: float
    window: Window
    params: dict
    derived: np.ndarray  # (n_derived, n_engine_channels): derived channels (models.safety)
    criteria: list  # models.safety.Criterion
    basis: list  # channel indices whose pseudo responses are kept (models.safety)
    frames: tuple = ()  # per channel: "absolute" / "relative" (models.channels)
    basis_every: int = 1  # solver steps per kept instant of the basis (safety.output_every)
    basis_time: np.ndarray | None = None  # those instants, from the window's start (s)

    @property
    def lanes(self) -> int:
        return sum(b.lanes for b in self.batches)

    def jobs(self, todo: list, engine: str) -> list[BatchJob]:
        """The batches ``todo`` (indices) as jobs for an executor."""
        every = self.params["run"]["output_every"]
        n_basis_t = None if self.basis_time is None else len(self.basis_time)
        return [BatchJob(i, self.batches[i], engine, self.params, every, self.window.start,
                         len(self.time), self.derived, tuple(self.basis), self.basis_every,
                         n_basis_t) for i in todo]


def basis_every(p: dict, engine: str) -> int:
    """Solver steps between the kept instants of the safety criteria's pseudo
    responses: safety.output_every, or where it is 0 as often as MCM's
    extremes (every solver step, or every communication step)."""
    every = p["safety"]["output_every"]
    if every:
        return every
    return int(round(p["cosim"]["step"] / p["solver"]["dt"])) if engine == "cosim" else 1


def output_times(p: dict, duration: float, engine: str, every: int | None = None) -> np.ndarray:
    """The instants an engine hands back: every ``every``-th (default
    run.output_every) solver step of round(duration / dt) steps (monolithic),
    of round(duration / cosim.step) communication steps of cosim.step / dt
    solver steps each (co-simulation)."""
    dt = p["solver"]["dt"]
    every = p["run"]["output_every"] if every is None else every
    if engine == "cosim":
        m = int(round(p["cosim"]["step"] / dt))
        n_steps = int(round(duration / p["cosim"]["step"])) * m
    else:
        n_steps = int(round(duration / dt))
    return np.arange(0, n_steps + 1, every) * dt


def make_plan(p: dict, method: str, run: Outline, engine: str = "monolithic") -> Plan:
    """The batches of a method and what the file stores, from the run's
    outline (models.outline: no structure built)."""
    speed = run.speed
    cap = max(2, p["run"]["lanes"])  # lanes per batch; the first also carries the mean
    batches: list[Batch] = []
    pem_lanes, bins = ex.pem_plan(p, speed) if method in ("pem", "all") else ([], {})
    n_pairs = len(pem_lanes) // 2
    if method in ("pem", "all") and not n_pairs:
        raise ParameterError(f"--method {method}: no PEM source is on (pem.sources, "
                             "irregularity.enabled, seismic.enabled)")
    n_samples = p["mcm"]["n_samples"] if method in ("mcm", "all") else 0
    for a, b in _even_chunks(n_pairs, 2, cap, with_mean=True):
        batches.append(Batch("pem", not batches, pem_lanes[2 * a:2 * b], (a, b)))
    for a, b in _even_chunks(n_samples, 1, cap, with_mean=not batches):
        batches.append(Batch("mcm", not batches, samples=(a, b)))
    if not batches:
        batches.append(Batch("mean", True))
    # pair rows of each source, and the common frequency grid of the PSDs
    pem_bins, row = {}, 0
    for src, (w, dw) in bins.items():
        pem_bins[src] = (np.arange(row, row + len(w)), w, dw)
        row += len(w)
    freq = np.unique(np.concatenate([w for w, _ in bins.values()])) / (2 * np.pi) \
        if bins else np.zeros(0)
    t_out = output_times(p, run.duration, engine)
    window = analysis_window(p, run.duration, t_out)
    names, units = list(run.names), list(run.units)
    extra = safety.derived_channels(names, p)
    derived = np.zeros((len(extra), len(names)))
    for i, (_, _, coef) in enumerate(extra):
        for ch, a in coef.items():
            derived[i, names.index(ch)] = a
    names += [n for n, _, _ in extra]
    units += [u for _, u, _ in extra]
    # derived channels are wheel-rail forces: the same in either frame
    frames = tuple(c.frame for c in run.channels) + ("absolute",) * len(extra)
    axle = {car: p[car]["axle_load"] for car in ("motor", "trailer")}
    crits = safety.criteria(names, p, axle)
    basis = sorted({names.index(b.channel) for c in crits for b in c.barriers}) \
        if n_pairs else []
    b_every = basis_every(p, engine)
    b_time = None
    if basis:  # the recorders keep them from the window's start on (models.recorder)
        b_time = output_times(p, run.duration, engine, b_every)
        b_time = b_time[b_time >= window.start - 1e-9]
    return Plan(batches, names, units, t_out, freq, pem_bins, n_pairs, n_samples,
                run.duration, p["pem"]["kappa"], window, p, derived, crits, basis, frames,
                b_every, b_time)


def _even_chunks(n: int, width: int, cap: int, with_mean: bool) -> list:
    """Ranges splitting n items of ``width`` lanes into the fewest batches of
    at most ``cap`` lanes (the first one also carrying the mean lane if
    ``with_mean``), all of about the same size: every batch costs the same
    fixed per-step work, so a last batch of a few lanes would cost as much
    as a full one."""
    if n == 0:
        return []
    extra = int(with_mean)
    k = -(-(n * width + extra) // cap)  # batches needed
    while True:
        size = -(-n // k)
        if size * width + extra <= cap or size == 1:
            break
        k += 1
    return [(a, min(n, a + size)) for a in range(0, n, size)]


# ------------------------------------------------------------------ driver
def prepare_engine(engine: str, p: dict, log=None) -> None:
    """What the workers would otherwise each build side by side, once, before
    they start: the FMUs (cosim) with their variable tables, and the modal
    reduction, in the cache."""
    if engine == "cosim":
        # the built-in vehicle unit not with a user's FMU (master.user_vehicle)
        for path in user_vehicle.unit_paths(p, user_vehicle.unit_lanes(p), None, log,
                                            master=True).values():
            keep_variables(path)
    if p["solver"]["structure"] == "modal":
        System(p, log)


def executor_for(workers: int = 0, dask=None, batches: int = 1) -> Executor:
    """Where the batches go: the Dask scheduler at ``dask``, else this
    process (one worker) or a process pool (``workers``: 0 for all cores;
    ``batches``: the most any run will map)."""
    return DaskCluster(dask) if dask else executors.local(workers, batches)


def execute(sc: Scenario, method: str, engine: str, out: Path, workers: int = 0,
            resume: bool = False, progress: bool = True, dask=None,
            executor: Executor | None = None, on_start=None,
            plan: Plan | None = None) -> Path:
    """Run a scenario into ``out``: everything is checked before any work
    (the room for the results too, once the partial file is made); the run
    writes ``<out>.partial`` and replaces ``out`` with it
    only once it is complete (results.partial_path); a failure before the
    first batch leaves no partial file.  The batches go to ``executor``
    (kept open: a sweep's), else to one made for this run from ``workers``
    and ``dask`` (a scheduler address; --dask overrides [run] dask).
    ``on_start(bytes)``: called with the bytes the run will still write when
    every check has passed, before anything is
    built; ``plan``: the scenario's plan when the caller has it already."""
    out = Path(out)
    p = sc.params
    dask = dask or p["run"]["dask"] or None
    # without the report channels a user's vehicle FMU lacks (master.user_vehicle)
    plan = plan or make_plan(p, method, user_vehicle.report_outline(p), engine)
    check_out(out)
    with OutputLock(out):
        key = run_key(sc.text, method, engine)
        if not resume:
            refuse_discarding(out)  # an interrupted run's batches (before any build)
        part = resume_source(out, key) if resume else None  # refused before any build
        rf = ResultsFile(part or partial_path(out), plan, sc, method, engine, part is not None)
        try:
            size = rf.check_space()  # before any work (OutputError: exit code 2)
            if on_start:  # every check passed (run_command's trial and plan line)
                on_start(size)
            prepare_engine(engine, p, log=errors.say if progress else None)
            todo = rf.pending()
            if todo:
                with (nullcontext(executor) if executor
                      else executor_for(workers, dask, len(todo))) as runner:
                    _run_jobs(rf, plan.jobs(todo, engine), runner, progress)
            # the statistics here, on the cores the workers had
            rf.finalize(threads=executors.allowed_cores(workers))
        except BaseException:
            try:
                keep = rf.done_count() > 0
            except OSError:  # the file unreadable (a failed write): as if none were done
                keep = False
            rf.close_failed()
            if not keep:
                rf.path.unlink(missing_ok=True)
            raise
        rf.close()
        os.replace(rf.path, out)
    return out


def _run_jobs(rf: ResultsFile, jobs: list[BatchJob], executor: Executor,
              progress: bool) -> None:
    """Every job through the executor, each result written as it comes."""
    bar = tqdm(total=sum(j.batch.lanes for j in jobs), unit="lane", disable=not progress,
               dynamic_ncols=True, desc=f"{len(jobs)} batches{executor.label}")
    try:
        with closing(executor.map(jobs)) as results:
            for job, res in results:
                rf.write(job.index, res)
                bar.update(job.batch.lanes)
    finally:
        bar.close()


# The cost model of the plan line, from docs/performance.md's measured
# figures (AMD, 2 cores, tenth session, 72e5c5f): a monolithic step costs a
# lane-independent part and a part per lane, measured on the quick case (3
# spans: 41 and 449 lanes 1.87 and 5.95 ms, so 1.46 ms + 10.0 us per lane)
# and the paper case (15 spans: 6.68 ms + 97.8 us per lane, which gives its
# measured 26.0-26.5 ms at 201 lanes), here a power law of the spans through
# both; a co-simulation step costs 1.35 times the monolithic one on quick
# (1.31-1.42) and 1.13 on the paper case (1.115-1.148), a power law again;
# two workers side by side slow each other by 1.32 (the paper's independent
# PEM: 271 s of CPU per batch against 205 s alone, eleventh session); about
# 10 s of start-up.  The machine's own drift is 15-45 % (docs/performance.md,
# "The AMD machine's day").  Memory: a process holds about 200 MB and 0.5 MB
# per lane and car (the paper's independent PEM: 0.96 GB largest process at
# 201 lanes of 8 cars, 2.2 GB all; the quick PEM 290 MB at 129 lanes of 2).
# It gives the paper's independent PEM (27.3-29.6 min measured) as 33 min,
# its combined form (4.1-5.3 min) as 5.6 min, make run's PEM (23-29 s) as
# 30 s.
_STEP_FIXED_S, _STEP_LANE_S, _SPANS = 1.46e-3, 10.0e-6, 3
_EXP_FIXED, _EXP_LANE = 0.945, 1.417  # log(6.68 / 1.46) / log(5), log(97.8 / 10.0) / log(5)
_COSIM_FACTOR, _EXP_COSIM = 1.35, -0.111  # log(1.13 / 1.35) / log(5)
_SIDE_BY_SIDE, _START_S = 1.32, 10.0
_PROC_BYTES, _LANE_CAR_BYTES = 200e6, 0.5e6


def estimate(plan: Plan, p: dict, engine: str, workers: int) -> tuple[float, float]:
    """(seconds, peak bytes) of a run of ``plan`` on ``workers`` processes,
    from the cost model above (an estimate: within a factor of 2)."""
    s = p["bridge"]["n_spans"] / _SPANS
    fixed, per_lane = _STEP_FIXED_S * s ** _EXP_FIXED, _STEP_LANE_S * s ** _EXP_LANE
    factor = _COSIM_FACTOR * s ** _EXP_COSIM if engine == "cosim" else 1.0
    if workers > 1 and len(plan.batches) > 1:
        factor *= _SIDE_BY_SIDE
    steps = round(plan.duration / p["solver"]["dt"])
    times = sorted((factor * steps * (fixed + per_lane * b.lanes) for b in plan.batches),
                   reverse=True)
    loads = [0.0] * workers
    for t in times:  # the pool hands the next batch to the first free worker
        loads[loads.index(min(loads))] += t
    cars = p["train"]["n_trailers"] + p["train"]["n_motor_cars"]
    biggest = max(b.lanes for b in plan.batches)
    peak = _PROC_BYTES + workers * (_PROC_BYTES + _LANE_CAR_BYTES * cars * biggest)
    return _START_S + max(loads), peak


def available_memory() -> float | None:
    """Bytes the machine can give (MemAvailable of /proc/meminfo; None where
    there is none)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def announce(plan: Plan, p: dict, engine: str, workers: int, dask, quiet: bool,
             size: int = 0) -> None:
    """The plan in one line on stderr before the run starts (``--quiet``:
    none), with ``size``, the bytes the run will write; a plan whose
    estimated peak memory exceeds the available memory is refused
    (ParameterError naming run.lanes, exit code 2)."""
    n = 1 if dask else worker_count(workers, len(plan.batches))
    seconds, peak = estimate(plan, p, engine, n)
    free = available_memory()
    if free is not None and peak > free and not dask:
        raise ParameterError(
            f"run.lanes = {p['run']['lanes']}: the plan's estimated peak memory "
            f"{peak / 1e9:.1f} GB ({n} worker{'s' if n > 1 else ''} of batches up to "
            f"{max(b.lanes for b in plan.batches)} lanes) exceeds the available "
            f"{free / 1e9:.1f} GB; lower run.lanes or --workers")
    if quiet:
        return
    where = "on the Dask cluster" if dask else f"on {n} worker{'s' if n > 1 else ''}"
    per = "per worker process" if dask else "peak memory"
    mins = f"{seconds / 60:.0f} min" if seconds >= 600 else f"{seconds:.0f} s"
    print(f"railquake: plan: {plan.lanes} lanes in {len(plan.batches)} batch"
          f"{'es' if len(plan.batches) > 1 else ''} of up to "
          f"{max(b.lanes for b in plan.batches)} {where} ({engine}); estimated "
          f"{mins}{' if one worker' if dask else ''} and {peak / 1e9:.1f} GB {per} "
          "(a cost model from docs/performance.md's figures, within a factor of 2)"
          f"{f'; it writes about {_bytes(size)}' if size else ''}", file=sys.stderr)


def _bytes(n: int) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.0f} MB"


def start(plan: Plan, p: dict, engine: str, workers: int, dask, quiet: bool,
          size: int = 0) -> None:
    """What run_command does once every check passed: try a user's vehicle
    FMU in a child process (master.fmu_trial), then print the plan."""
    try_user_fmu(p)
    announce(plan, p, engine, workers, dask, quiet, size)


def run_command(args, sc: Scenario | None = None, plan: Plan | None = None) -> int:
    """``railquake run``: exit 0 done, 1 the run failed, 2 bad input, 130
    interrupted, 143 terminated; every failure is one line on stderr
    (master.errors), with what the run left behind.  ``sc``, ``plan``: the scenario, attached, and
    its plan, checked by master.preflight.validate as ``check`` does (the
    cli's; made here when not given)."""
    if args.workers < 0:
        raise OutputError(f"--workers must be 0 (all cores) or more, got {args.workers}")
    if sc is None:
        sc = load(args.scenario)
        user_vehicle.require_cosim(sc.params, args.engine)
        sc = user_vehicle.attached(sc)
    p = sc.params
    plan = plan or make_plan(p, args.method, user_vehicle.report_outline(p), args.engine)
    dask = getattr(args, "dask", None) or p["run"]["dask"] or None
    out = file_out(args.out, f"results/{sc.name}.h5", siblings=(".partial", ".lock"),
                   replaces=REPLACES)
    t0 = time.perf_counter()
    try:
        execute(sc, args.method, args.engine, out, args.workers, args.resume,
                progress=not args.quiet, dask=getattr(args, "dask", None),
                on_start=lambda size: start(plan, p, args.engine, args.workers, dask,
                                            args.quiet, size), plan=plan)
    except BaseException as e:  # noqa: BLE001 - one line and the code (master.errors)
        return errors.handle(e, after=_kept(out))
    print_summary(out, time.perf_counter() - t0)
    return 0


def _kept(out: Path) -> str:
    """What a failed or interrupted run left, for its one-line message."""
    part = partial_path(out)
    if part.exists():
        return (f"{part} keeps the finished batches (complete = false); continue with "
                "--resume")
    return f"nothing was written{f' ({out} is untouched)' if out.exists() else ''}"
