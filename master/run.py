"""``railquake run``: plan the batches of a method, run them in a process pool
on an engine (co-simulation of the FMUs, or the monolithic reference),
stream every finished batch to the results file, then aggregate.

A batch is a group of lanes advanced together by one engine call: the mean
value (gravity only), pairs of PEM lanes (real and imaginary part of one
pseudo-excitation) or MCM samples.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from railquake.models import excitation as ex
from railquake.models import random_vibration as rv
from railquake.models import safety
from railquake.models.analysis import Window, analysis_window
from railquake.models.outline import Outline

from railquake.models.parameters import ParameterError

from . import errors
from .fmu_trial import try_user_fmu
from .outpath import file_out
from .results import (OutputError, OutputLock, ResultsFile, check_out, partial_path,
                      resume_source, run_key)
from .scenario import Scenario, load
from .user_vehicle import report_outline


@dataclass
class Batch:
    kind: str  # "mean", "pem" or "mcm"
    mean: bool  # carries the mean-value lane (first lane)
    pem: list = field(default_factory=list)  # PemLane, in (re, im) pairs
    pairs: tuple = (0, 0)  # range of pair indices
    samples: tuple = (0, 0)  # range of sample indices

    @property
    def lanes(self) -> int:
        return int(self.mean) + len(self.pem) + (self.samples[1] - self.samples[0])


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

    @property
    def lanes(self) -> int:
        return sum(b.lanes for b in self.batches)


def output_times(p: dict, duration: float, engine: str) -> np.ndarray:
    """The instants an engine hands back: every ``output_every``-th solver
    step of round(duration / dt) steps (monolithic), of round(duration /
    cosim.step) communication steps of cosim.step / dt solver steps each
    (co-simulation)."""
    dt, every = p["solver"]["dt"], p["run"]["output_every"]
    if engine == "cosim":
        m = int(round(p["cosim"]["step"] / dt))
        n_steps = int(round(duration / p["cosim"]["step"])) * m
    else:
        n_steps = int(round(duration / dt))
    return np.arange(0, n_steps + 1, every) * dt


def check_engine(p: dict, engine: str) -> None:
    """Combinations an engine does not support yet (one line, exit code 2)."""
    if engine == "cosim" and np.isfinite(p["seismic"]["apparent_velocity"]):
        raise ParameterError("seismic.apparent_velocity (wave passage) runs on --engine "
                             "monolithic only; the FMUs take uniform ground motion so far")


def make_plan(p: dict, method: str, run: Outline, engine: str = "monolithic") -> Plan:
    """The batches of a method and what the file stores, from the run's
    outline (models.outline: no structure built)."""
    check_engine(p, engine)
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
    return Plan(batches, names, units, t_out, freq, pem_bins, n_pairs, n_samples,
                run.duration, p["pem"]["kappa"], window, p, derived, crits, basis, frames)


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


# ------------------------------------------------------------------ workers
_ENGINE = None


def make_engine(name: str, p: dict):
    if name == "monolithic":
        from railquake.models.monolithic import Monolithic
        from railquake.models.system import System

        return Monolithic(System(p))
    from .cosim import CosimEngine

    return CosimEngine(p)


def _init_worker(engine: str, p: dict) -> None:
    global _ENGINE
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _ENGINE = make_engine(engine, p)


def lanes_of(batch: Batch):
    """The lanes (models.excitation.LaneSet) and gravity flags of a batch:
    [mean lane][PEM lanes][samples]."""
    n_mcm = batch.samples[1] - batch.samples[0]
    lanes = ex.LaneSet(int(batch.mean), list(batch.pem), range(*batch.samples))
    gravity = np.concatenate([np.ones(int(batch.mean)), np.zeros(len(batch.pem)),
                              np.ones(n_mcm)])
    return lanes, gravity


def run_batch(engine, batch: Batch, p: dict, out_every: int, t_from: float = 0.0,
              n_t: int | None = None, progress=None, derived=None, basis=()) -> dict:
    """Run one batch on an engine and reduce it to what the file stores;
    extremes from t_from (the analysis window) on; n_t: the number of
    output instants the plan expects; derived: (n_d, n_channels) linear
    combinations appended as channels (their extremes over the output
    instants: pseudo responses are combined before they are squared);
    basis: channels whose pseudo responses are kept (safety probabilities)."""
    lanes, gravity = lanes_of(batch)
    # extremes over every step only where they are stored: the mean-value
    # run and the Monte Carlo samples (pseudo responses need none)
    extremes = batch.mean or batch.samples[1] > batch.samples[0]
    r = engine.run_lanes(lanes, gravity, out_every=out_every, extremes=extremes,
                         t_from=t_from, progress=progress)
    if n_t is not None and r.values.shape[1] != n_t:
        raise RuntimeError(f"the engine returned {r.values.shape[1]} output instants, the "
                           f"results file has {n_t} (duration, solver.dt, cosim.step and "
                           "run.output_every disagree)")
    if derived is not None and len(derived):
        dv = np.tensordot(derived, r.values, axes=1)  # (n_d, n_t, lanes)
        inside = dv[:, r.time >= t_from - 1e-9, :]
        r.values = np.concatenate([r.values, dv])
        r.max = np.concatenate([r.max, inside.max(axis=1)])
        r.min = np.concatenate([r.min, inside.min(axis=1)])
    out, col = {"wall": r.wall, "lanes": len(gravity)}, 0
    if batch.mean:
        out.update(mean=r.values[:, :, 0], mean_max=r.max[:, 0], mean_min=r.min[:, 0])
        col = 1
    if batch.pem:
        v = r.values[:, :, col:col + len(batch.pem)]
        out["pem"] = np.transpose(rv.variance_contributions(v[:, :, 0::2], v[:, :, 1::2]),
                                  (0, 2, 1))
        out["pairs"] = batch.pairs
        if len(basis):  # the pseudo responses themselves (re, im of each pair)
            out["basis"] = np.transpose(v[list(basis)], (0, 2, 1)).astype("f4")
        col += len(batch.pem)
    if batch.samples[1] > batch.samples[0]:
        out["mcm"] = np.transpose(r.values[:, :, col:], (0, 2, 1)).astype("f4")
        out["mcm_max"], out["mcm_min"] = r.max[:, col:], r.min[:, col:]
        out["samples"] = batch.samples
    return out


def _work(index: int, batch: Batch, p: dict, out_every: int, t_from: float, n_t: int,
          derived, basis):
    return index, run_batch(_ENGINE, batch, p, out_every, t_from, n_t, derived=derived,
                            basis=basis)


# ------------------------------------------------------------------ driver
def prepare_engine(engine: str, p: dict, log=None) -> None:
    """What the workers would otherwise each build side by side, once, before
    they start: the FMUs (cosim) and the modal reduction in the cache."""
    if engine == "cosim":
        from railquake.fmus.build import build_all

        from .scenario import to_toml

        from .user_vehicle import unit_lanes

        build_all(to_toml(p), unit_lanes(p), None, p["train"]["vehicle_model"], log)
    if p["solver"]["structure"] == "modal":
        from railquake.models.system import System

        System(p, log)


def execute(sc: Scenario, method: str, engine: str, out: Path, workers: int = 0,
            resume: bool = False, progress: bool = True, dask=None, on_start=None) -> Path:
    """Run a scenario into ``out``: everything is checked before anything is
    written; the run writes ``<out>.partial`` and replaces ``out`` with it
    only once it is complete (results.partial_path); a failure before the
    first batch leaves no partial file.  ``dask``: a scheduler address; the
    batches run there (master.dask_pool).  ``on_start``: called when every
    check has passed, before anything is built."""
    out = Path(out)
    p = sc.params
    dask = dask or p["run"]["dask"] or None  # --dask overrides [run] dask
    # without the report channels a user's vehicle FMU lacks (master.user_vehicle)
    plan = make_plan(p, method, report_outline(p), engine)
    check_out(out)
    with OutputLock(out):
        key = run_key(sc.text, method, engine)
        part = resume_source(out, key) if resume else None  # refused before any build
        if on_start:  # every check passed (run_command's plan line)
            on_start()
        prepare_engine(engine, p, log=errors.say if progress else None)
        rf = ResultsFile(part or partial_path(out), plan, sc, method, engine, part is not None)
        try:
            todo = rf.pending()
            if todo and dask:
                from .dask_pool import run_dask

                run_dask(rf, plan, todo, p, engine, dask, progress)
            elif todo:
                _run_pool(rf, plan, todo, p, engine, workers, progress)
            rf.finalize()
        except BaseException:
            keep = rf.done_count() > 0
            rf.close()
            if not keep:
                rf.path.unlink()
            raise
        rf.close()
        os.replace(rf.path, out)
    return out


def worker_count(requested: int, batches: int) -> int:
    """Processes: the requested number (0: all cores), at most the cores and
    the batches."""
    cores = os.cpu_count() or 1
    return max(1, min(requested or cores, cores, batches))


def _run_pool(rf, plan, todo, p, engine, workers, progress) -> None:
    from tqdm import tqdm

    workers = worker_count(workers, len(todo))
    every = p["run"]["output_every"]
    lanes = sum(plan.batches[i].lanes for i in todo)
    bar = tqdm(total=lanes, unit="lane", disable=not progress, dynamic_ncols=True,
               desc=f"{len(todo)} batches")
    try:
        if workers == 1:
            _run_here(rf, plan, todo, p, engine, every, bar)
        else:
            _run_workers(rf, plan, todo, p, engine, every, bar, workers)
    finally:
        bar.close()


def _run_here(rf, plan, todo, p, engine, every, bar) -> None:
    """Batches in this process.  Ctrl-C only sets a flag, checked between
    the engine's steps: a KeyboardInterrupt raised inside an FMU call would
    reach the FMU as a failed step instead of stopping the run."""
    stop = []

    def on_sigint(*_):
        stop.append(True)

    def check(*_):
        if stop:
            raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        eng = make_engine(engine, p)
        for i in todo:
            check()
            res = run_batch(eng, plan.batches[i], p, every, plan.window.start,
                            len(plan.time), progress=check, derived=plan.derived,
                            basis=plan.basis)
            rf.write(i, res)
            bar.update(plan.batches[i].lanes)
    finally:
        signal.signal(signal.SIGINT, old)


def _run_workers(rf, plan, todo, p, engine, every, bar, workers) -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core per worker
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                               initializer=_init_worker, initargs=(engine, p))
    try:
        pending = {pool.submit(_work, i, plan.batches[i], p, every, plan.window.start,
                               len(plan.time), plan.derived, plan.basis) for i in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i, res = fut.result()
                rf.write(i, res)
                bar.update(plan.batches[i].lanes)
    except BaseException:
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


# The cost model of the plan line, from docs/performance.md's measured
# figures (AMD, 2 cores): a monolithic step costs a lane-independent part and
# a part per lane, measured on the quick (3 spans, 2 cars: 1.05 ms + 12.9 us
# per lane) and the paper case (15 spans, 8 cars: 6.68 ms + 97.8 us per lane),
# here a power law of the spans through both; a co-simulation step 2.7 times
# the monolithic one (a paper batch of 201 lanes: 65.6 against 24.2 ms);
# about 10 s of start-up.  Memory: a process holds about 200 MB and 0.5 MB
# per lane and car (the paper's independent PEM: 0.96 GB largest process at
# 201 lanes of 8 cars, 2.2 GB all; the quick PEM 290 MB at 129 lanes of 2).
# It gives the paper PEM's 56 min as 59 min, its 2.2 GB as 2.2 GB, the quick
# PEM's 19 s as 24 s and 0.69 GB as 0.86 GB; the paper MCM's 1.0 h as 38 min.
_STEP_FIXED_S, _STEP_LANE_S, _SPANS = 1.05e-3, 12.9e-6, 3
_EXP_FIXED, _EXP_LANE = 1.15, 1.26  # log(6.68 / 1.05) / log(5), log(97.8 / 12.9) / log(5)
_COSIM_FACTOR, _START_S = 2.7, 10.0
_PROC_BYTES, _LANE_CAR_BYTES = 200e6, 0.5e6


def estimate(plan: Plan, p: dict, engine: str, workers: int) -> tuple[float, float]:
    """(seconds, peak bytes) of a run of ``plan`` on ``workers`` processes,
    from the cost model above (an estimate: within a factor of 2)."""
    s = p["bridge"]["n_spans"] / _SPANS
    fixed, per_lane = _STEP_FIXED_S * s ** _EXP_FIXED, _STEP_LANE_S * s ** _EXP_LANE
    factor = _COSIM_FACTOR if engine == "cosim" else 1.0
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


def announce(plan: Plan, p: dict, engine: str, workers: int, dask, quiet: bool) -> None:
    """The plan in one line on stderr before the run starts (``--quiet``:
    none); a plan whose estimated peak memory exceeds the available memory
    is refused (ParameterError naming run.lanes, exit code 2)."""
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
          "(a cost model from docs/performance.md's figures, within a factor of 2)",
          file=sys.stderr)


def start(plan: Plan, p: dict, engine: str, workers: int, dask, quiet: bool) -> None:
    """What run_command does once every check passed: try a user's vehicle
    FMU in a child process (master.fmu_trial), then print the plan."""
    try_user_fmu(p)
    announce(plan, p, engine, workers, dask, quiet)


def run_command(args, sc: Scenario | None = None, plan: Plan | None = None) -> int:
    """``railquake run``: exit 0 done, 1 the run failed, 2 bad input, 130
    interrupted; every failure is one line on stderr (master.errors), with
    what the run left behind.  ``sc``: the scenario, loaded and checked
    (master.preflight.validate, as ``check`` does) by the cli."""
    if args.workers < 0:
        raise OutputError(f"--workers must be 0 (all cores) or more, got {args.workers}")
    sc = sc or load(args.scenario)
    p = sc.params
    plan = plan or make_plan(p, args.method, report_outline(p), args.engine)
    dask = getattr(args, "dask", None) or p["run"]["dask"] or None
    out = file_out(args.out, f"results/{sc.name}.h5", siblings=(".partial", ".lock"))
    t0 = time.perf_counter()
    try:
        execute(sc, args.method, args.engine, out, args.workers, args.resume,
                progress=not args.quiet, dask=getattr(args, "dask", None),
                on_start=lambda: start(plan, p, args.engine, args.workers, dask,
                                       args.quiet))
    except BaseException as e:  # noqa: BLE001 - one line and the code (master.errors)
        return errors.handle(e, after=_kept(out))
    from .summary import print_summary

    print_summary(out, time.perf_counter() - t0)
    return 0


def _kept(out: Path) -> str:
    """What a failed or interrupted run left, for its one-line message."""
    part = partial_path(out)
    if part.exists():
        return (f"{part} keeps the finished batches (complete = false); continue with "
                "--resume")
    return f"nothing was written{f' ({out} is untouched)' if out.exists() else ''}"
