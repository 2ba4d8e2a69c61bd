"""Benchmarks (not timed tests): wall time and peak memory of the engines.

    python bench/bench_engines.py                 # A + B + quick end to end
    python bench/bench_engines.py --part A        # one part: A, B, quick, paper-pem,
                                                  #   paper-mcm, scaling

A  paper case, monolithic: one deterministic run and one batch of 40 PEM
   lanes (DOFs, steps, wall, peak memory, cost per lane).
B  the same batch of lanes through the FMUs and the monolithic engine, on
   the quick and the paper case, with their ratio and the co-simulation's
   worst MV and SD errors against the monolithic run (bench/coupling_study.py).
quick       `railquake run scenarios/quick.toml` (PEM, FMUs) end to end.
quick-one-worker  the same PEM in one process, through the FMUs and through
            the monolithic engine, one after the other, and their ratio;
            the FMU run split into its unit files read, its batches' set-up,
            their steps and the time in Python's garbage collector.
setup       the FMU path's set-up outside the steps (quick): each unit's
            variable table parsed and read from the cache, and per batch the
            units' instantiation, the links and the initialization.
paper-pem   the paper case PEM with 200 frequencies through the FMUs, the
            paper's combined form and independent sources (long;
            ``--combine paper`` or ``--combine independent`` runs one).
paper-mcm   one batch of MCM samples of the paper case (64, or --samples): seconds
            per sample and the extrapolation to 1500 samples.
scaling     time against frequencies, samples and spans (three points each).
mono        the monolithic engine on the quick case, 41 lanes, whole run
            (wall and CPU time, peak memory).
marshal     the FMU boundary: a sweep of 1 to 10^5 values per fmi2GetReal /
            fmi2SetReal call on our compiled FMI layer and on pythonfmu's
            stock binary (fixed cost per call, ns per value); ns per value of
            the master's links (quick case, 129 lanes, and paper case, 201
            lanes) in one call and in the master's slices; and what of it is
            our slave's conversion of pythonfmu's Python lists.
batch-steps one batch of 201 lanes of the paper case's independent PEM plan
            through the FMUs and the monolithic engine: CPU milliseconds per
            communication step in alternating chunks of 10 steps (16 pairs,
            in one process: the machine's drift falls on both), their ratio
            (median, quartiles) and the values crossing per step.
quick-steps the same on the quick scenario at 41 lanes (B's batch) and 449
            (make run's), steps only.
step-split  where an FMU step's CPU time goes on the quick scenario (41 and
            449 lanes): the master's calls, the units' output groups and
            the shared numerics, ms per step.
car-blocks  the vehicle unit's products with its lanes (quick, 449 lanes;
            paper, 201): each matrix dense, as CSR and car by car
            (models.car_blocks), microseconds per product.
user-vehicle  the quick PEM end to end by every vehicle path (the FMUs built
            before the clock starts): the built-in batched unit, a C vehicle
            FMU one instance per lane (tests/data/user_vehicle/c_vehicle.py)
            and the built-in vehicle as a one-lane Python FMU one instance per
            lane, the built-in path again last; wall and CPU times (of all
            processes) and their ratios to the built-in path's mean.
steps       the monolithic engine's cost per step, quick and paper: the
            lane-independent work (ms per step) and the work per lane (us per
            lane and step), from the stepping loop timed at 1 and at N lanes
            (CPU time of this process, and wall), with what bounds them (one
            LU and one product of the step's size, timed alone); and the values
            crossing the FMU boundaries per lane and step (the master's links).

Peak memory is the resident-set maximum of this process and of its workers.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import sys
import threading
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import railquake.master  # noqa: E402,F401  (one BLAS thread)
from railquake.fmus import native  # noqa: E402
from railquake.fmus.build import build_unit, fmu_layer  # noqa: E402
from railquake.master import cosim, fmu_unit, variable_table  # noqa: E402
from railquake.master.batch import Batch, lanes_of  # noqa: E402
from railquake.master.run import execute, prepare_engine  # noqa: E402
from railquake.master.scenario import Scenario, load, to_toml  # noqa: E402
from railquake.models import excitation as ex  # noqa: E402
from railquake.models.monolithic import Monolithic  # noqa: E402
from railquake.models.system import System  # noqa: E402
from coupling_study import worst_errors  # noqa: E402  (bench/ is on sys.path)

OUT = ROOT / "results" / "bench"


def peak_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


def params(path, **changes):
    p = load(ROOT / path).params
    for key, val in changes.items():
        sec, k = key.split("__")
        p[sec][k] = val
    return p


def pem_batch(p, n_lanes: int, mean: bool = False):
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    pairs = n_lanes // 2
    return lanes_of(Batch("pem", mean, pem[:2 * pairs], (0, pairs)))


def report(label, **kv):
    kv = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in kv.items()}
    print(json.dumps({"case": label, **kv, "load_1min": round(os.getloadavg()[0], 2)}),
          flush=True)
    return kv
    return kv


def part_a():
    p = params("scenarios/paper_7_1.toml")
    t0 = time.perf_counter()
    sys_ = System(p, log=lambda m: None)
    mono = Monolithic(sys_)
    build = time.perf_counter() - t0
    one = mono.run_lanes(*pem_batch(p, 0, mean=True), out_every=10)
    lanes, grav = pem_batch(p, 40)
    batch = mono.run_lanes(lanes, grav, out_every=10)
    report("A paper monolithic", dofs_fe=sys_.full.n_dof,
           dofs_solved=mono.nv + mono.ns, modes=sys_.structure.n_modes, steps=one.steps,
           build_s=build, single_run_s=one.wall, batch40_s=batch.wall,
           per_lane_s=(batch.wall - one.wall) / 40,
           per_lane_over_single=(batch.wall - one.wall) / 40 / one.wall, peak_mb=peak_mb())


def part_b(cases=("scenarios/quick.toml", "scenarios/paper_7_1.toml"), n_lanes=40):
    from railquake.master.cosim import CosimEngine

    for path in cases:
        p = params(path)
        lanes, grav = pem_batch(p, n_lanes, mean=True)
        p["run"]["lanes"] = len(grav)
        mono = Monolithic(System(p)).run_lanes(lanes, grav, out_every=10)
        eng = CosimEngine(p)
        co = eng.run_lanes(lanes, grav, out_every=10)
        mv, sd = worst_errors(mono, co, with_mv(p, mono))
        report(f"B {Path(path).stem}", lanes=len(grav), steps=mono.steps,
               monolithic_s=mono.wall, cosim_s=co.wall, ratio=co.wall / mono.wall,
               worst_mv_error_pct=100 * mv[0], worst_mv_channel=mv[1],
               worst_sd_error_pct=100 * sd[0], worst_sd_channel=sd[1], peak_mb=peak_mb())


def with_mv(p, res) -> set:
    """The channels with a mean value: MV peak above 1e-6 of the largest of
    the channels of its unit.  The others are zero by symmetry (lateral
    channels on a straight track), and in a batch of one source's lanes
    their SD is near zero too, so the SD floor of coupling_study.worst_errors
    would compare round-off with round-off."""
    from railquake.models.outline import outline

    unit = {c.name: c.unit for c in outline(p).channels}
    peak = {n: float(np.abs(res.values[i, :, 0]).max()) for i, n in enumerate(res.names)}
    top = {}
    for n, v in peak.items():
        top[unit[n]] = max(top.get(unit[n], 0.0), v)
    return {n for n, v in peak.items() if v > 1e-6 * top[unit[n]]}


class TreeMemory:
    """The largest resident set of this process and its workers together,
    sampled every ``every`` seconds in a thread (psutil, which the test
    extra brings; None without it)."""

    def __init__(self, every: float = 2.0):
        self.every, self.peak, self._stop = every, None, threading.Event()

    def _sample(self) -> None:
        import psutil

        me = psutil.Process()
        while not self._stop.wait(self.every):
            rss = 0
            for proc in [me, *me.children(recursive=True)]:
                try:
                    rss += proc.memory_info().rss
                except psutil.Error:  # a worker that just ended
                    pass
            self.peak = max(self.peak or 0, rss / 2**20)

    def __enter__(self):
        try:
            import psutil  # noqa: F401
        except ImportError:
            return self
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()


def run_end_to_end(label, sc: Scenario, method="pem", engine="cosim", workers=0):
    """The run as `railquake run` makes it, timed from after the FMUs and the
    modal reduction are in the cache (as a second run finds them): the
    units' loading and initialization per batch are inside the time."""
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / f"{label}.h5"
    prepare_engine(engine, sc.params)
    t0 = time.perf_counter()
    with TreeMemory() as mem:
        execute(sc, method, engine, out, workers, progress=False)
    return report(label, method=method, engine=engine, wall_s=time.perf_counter() - t0,
                  peak_mb=peak_mb(), peak_all_processes_mb=mem.peak)


def scenario(path, **changes) -> Scenario:
    p = params(path, **changes)
    return Scenario(None, to_toml(p), p)


def part_quick():
    run_end_to_end("quick PEM cosim (make run)", scenario("scenarios/quick.toml"))


def part_quick_one_worker():
    """make run's PEM in one process (set-up included), through the FMUs and
    through the monolithic engine, one after the other: issue 21's whole-run
    ratio."""
    walls = {}
    for engine in ("cosim", "monolithic"):
        sc = scenario("scenarios/quick.toml")
        prepare_engine(engine, sc.params)  # the builds outside the GC time
        with _timed_parts(RUN_PARTS) as parts, _gc_time() as gc_s:
            r = run_end_to_end(f"quick PEM {engine}, one worker", sc, engine=engine, workers=1)
        walls[engine] = r["wall_s"]
        if engine == "cosim":  # where the FMU run's time went (wall seconds)
            setup = parts.get("batch set-up", 0.0)
            report("quick PEM cosim, one worker: split", unit_files_s=parts.get("unit files", 0.0),
                   batch_setup_without_unit_files_s=setup - parts.get("unit files", 0.0),
                   steps_s=parts.get("steps", 0.0), gc_s=gc_s[0], gc_full_collections=gc_s[1],
                   rest_s=r["wall_s"] - setup - parts.get("steps", 0.0))
    report("quick PEM one worker, FMUs / monolithic", ratio=walls["cosim"] / walls["monolithic"])


class _gc_time:
    """[seconds in Python's garbage collector, full collections] while open."""

    def __enter__(self):
        self.total, self._t0 = [0.0, 0], 0.0
        gc.callbacks.append(self._callback)
        return self.total

    def _callback(self, phase, info):
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.total[0] += time.perf_counter() - self._t0
            self.total[1] += info["generation"] == 2

    def __exit__(self, *exc):
        gc.callbacks.remove(self._callback)


def part_setup(path="scenarios/quick.toml"):
    """The FMU path's set-up outside the steps, in this process (wall): per
    unit file its variable table parsed from the modelDescription against
    read from the cache (master.variable_table.read_variables), then per batch
    (the first two of the PEM plan) CosimRun's set-up and its parts: the
    units' instantiation (the first in a process declares the variables),
    the links, the initialization."""
    p = params(path)
    prepare_engine("cosim", p)
    eng = cosim.CosimEngine(p)
    for kind, f in eng.paths.items():
        t0 = time.perf_counter()
        n = len(variable_table.parse_variables(f)[2])
        t1 = time.perf_counter()
        variable_table.read_variables(f)
        t2 = time.perf_counter()
        eng.unit_file(kind)
        report(f"setup {kind} variables", variables=n, parse_s=t1 - t0, cached_s=t2 - t1,
               unit_file_s=time.perf_counter() - t2)
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    L = eng.lanes
    for b in range(2):
        lanes = ex.LaneSet(0, pem[b * L:(b + 1) * L])
        n = len(pem[b * L:(b + 1) * L])
        table = {k: np.concatenate([v, np.zeros(L - n, dtype=v.dtype)])
                 for k, v in lanes.table().items()}
        with _timed_parts() as parts:
            t0 = time.perf_counter()
            run = cosim.CosimRun(eng, table, np.zeros(L))
            total = time.perf_counter() - t0
        run.close()
        report(f"setup batch {b + 1}", lanes=L, total_s=total,
               **{f"{k}_s": v for k, v in parts.items()})


class _timed_parts:
    """Wall seconds spent in each of ``parts`` ((owner, attribute, label)
    of functions) while open; by default the parts of CosimRun's set-up."""

    PARTS = ((fmu_unit.FmuUnit, "__init__", "instantiate"), (cosim, "link", "links"),
             (cosim.CosimRun, "_initialize", "initialize"))

    def __init__(self, parts=PARTS):
        self.parts = parts

    def __enter__(self):
        self.times, self.saved = {}, []
        for owner, name, label in self.parts:
            f = getattr(owner, name)
            self.saved.append((owner, name, f))
            setattr(owner, name, self._timed(f, label))
        return self.times

    def _timed(self, f, label):
        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                self.times[label] = self.times.get(label, 0.0) + time.perf_counter() - t0
        return timed

    def __exit__(self, *exc):
        for owner, name, f in self.saved:
            setattr(owner, name, f)


# a whole FMU run's parts: the unit files read (once per engine), each
# batch's set-up (the unit files included) and its steps
RUN_PARTS = ((cosim.CosimEngine, "unit_file", "unit files"),
             (cosim.CosimRun, "__init__", "batch set-up"), (cosim.CosimRun, "loop", "steps"))


def lanes_per_worker(p, workers: int = 2, most: int | None = None) -> int:
    """Lanes per batch that give every worker the same number of equal
    batches (each batch pays the same fixed per-step work), at most ``most``
    lanes (default the scenario's run.lanes: every lane is a set of FMI
    variables, the paper's structure unit has about 1300 per lane)."""
    most = most or p["run"]["lanes"]
    n = len(ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)[0]) + 1
    rounds = -(-n // (workers * most))
    return -(-n // (workers * rounds))


def part_paper_pem(combines=("paper", "independent")):
    for combine in combines:
        p = params("scenarios/paper_7_1.toml", pem__combine=combine)
        lanes = lanes_per_worker(p)
        sc = scenario("scenarios/paper_7_1.toml", pem__combine=combine, run__lanes=lanes)
        run_end_to_end(f"paper PEM 200 {combine} cosim, {lanes} lanes per batch", sc)


def part_paper_mcm(n=64):
    p = params("scenarios/paper_7_1.toml")
    lanes, grav = lanes_of(Batch("mcm", False, samples=(0, n)))
    p["run"]["lanes"] = n
    from railquake.master.cosim import CosimEngine

    for label, eng in (("monolithic", Monolithic(System(p))), ("cosim", CosimEngine(p))):
        r = eng.run_lanes(lanes, grav, out_every=10)
        report(f"paper MCM {label}", samples=n, wall_s=r.wall, s_per_sample=r.wall / n,
               extrapolated_1500_h_2_workers=r.wall / n * 1500 / 2 / 3600, peak_mb=peak_mb())


def part_scaling():
    for nf in (8, 16, 32):
        run_end_to_end(f"scaling frequencies {nf}", scenario(
            "scenarios/quick.toml", pem__n_irregularity=nf, pem__n_seismic=nf))
    for ns in (64, 128, 256):
        run_end_to_end(f"scaling samples {ns}", scenario("scenarios/quick.toml",
                                                         mcm__n_samples=ns), method="mcm")
    for spans in (3, 6, 12):
        run_end_to_end(f"scaling spans {spans}", scenario("scenarios/quick.toml",
                                                          bridge__n_spans=spans))


def _stepping(mono, p, lanes, gravity, steps: int, warm: int = 0, every: int = 1):
    """CPU and wall seconds of ``steps`` steps of a batch (advance, and the
    outputs every ``every``-th step as the runs do), after ``warm`` steps."""
    exc = lanes.excitation(p, mono.speed)
    grav = np.asarray(gravity, float)
    st = mono.begin(exc, grav)
    for k in range(warm + steps):
        if k == warm:
            c0, w0 = time.process_time(), time.perf_counter()
        st = mono.advance(st, exc, grav)
        if (k + 1) % every == 0:
            mono.outputs(st.t, st.X, st.V, st.A, st.ops, st.values, grav, rows=st.rows)
    return time.process_time() - c0, time.perf_counter() - w0


def _floor(n: int, rows: int, reps: int = 20):
    """ms of one LU of an n x n matrix and of one (n x rows) (rows x n)
    product: what a step's lane-independent work cannot go below."""
    import scipy.linalg as sla

    rng = np.random.default_rng(0)
    A = rng.standard_normal((n, n)) + n * np.eye(n)
    L, Z = rng.standard_normal((rows, n)), rng.standard_normal((rows, n))
    c0 = time.process_time()
    for _ in range(reps):
        sla.lu_factor(A, check_finite=False)
    lu = (time.process_time() - c0) / reps
    c0 = time.process_time()
    for _ in range(reps):
        Z.T @ L
    return 1e3 * lu, 1e3 * (time.process_time() - c0) / reps


def fmu_values_per_lane(path="scenarios/quick.toml"):
    """Values crossing the FMU boundaries per lane and solver step, by kind
    of lane: every output the master reads and writes to another unit's
    input (the links of master.cosim, gauss-seidel; values the lane table
    makes zero do not cross, fmus.protocol.exchanged), and the report
    channels it reads, counted from the variables of units built with one
    lane.  Kinds: the mean lane, a pseudo-excitation of one track
    irregularity and of one ground direction (independent sources), an MCM
    sample (every source)."""
    from railquake.master import cosim

    p = params(path)
    p["run"]["lanes"] = 1
    eng = cosim.CosimEngine(p)
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    first = {lane.source: lane for lane in reversed(pem)}
    kinds = {"mean": (ex.LaneSet(1), 1.0),
             "pem_vertical": (ex.LaneSet(0, [first["vertical"]]), 0.0),
             "pem_seismic_y": (ex.LaneSet(0, [first["seismic_y"]]), 0.0),
             "sample": (ex.LaneSet(0, [], range(1)), 1.0)}
    m = int(round(p["cosim"]["step"] / p["solver"]["dt"]))
    out = {}
    for kind, (lanes, gravity) in kinds.items():
        with cosim.CosimRun(eng, lanes.table(), np.array([gravity])) as run:
            out[kind] = (run.values_per_step() + len(eng.channels)) / m
    return out


def part_steps(cases=(("scenarios/quick.toml", 193, 400), ("scenarios/paper_7_1.toml", 201, 60))):
    for path, n, steps in cases:
        p = params(path)
        mono = Monolithic(System(p))
        # the mean lane alone, then with n - 1 pseudo-excitation lanes
        c1, w1 = _stepping(mono, p, *pem_batch(p, 0, mean=True), steps)
        lanes, grav = pem_batch(p, n - 1, mean=True)
        cn, wn = _stepping(mono, p, lanes, grav, steps)
        n = len(grav)
        fixed = lambda a, b: 1e3 * (a * n - b) / (n - 1) / steps
        lane = lambda a, b: 1e6 * (b - a) / (n - 1) / steps
        nr = mono.sys.contacts.n * 2
        lu_ms, gemm_ms = _floor(mono.ns, nr)
        lu_all_ms, _ = _floor(mono.nv + mono.ns, nr, reps=5)
        try:
            per_step = fmu_values_per_lane(path)
        except Exception as e:  # the FMUs need building: say so, keep the rest
            per_step = f"not measured: {e}"
        report(f"steps {Path(path).stem}", dofs_solved=mono.nv + mono.ns,
               structure=mono.ns, contact_rows=nr, lanes=n, steps=steps,
               fixed_ms_per_step_cpu=fixed(c1, cn), per_lane_us_per_step_cpu=lane(c1, cn),
               fixed_ms_per_step_wall=fixed(w1, wn), per_lane_us_per_step_wall=lane(w1, wn),
               floor_lu_structure_ms=lu_ms, floor_lu_coupled_ms=lu_all_ms,
               floor_product_ms=gemm_ms,
               fmu_values_per_lane_and_step=per_step, peak_mb=peak_mb())


def alternating_steps(eng, mono, p, lanes, gravity, chunk: int = 10, pairs: int = 16,
                      warm: int = 20):
    """CPU ms per communication step of one batch through the FMUs and through
    the monolithic engine, in one process, in alternating chunks of ``chunk``
    steps (``pairs`` of them, the first of a pair swapped every other pair),
    the channels read every run.output_every steps as the runs do: the
    machine's drift over a minute (up to 25 % here) falls on both engines
    alike.  (medians of each, median and quartiles of the pairs' ratios)."""
    every = p["run"]["output_every"]
    H = p["cosim"]["step"]
    m = int(round(H / p["solver"]["dt"]))
    exc = lanes.excitation(p, mono.speed)
    grav = np.asarray(gravity, float)
    with cosim.CosimRun(eng, lanes.table(), grav) as run:
        read, state = run._read_channels, {"k": 0, "st": mono.begin(exc, grav), "km": 0}

        def fmu(n):
            c0 = time.process_time()
            for _ in range(n):
                k = state["k"]
                run.step(k * H, H, read if (k + 1) % (every // m) == 0 else None)
                state["k"] = k + 1
            return 1e3 * (time.process_time() - c0) / n

        def monolithic(n):
            c0 = time.process_time()
            for _ in range(n * m):
                st = state["st"] = mono.advance(state["st"], exc, grav)
                state["km"] += 1
                if state["km"] % every == 0:
                    mono.outputs(st.t, st.X, st.V, st.A, st.ops, st.values, grav,
                                 rows=st.rows)
            return 1e3 * (time.process_time() - c0) / n

        fmu(warm), monolithic(warm)
        got = []
        for i in range(pairs):
            if i % 2:
                b = monolithic(chunk)
                a = fmu(chunk)
            else:
                a = fmu(chunk)
                b = monolithic(chunk)
            got.append((a, b))
        values = run.values_per_step()
    a, b = np.array(got).T
    r = a / b
    return dict(ms_per_step=float(np.median(a)), ms_per_step_monolithic=float(np.median(b)),
                ratio=float(np.median(r)), ratio_q1=float(np.quantile(r, 0.25)),
                ratio_q3=float(np.quantile(r, 0.75)), chunk=chunk, pairs=pairs,
                values_per_step=values)


def part_batch_steps(starts=(0, 1700), n_lanes=201, chunk=10, pairs=16):
    """Milliseconds per communication step (CPU) of one batch of the paper
    case's independent PEM plan (200 frequencies) through the FMUs and
    through the monolithic engine, alternating (alternating_steps): a batch
    of the default size starting at each lane of ``starts`` (0: vertical,
    1700: seismic_y).  The whole run is twelve such batches of 8320 steps,
    six per worker."""
    p = params("scenarios/paper_7_1.toml")
    p["pem"]["n_irregularity"] = p["pem"]["n_seismic"] = 200
    p["run"]["lanes"] = n_lanes
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    eng, mono = cosim.CosimEngine(p), Monolithic(System(p))
    for start in starts:
        sel = ex.LaneSet(0, pem[start:start + n_lanes])
        got = alternating_steps(eng, mono, p, sel, np.zeros(n_lanes), chunk, pairs)
        report(f"batch steps paper {start}-{start + n_lanes - 1}",
               sources=sorted({lane.source for lane in pem[start:start + n_lanes]}),
               lanes=n_lanes, **got, batch_of_8320_steps_s=got["ms_per_step"] * 8.32,
               peak_mb=peak_mb())


def part_quick_steps(sizes=(41, 449), chunk=20, pairs=20):
    """The same on the quick scenario (issue 21's quick step ratio): the
    mean lane and PEM lanes, 41 lanes (``--part B``'s batch) and 449
    (make run's), steps only, alternating."""
    for n in sizes:
        p = params("scenarios/quick.toml")
        lanes, grav = pem_batch(p, n - 1, mean=True)
        p["run"]["lanes"] = len(grav)
        got = alternating_steps(cosim.CosimEngine(p), Monolithic(System(p)), p, lanes, grav,
                                chunk, pairs)
        report(f"quick steps {len(grav)} lanes", lanes=len(grav), **got, peak_mb=peak_mb())


def part_step_split(sizes=(41, 449), steps=100, warm=20):
    """Where an FMU step's CPU time goes (quick, the mean lane and PEM
    lanes): the master's calls, the units' methods and their output groups
    and the shared numerics, each wrapped in a CPU-time accumulator (a few
    microseconds of overhead per call), ms per communication step.  Nested:
    a call's time includes what it calls."""
    import collections
    import functools

    from railquake.fmus import base as fb
    from railquake.models import cosim_sides, coupled_solver
    from railquake.models.excitation import lanes as exl

    acc, cnt = collections.defaultdict(float), collections.Counter()

    def timed(label, f, by_unit=False):
        @functools.wraps(f)
        def g(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:  # a slave's method under its unit's class name
                key = f"{type(a[0]).__name__}.{label}" if by_unit else label
                acc[key] += time.process_time() - c0
                cnt[key] += 1
        return g

    saved = []

    def wrap(cls, name):
        saved.append((cls, name, cls.__dict__[name]))
        by_unit = cls is fb.VectorSlave
        setattr(cls, name, timed(name if by_unit else f"{cls.__name__}.{name}",
                                 cls.__dict__[name], by_unit))

    # the units' output groups, by name (a wrapped group is not found by
    # VectorSlave.compute_group, which only the Jacobi ordering's predicted
    # motion calls: the default Gauss-Seidel's steps are measured as they run)
    def group(self, indices, compute):
        return group.orig(self, indices,
                          timed(f"output {type(self).__name__}.{compute.__name__}", compute))

    group.orig = fb.VectorSlave.output_group
    targets = [(cosim.CosimRun, "step"), (cosim.CosimRun, "_check"),
               (cosim.CosimRun, "_read_channels"), (fmu_unit.FmuUnit, "do"),
               (fmu_unit.FmuUnit, "get"), (fmu_unit.FmuUnit, "set"),
               (fb.VectorSlave, "get_real_into"), (fb.VectorSlave, "set_real_from"),
               (fb.VectorSlave, "do_step"),
               (coupled_solver.CoupledSolver, "advance"),
               (cosim_sides.StructureSide, "freeze"), (cosim_sides.StructureSide, "_motion_of"),
               (cosim_sides.StructureSide, "outputs"), (cosim_sides.VehicleSide, "step"),
               (cosim_sides.VehicleSide, "forces_and_rates"),
               (exl.LaneExcitation, "__call__")]
    try:
        for cls, name in targets:
            wrap(cls, name)
        fb.VectorSlave.output_group = group
        for n in sizes:
            p = params("scenarios/quick.toml")
            lanes, grav = pem_batch(p, n - 1, mean=True)
            p["run"]["lanes"] = len(grav)
            every, H = p["run"]["output_every"], p["cosim"]["step"]
            m = int(round(H / p["solver"]["dt"]))
            with cosim.CosimRun(cosim.CosimEngine(p), lanes.table(), np.asarray(grav)) as run:
                for k in range(warm + steps):
                    if k == warm:
                        acc.clear(), cnt.clear()
                    run.step(k * H, H, run._read_channels
                             if (k + 1) % (every // m) == 0 else None)
            report(f"step split quick {len(grav)} lanes", steps=steps,
                   ms_per_step={k: round(1e3 * v / steps, 3)
                                for k, v in sorted(acc.items(), key=lambda kv: -kv[1])},
                   calls_per_step={k: cnt[k] / steps for k in acc})
    finally:
        fb.VectorSlave.output_group = group.orig
        for cls, name, f in saved:
            setattr(cls, name, f)


SWEEP = (1, 10**3, 8192, 10**4, 10**5)


def part_marshal(cases=(("scenarios/quick.toml", 129), ("scenarios/paper_7_1.toml", 201)),
                 reps=10):
    """The cost of the FMU boundary: the sweep of values per call on both FMI
    layers (marshal_sweep), then each of the master's links (the wheelset
    motion, the suspension forces and the excitation of a batch of PEM
    lanes), read with the outputs already computed (the boundary alone) and
    set into the other unit, in one call and in slices of
    master.fmu_unit.CHUNK values (what the master does): nanoseconds per
    value, our slave's Python side included."""
    marshal_sweep(reps=reps)
    chunk, buffer_chunk = fmu_unit.CHUNK, fmu_unit.BUFFER_CHUNK
    for path, n_lanes in cases:
        p = params(path)
        p["run"]["lanes"] = n_lanes
        p["pem"]["n_irregularity"] = p["pem"]["n_seismic"] = 200  # enough vertical lanes
        pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
        H = p["cosim"]["step"]
        eng = cosim.CosimEngine(p)
        with cosim.CosimRun(eng, ex.LaneSet(0, pem[:n_lanes]).table(),
                            np.zeros(n_lanes)) as run:
            for k in range(5):
                run.step(k * H, H)
            for name, lk in (("motion", run.l_q), ("forces", run.l_f), ("excitation", run.l_exc)):
                lk.src.get(lk.get)  # the outputs computed once
                out = {}
                for label, size in (("one_call", 10**9), ("slices", chunk)):
                    fmu_unit.CHUNK = fmu_unit.BUFFER_CHUNK = size
                    get, put = lk.src.block(lk.names), lk.dst.block(lk.names)
                    per = lambda fn: (min(timeit.repeat(fn, number=reps, repeat=5)) / reps
                                      / len(lk.names))
                    out[f"get_ns_{label}"] = 1e9 * per(lambda: lk.src.get(get))
                    out[f"set_ns_{label}"] = 1e9 * per(lambda: lk.dst.set(put, get.val))
                fmu_unit.CHUNK, fmu_unit.BUFFER_CHUNK = chunk, buffer_chunk
                report(f"marshal {Path(path).stem} {name}", lanes=n_lanes,
                       values=len(lk.names), chunk=chunk, layer=fmu_layer(lk.src.path), **out)
    list_conversion(chunk, reps)


def marshal_sweep(path="scenarios/paper_7_1.toml", n_lanes=201, sizes=SWEEP, reps=10,
                  layers=("compiled", "stock")):
    """Microseconds per fmi2GetReal / fmi2SetReal call of ``sizes`` values
    (one call each, the vehicle unit's Real inputs of a paper batch: no
    output is computed, the boundary alone), on our compiled FMI layer and on
    pythonfmu's stock binary (the units built with RAILQUAKE_FMI_LAYER=stock),
    one after the other; with the fixed cost per call (a call of one value)
    and the cost of each value added to it, per direction."""
    p = params(path)
    p["run"]["lanes"] = n_lanes
    text, variant = to_toml(p), p["train"]["vehicle_model"]
    chunk = fmu_unit.CHUNK
    for layer in layers:
        old = os.environ.pop(native.ENV, None)
        if layer == "stock":
            os.environ[native.ENV] = "stock"
        try:
            fmu = build_unit("vehicle", text, n_lanes, None, variant, log=print)
        finally:
            os.environ.pop(native.ENV, None)
            if old is not None:
                os.environ[native.ENV] = old
        u = fmu_unit.FmuUnit(fmu, f"sweep-{layer}")
        try:
            names = u.names("input", "Real")
            fmu_unit.CHUNK = 10**9  # one call per block
            t_get, t_set = [], []
            for n in sizes:
                b = u.block(names[:n])
                vals = np.random.default_rng(n).normal(size=len(b.vr))
                number = max(1, reps * 1000 // max(n, 1000))
                per = lambda fn: min(timeit.repeat(fn, number=number, repeat=5)) / number
                t_set.append(per(lambda: u.set(b, vals)))
                t_get.append(per(lambda: u.get(b)))
            fmu_unit.CHUNK = chunk
            n_ok = [n for n in sizes if n <= len(names)]
            out = {"layer": fmu_layer(fmu), "values": n_ok}
            for d, t in (("get", t_get), ("set", t_set)):
                out[f"{d}_us_per_call"] = [round(1e6 * x, 2) for x in t]
                # the fixed cost: a call of one value; a value's: the
                # difference to it over the values added, and the whole
                # call's cost per value at the master's slice
                out[f"{d}_fixed_us"] = 1e6 * t[0]
                out[f"{d}_ns_per_added_value"] = [
                    round(1e9 * (t[i] - t[0]) / (n - n_ok[0]), 2)
                    for i, n in enumerate(n_ok) if n > n_ok[0]]
                if 8192 in n_ok:
                    out[f"{d}_ns_per_value_at_8192"] = 1e9 * t[n_ok.index(8192)] / 8192
            report(f"marshal sweep {layer}", lanes=n_lanes, **out)
        finally:
            fmu_unit.CHUNK = chunk
            u.close()


def list_conversion(n: int, reps: int = 10) -> None:
    """Nanoseconds per value of what our slave does with pythonfmu's Python
    lists (fmus.base get_real / set_real), on lists of n fresh objects as
    pythonfmu builds them: the value references to an index array, the
    values to a float array, the array of outputs back to a list; and the
    check a cache of the reference arrays would need instead (comparing
    the list with the one seen before)."""
    import timeit

    refs = [int(i) for i in np.arange(10**5, 10**5 + n)]
    seen = [int(i) for i in np.arange(10**5, 10**5 + n)]  # equal, other objects
    vals = [float(i) for i in range(n)]
    arr = np.zeros(n)
    cases = {"refs_to_array": lambda: np.asarray(refs, dtype=np.intp),
             "values_to_array": lambda: np.asarray(vals, dtype=float),
             "array_to_list": lambda: arr.tolist(),
             "refs_equal_to_cached": lambda: refs == seen}
    out = {k: 1e9 * min(timeit.repeat(fn, number=reps * 10, repeat=5)) / (reps * 10) / n
           for k, fn in cases.items()}
    report("marshal list conversion (ns per value)", values=n, **out)


def part_mono(path="scenarios/quick.toml", n_lanes=40):
    p = params(path)
    lanes, grav = pem_batch(p, n_lanes, mean=True)
    mono = Monolithic(System(p))
    c0 = time.process_time()
    r = mono.run_lanes(lanes, grav, out_every=10)
    report(f"mono {Path(path).stem}", lanes=len(grav), steps=r.steps, wall_s=r.wall,
           cpu_s=time.process_time() - c0, peak_mb=peak_mb())


def part_user_vehicle(path="scenarios/quick.toml"):
    import importlib.util  # the test data's C vehicle generator, only for this part
    import tempfile

    from railquake.fmus.build import build_unit

    spec = importlib.util.spec_from_file_location(
        "c_vehicle", ROOT / "tests" / "data" / "user_vehicle" / "c_vehicle.py")
    c_vehicle = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(c_vehicle)
    p = params(path)
    tmp = Path(tempfile.mkdtemp(prefix="bench_user_vehicle_"))
    fmus = {"C vehicle FMU": c_vehicle.build(p, tmp),
            "one-lane Python vehicle FMU": build_unit("vehicle", to_toml(p), 1, None,
                                                      p["train"]["vehicle_model"])}
    cases = [("built-in batched", "")] + list(fmus.items()) + [("built-in batched", "")]
    def cpu() -> float:  # this process and its finished workers (the pool's)
        return sum(r.ru_utime + r.ru_stime for r in (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN)))

    walls, cpus = [], []
    for label, fmu in cases:
        sc = scenario(path, cosim__vehicle_fmu=str(fmu))
        prepare_engine("cosim", sc.params)  # the structure and excitation FMUs of its text
        c0 = cpu()
        walls.append(run_end_to_end(f"quick PEM, {label}", sc)["wall_s"])
        cpus.append(cpu() - c0)
        report(f"quick PEM, {label}", cpu_s=cpus[-1])
    for what, xs in (("wall", walls), ("CPU time", cpus)):
        ref = (xs[0] + xs[-1]) / 2
        report(f"quick PEM vehicle paths, {what} over the built-in batched path's mean",
               **{label: x / ref for (label, _), x in zip(cases[1:-1], xs[1:-1])},
               built_in_spread=abs(xs[-1] - xs[0]) / ref)


def part_car_blocks(cases=(("scenarios/quick.toml", 449), ("scenarios/paper_7_1.toml", 201)),
                    reps=300):
    """The vehicle side's matrices of the quick and the paper train applied
    to a batch of lanes: dense, CSR and car by car."""
    import scipy.sparse as sp

    from railquake.models import variants, vehicle
    from railquake.models.car_blocks import CarBlocks, car_product
    from railquake.models.coupled_solver import block_inverse
    from railquake.models.cosim_sides import VehicleSide, _dense
    from railquake.models.integrators import scheme

    for path, n in cases:
        p = params(path)
        train = System(p).train
        port = vehicle.stack_ports([variants.sprung_port(train.variant, c,
                                                         p["wheel_rail"]["wheel_radius"])
                                    for c in train.car_params])
        side = VehicleSide(port, scheme(p), n)
        rng = np.random.default_rng(0)
        got = {}
        cars = lambda a, k: CarBlocks(a, side.cars[k[0]], side.cars[k[1]])
        mats = {name: (np.asarray(getattr(port, name), float), k)
                for name, k in (("C", "xx"), ("K", "xx"), ("Bu", "xq"), ("Dx", "qx"),
                                ("Eu", "qq"), ("Ev", "qq"))}
        mats["A_inv"] = (_dense(block_inverse(port.M + side.sc.c1 * port.C
                                              + side.sc.c2 * port.K)), "xx")
        for name, (a, k) in mats.items():
            x = rng.standard_normal((a.shape[1], n))
            got[name] = {how: round(1e6 * timeit.timeit(lambda m=m: m @ x, number=reps) / reps, 1)
                         for how, m in (("dense", a), ("csr", sp.csr_matrix(a)),
                                        ("cars", cars(a, k)))}
            got[name]["fill_in_cars"] = round(cars(a, k).fill, 3)
            got[name]["chosen"] = type(car_product(a, side.cars[k[0]], side.cars[k[1]])).__name__
        report(f"car blocks {Path(path).stem}", lanes=n, cars=len(side.cars["x"]),
               us_per_product=got)


PARTS = {"A": part_a, "B": part_b, "quick": part_quick, "paper-pem": part_paper_pem,
         "paper-mcm": part_paper_mcm, "scaling": part_scaling,
         "steps": part_steps, "mono": part_mono, "batch-steps": part_batch_steps,
         "quick-steps": part_quick_steps, "step-split": part_step_split,
         "car-blocks": part_car_blocks,
         "marshal": part_marshal, "quick-one-worker": part_quick_one_worker,
         "setup": part_setup,
         "user-vehicle": part_user_vehicle}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", action="append", choices=sorted(PARTS))
    ap.add_argument("--combine", choices=("paper", "independent"),
                    help="paper-pem: only this form (default: both)")
    ap.add_argument("--chunk", type=int,
                    help="values per fmi2GetReal / fmi2SetReal call of the master "
                         "(master.fmu_unit.CHUNK and BUFFER_CHUNK; default: their values)")
    ap.add_argument("--samples", type=int,
                    help="paper-mcm: samples in its one batch (default 64)")
    args = ap.parse_args()
    if args.chunk:
        fmu_unit.CHUNK = fmu_unit.BUFFER_CHUNK = args.chunk
    for name in args.part or ["A", "B", "quick"]:
        if name == "paper-pem" and args.combine:
            part_paper_pem((args.combine,))
        elif name == "paper-mcm" and args.samples:
            part_paper_mcm(args.samples)
        else:
            PARTS[name]()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
