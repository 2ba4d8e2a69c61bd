"""Issue 24 item 1 on the paper case itself: each report channel's peak SD
with the track sources' variance from the case's own grid (``make paper``'s
results/paper/pem_mcm.h5: 200 log bins per track source) against the same
with finer grids, one run per source.

    python bench/paper_grid_check.py [--coarse results/paper/pem_mcm.h5]
        [--source vertical alignment cross_level gauge] [--bins 400]
        [--fine-dir results] [--workers 2]

A source's fine run is scenarios/paper/pem_mcm.toml with ``pem.sources`` =
that source and ``pem.n_irregularity = --bins`` (PEM only): its lanes are the
same linear responses as the coarse file's lanes of that source, on more
bins, so a channel's variance with the finer grids is the coarse total less
the coarse sources' parts plus the fine ones (the sources are independent,
docs/architecture.md).  Each fine file is kept in ``--fine-dir``
(``paper_grid_<source>_<bins>.h5``) and read again when its scenario is the
coarse one's with only those two keys changed.  Prints a markdown table of
every channel's change of sd_max (in the analysis window, as the files' own
statistics), worst first.  About 10 min a source at 400 bins on the project's
2 cores (801 lanes through the FMUs).
"""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import railquake.master  # noqa: E402,F401  (one BLAS thread)
from railquake.master.report import ReportError, check, window_mask  # noqa: E402
from railquake.master.run import execute  # noqa: E402
from railquake.master.scenario import ScenarioError, from_dict  # noqa: E402
from railquake.models.parameters import ParameterError, resolve  # noqa: E402
from railquake.models.parameters import TRACK_SOURCES as TRACK  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "scenarios" / "paper" / "pem_mcm.toml"
CHANGED = {("pem", "sources"), ("pem", "n_irregularity")}


def fine_scenario(source: str, bins: int):
    data = tomllib.loads(BASE.read_text())
    data.setdefault("pem", {}).update(sources=[source], n_irregularity=bins)
    return from_dict(data)


def same_but_grid(coarse: Path, fine: Path) -> bool:
    """Whether the fine file's scenario is the coarse one's with only
    pem.sources and pem.n_irregularity changed (MCM settings aside)."""
    def params(path):
        with h5py.File(path, "r") as f:
            return resolve(tomllib.loads(str(f.attrs["scenario"])))
    a, b = params(coarse), params(fine)
    return all(a[s][k] == b[s][k] for s in a if s != "mcm" for k in a[s]
               if (s, k) not in CHANGED)


def fine_file(args, source: str) -> Path:
    path = Path(args.fine_dir) / f"paper_grid_{source}_{args.bins}.h5"
    try:
        check(path)
        if same_but_grid(args.coarse, path):
            return path
    except ReportError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    return execute(fine_scenario(source, args.bins), "pem", "cosim", path,
                   workers=args.workers, progress=True)


def table(coarse: Path, fine: dict) -> list:
    """fine: source -> its fine file."""
    rows = []
    with h5py.File(coarse, "r") as a:
        t = a["time"][:]
        w = window_mask(a, t)
        finer = {}
        for src, path in fine.items():
            with h5py.File(path, "r") as b:
                if not np.allclose(t, b["time"][:]):
                    sys.exit(f"{path}: its instants differ from the coarse file's")
                finer[src] = {n: g[f"var/{src}"][:] for n, g in b["channels"].items()
                              if f"var/{src}" in g}
        for name, g in a["channels"].items():
            srcs = [s for s in fine if f"var/{s}" in g and name in finer[s]]
            if "sd" not in g or not srcs:
                continue
            total = g["sd"][:] ** 2
            part = sum(g[f"var/{s}"][:] for s in srcs)
            new = total - part + sum(finer[s][name] for s in srcs)
            sd_c, sd_f = np.sqrt(total[w].max()), np.sqrt(new[w].max())
            rows.append((name, sd_c / sd_f - 1, part[w].mean() / total[w].mean()))
    rows.sort(key=lambda r: -abs(r[1]))
    out = [f"| channel | sd_max, coarse / fine - 1 | the share of {', '.join(fine)} in the "
           "window's variance |", "|---|---|---|"]
    out += [f"| {n} | {100 * r:+.2f} % | {100 * s:.0f} % |" for n, r, s in rows]
    worst = max(abs(r[1]) for r in rows)
    out += ["", f"{len(rows)} channels: worst {100 * worst:.2f} %, median "
            f"{100 * float(np.median([abs(r[1]) for r in rows])):.2f} %"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coarse", type=Path, default=Path("results/paper/pem_mcm.h5"))
    ap.add_argument("--source", nargs="+", choices=TRACK, default=TRACK)
    ap.add_argument("--bins", type=int, default=400)
    ap.add_argument("--fine-dir", default="results")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    try:
        check(args.coarse)
        for s in args.source:  # every fine scenario checked before any run
            fine_scenario(s, args.bins)
    except (ReportError, ScenarioError, ParameterError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print("\n".join(table(args.coarse, {s: fine_file(args, s) for s in args.source})))


if __name__ == "__main__":
    main()
