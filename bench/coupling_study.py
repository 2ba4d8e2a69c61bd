"""Communication-step study: the co-simulation of the three FMUs against the
monolithic reference, for both orderings and growing communication steps
(internal step 1 ms), and for a shrinking step (internal = communication).

Usage:  python bench/coupling_study.py [--scenario scenarios/quick.toml]
Prints a markdown table (the one in docs/coupling.md).
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import railquake.master  # noqa: E402,F401  (BLAS threads)
from railquake.master.cosim import CosimEngine  # noqa: E402
from railquake.master.batch import Batch, lanes_of  # noqa: E402
from railquake.master.scenario import load  # noqa: E402
from railquake.models import excitation as ex  # noqa: E402
from railquake.models.monolithic import Monolithic  # noqa: E402
from railquake.models.system import System  # noqa: E402


def lanes_for(p):
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    lanes, gravity = lanes_of(Batch("pem", True, pem, (0, len(pem) // 2)))
    p["run"]["lanes"] = len(gravity)
    return lanes, gravity


def converges(e1: float, e05: float) -> bool:
    """A channel's MV converges in dt when its error against the 0.25 ms
    reference shrinks with the step: at 0.5 ms at most half the error at
    1 ms (second order would give a quarter), or below 1 %."""
    return e05 <= 0.01 or e05 <= 0.5 * e1


def common_instants(ref, res):
    """Both runs at the instants they share (to 1 ns): runs with different
    steps end at different instants (the last output of a 1 ms run, 1.928 s,
    has no 8 ms-sampled partner), and a nearest-instant match there compares
    values 8 ms apart."""
    i_ref = np.searchsorted(ref.time, res.time - 1e-9)
    i_ref = np.minimum(i_ref, len(ref.time) - 1)
    keep = np.abs(ref.time[i_ref] - res.time) <= 1e-9
    return (replace(ref, time=ref.time[i_ref[keep]], values=ref.values[:, i_ref[keep]]),
            replace(res, time=res.time[keep], values=res.values[:, keep]))


def mv_errors(ref, res) -> dict:
    """Per channel: the MV error relative to the MV peak (channels whose MV
    vanishes by symmetry against a floor of 1e-6 of their peak SD), at the
    instants both runs have."""
    ref, res = common_instants(ref, res)
    r = ref.values
    sd = np.sqrt((r[:, :, 1::2] ** 2 + r[:, :, 2::2] ** 2).sum(axis=2))
    out = {}
    for i, name in enumerate(ref.names):
        peak = max(np.abs(r[i, :, 0]).max(), 1e-6 * sd[i].max())
        out[name] = float(np.abs(res.values[i, :, 0] - r[i, :, 0]).max() / peak)
    return out


def worst_errors(ref, res, mv_channels=None):
    """Largest MV error (of the MV peak, channels with a non-zero MV) and SD
    error (of the peak SD) over the report channels, with their channels, at
    the instants both runs have (``mv_channels``: the channels the MV error
    is taken over, default all)."""
    ref, res = common_instants(ref, res)
    sd = lambda v: np.sqrt((v[:, :, 1::2] ** 2 + v[:, :, 2::2] ** 2).sum(axis=2))
    s0, s1 = sd(ref.values), sd(res.values)
    mv, sdv = (0.0, ""), (0.0, "")
    for i, name in enumerate(ref.names):
        floor = 1e-6 * s0[i].max()
        peak = max(np.abs(ref.values[i, :, 0]).max(), floor)
        e = np.abs(res.values[i, :, 0] - ref.values[i, :, 0]).max() / peak
        if mv_channels is None or name in mv_channels:
            mv = max(mv, (e, name))
        sdv = max(sdv, (np.abs(s1[i] - s0[i]).max() / s0[i].max(), name))
    return mv, sdv


def study_base(doc: str) -> dict:
    """The study's scenario parameters from the command line: a scenario
    with few PEM frequencies per source (shared with bench/dt_study.py)."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--scenario", default="scenarios/quick.toml")
    ap.add_argument("--frequencies", type=int, default=3)
    args = ap.parse_args()
    base = load(args.scenario).params
    base["pem"]["n_irregularity"] = base["pem"]["n_seismic"] = args.frequencies
    return base


def main() -> None:
    base = study_base(__doc__.splitlines()[0])
    rows = []
    refs = {}

    def reference(dt):
        if dt not in refs:
            p = {k: dict(v) for k, v in base.items()}
            p["solver"]["dt"] = dt
            lanes, gravity = lanes_for(p)
            refs[dt] = Monolithic(System(p)).run_lanes(lanes, gravity)
        return refs[dt]

    # the channels whose MV converges in dt (the MV criterion leaves the others
    # out: impulses of the rail's curvature at element boundaries, A18)
    # on the instants the study compares (every 8 ms, as bench/dt_study.py)
    def every8(r):
        k = int(round(8e-3 / (r.time[1] - r.time[0])))
        return replace(r, time=r.time[::k], values=r.values[:, ::k])

    e1, e05 = (mv_errors(reference(2.5e-4), every8(reference(dt))) for dt in (1e-3, 5e-4))
    converging = {n for n in e1 if converges(e1[n], e05[n])}
    print("MV not converging in dt:", sorted(set(e1) - converging), flush=True)
    cases = [(o, 1e-3, m) for o in ("gauss-seidel", "jacobi") for m in (1, 2, 4, 8)]
    cases += [("gauss-seidel", dt, 1) for dt in (2e-3, 5e-4)]
    for ordering, dt, m in cases:
        p = {k: dict(v) for k, v in base.items()}
        p["solver"]["dt"], p["cosim"]["step"] = dt, m * dt
        p["cosim"]["ordering"] = ordering
        every = 8 * int(round(1e-3 / dt)) if dt < 1e-3 else 8
        p["run"]["output_every"] = every
        lanes, gravity = lanes_for(p)
        t0 = time.perf_counter()
        try:
            res = CosimEngine(p).run_lanes(lanes, gravity, out_every=every)
            wall = time.perf_counter() - t0
            mv, sd = worst_errors(reference(dt), res)
            conv = max((e, n) for n, e in mv_errors(reference(dt), res).items()
                       if n in converging)
            rows.append((ordering, dt, m * dt, f"{100 * mv[0]:.2f} ({mv[1]})",
                         f"{100 * conv[0]:.2f} ({conv[1]})",
                         f"{100 * sd[0]:.2f} ({sd[1]})", f"{wall:.0f}"))
        except FloatingPointError as e:
            rows.append((ordering, dt, m * dt, "diverged", "-", str(e)[:60], "-"))
        print(rows[-1], flush=True)
    print("\n| ordering | dt (ms) | comm. step (ms) | worst MV error, % (channel) | "
          "worst MV error of the channels whose MV converges in dt, % | "
          "worst SD error, % (channel) | wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for o, dt, h, mv, conv, sd, w in rows:
        print(f"| {o} | {dt * 1e3:g} | {h * 1e3:g} | {mv} | {conv} | {sd} | {w} |")


if __name__ == "__main__":
    main()
