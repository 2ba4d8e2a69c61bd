"""Irregularity grid study (issue 24): the PEM ``sd_max`` of every report
channel (the largest SD inside the analysis window, as the results file
stores it) for the grids given, against the first case (monolithic engine).

Usage:  python bench/irregularity_grid_study.py [--scenario scenarios/quick.toml]
            [--set train.speed_kmh=200 ...] [--cache DIR]
            track=log:400 track=log:16 track=adaptive:32
            track=log:400,seismic=linear:200 track=adaptive:32,seismic=adaptive:32

A case is a comma-separated list of ``track=<pem.grid>:<pem.n_irregularity>``
and ``seismic=<pem.seismic_grid>:<pem.n_seismic>``: the sources of that kind
run on that grid (the track case alone is the scenario with
``seismic.enabled = false``, the combined one the scenario itself).  The
sources are independent, so the variance contributions of every source are
computed once per grid and kept in ``--cache`` (npz, default
results/irregularity_grid_study), and a combined case adds them: a track
grid's contributions are the same with the ground motion on or off.  Prints
a markdown table of the deviations from the first case and, per case, the
worst channel and the largest estimated grid error of models.validity.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import railquake.master  # noqa: E402,F401  (BLAS threads)
from railquake.master.scenario import load  # noqa: E402
from railquake.models import excitation as ex  # noqa: E402
from railquake.models import validity  # noqa: E402
from railquake.models.analysis import analysis_window  # noqa: E402
from railquake.models.monolithic import Monolithic  # noqa: E402
from railquake.models.system import System  # noqa: E402

KEYS = {"track": ("grid", "n_irregularity", ex.TRACK),
        "seismic": ("seismic_grid", "n_seismic", ex.GROUND)}


def grid_params(base: dict, kind: str, spec: str) -> dict:
    """The scenario with only the sources of ``kind`` on, on grid ``spec``."""
    grid_key, n_key, sources = KEYS[kind]
    g, n = spec.split(":")
    return {**base, "pem": {**base["pem"], grid_key: g, n_key: int(n), "sources": sources},
            "irregularity": {**base["irregularity"], "enabled": kind == "track"},
            "seismic": {**base["seismic"], "enabled": kind == "seismic"}}


def cache_path(p: dict, bins: dict, kind: str, spec: str, cache: Path) -> Path:
    """The scenario without its PEM keys and the bins themselves (a change of
    a grid's rule is a new entry)."""
    ident = {k: v for k, v in p.items() if k not in ("run", "mcm", "cosim", "safety", "pem")}
    h = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode())
    for s, (w, dw) in bins.items():
        h.update(s.encode() + w.tobytes() + dw.tobytes())
    return cache / f"{kind}-{spec.replace(':', '_')}-{h.hexdigest()[:16]}.npz"


def contributions(base: dict, system, kind: str, spec: str, cache: Path, lanes: int) -> dict:
    """source -> (w rad/s, dw rad/s, c (n_channels, n_t, n_bins)), the
    variance contributions Re^2 + Im^2 of every bin (cached)."""
    p = grid_params(base, kind, spec)
    speed = system.axles.speed
    plan, bins = ex.pem_plan(p, speed)
    path = cache_path(p, bins, kind, spec, cache)
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            return {s: (z[f"{s}_w"], z[f"{s}_dw"], z[f"{s}_c"]) for s in z["sources"]}, \
                z["time"], list(z["names"])
    t0 = time.perf_counter()
    chunks = []
    for a in range(0, len(plan), lanes):
        res = Monolithic(system).run(ex.pem_excitation(plan[a:a + lanes], p, speed),
                                     np.zeros(len(plan[a:a + lanes])), out_every=5,
                                     extremes=False)
        chunks.append(res.values[:, :, 0::2] ** 2 + res.values[:, :, 1::2] ** 2)
    print(f"{kind}={spec}: {len(plan)} lanes, {time.perf_counter() - t0:.0f} s",
          file=sys.stderr, flush=True)
    c = np.concatenate(chunks, axis=2)
    out, row = {}, 0
    for s, (w, dw) in bins.items():
        out[s] = (w, dw, c[:, :, row:row + len(w)])
        row += len(w)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, sources=np.array(list(out)), time=res.time, names=np.array(res.names),
             **{f"{s}_{n}": v for s, t in out.items() for n, v in zip(("w", "dw", "c"), t)})
    return out, res.time, res.names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/quick.toml")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--cache", default="results/irregularity_grid_study")
    ap.add_argument("--lanes", type=int, default=400, help="lanes per batch")
    ap.add_argument("cases", nargs="+", help="track=log:400[,seismic=linear:200] ...")
    args = ap.parse_args()
    base = load(args.scenario).params
    for item in args.set:
        key, value = item.split("=", 1)
        section, name = key.split(".")
        base[section][name] = tomllib.loads(f"v = {value}")["v"]
    system = System(base)
    window, sd_max, errors = None, {}, {}
    for case in args.cases:
        var, per_source = 0.0, {}
        for item in case.split(","):
            kind, spec = item.split("=")
            src, t, names = contributions(base, system, kind, spec, Path(args.cache),
                                          args.lanes)
            window = window or analysis_window(base, system.duration, t)
            m = window.mask(t)
            for s, (w, dw, c) in src.items():
                var = var + c.sum(axis=2)
                per_source[s] = (w, dw, c[:, m].mean(axis=1))  # window-mean per bin
        sd = np.sqrt(var[:, m])
        sd_max[case] = dict(zip(names, sd.max(axis=1)))
        est = validity.grid_errors(per_source)
        errors[case] = {n: e for n, e in zip(names, est) if e is not None}
    ref = sd_max[args.cases[0]]
    others = args.cases[1:]
    print("| channel | " + " | ".join(others) + " |")
    print("|---|" + "---|" * len(others))
    worst = {g: (0.0, "") for g in others}
    for ch, r in ref.items():
        if r < 1e-12:
            continue
        e = {g: sd_max[g][ch] / r - 1 for g in others}
        for g in worst:
            if abs(e[g]) > worst[g][0]:
                worst[g] = (abs(e[g]), ch)
        print(f"| {ch} | " + " | ".join(f"{100 * e[g]:+.2f} %" for g in e) + " |")
    print("| **worst** | " + " | ".join(f"{100 * w:.2f} % ({c})" for w, c in worst.values())
          + " |")
    print()
    for case in args.cases:
        top = max(errors[case].items(), key=lambda kv: kv[1][0], default=None)
        if top:
            print(f"{case}: largest estimated grid error of a channel's variance "
                  f"{100 * top[1][0]:.2f} % ({top[0]}, {top[1][1]})")


if __name__ == "__main__":
    main()
