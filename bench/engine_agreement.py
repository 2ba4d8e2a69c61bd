"""The FMUs against the monolithic engine on a scenario's PEM (issue 21,
item 6: the paper's studies through the FMUs): for every report channel,
the dominant vibration frequencies (DVFs) and the time-maximum PSD at each,
the peak of that PSD and the peak SD, of one file against the other.

    python bench/engine_agreement.py --scenario scenarios/paper/irregularity_only.toml \
        --set train.speed_kmh=300 [--out-dir bench/out] [--reuse]

Each engine's run is one process (``--workers``, default 1, so that the two
engines can run side by side on two cores with ``--engine``; without it
both run here one after the other).  Pass: every channel's DVFs are the same
frequencies (a peak on the edge of the DVF tests, a shoulder or a cut
within the tolerance, may be in one list and not the other: said so), and its time-maximum
PSD at every DVF of either file and its PSD peak agree within ``--psd-tol``
(default 0.5 %).  Prints a markdown table; exit 1 on a
failure.  The files are kept (``--reuse`` reads a complete one of the same
scenario instead of running it again).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import railquake.master  # noqa: E402,F401  (one BLAS thread)
from railquake.master.run import execute  # noqa: E402
from _cli import add_scenario_args, reusable, scenario_of  # noqa: E402  (bench/ is on sys.path)

ENGINES = ("cosim", "monolithic")


def run(sc, engine: str, path: Path, workers: int, reuse: bool) -> None:
    if reuse and reusable(path, sc.text):
        return
    t0 = time.perf_counter()
    execute(sc, "pem", engine, path, workers=workers, progress=False)
    print(f"{engine}: ran in {time.perf_counter() - t0:.0f} s", file=sys.stderr)


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def peaks(path: Path) -> tuple:
    """The file's common grid (Hz) and per PEM channel (DVFs, the
    time-maximum PSD on that grid, the peak SD)."""
    with h5py.File(path, "r") as f:
        return f["frequency_hz"][:], {
            name: ([float(x) for x in g.attrs["dominant_hz"]], g["psd/total"][:].max(axis=1),
                   float(g["sd"][:].max()))
            for name, g in f["channels"].items() if "psd" in g}


def nearest(fr, f_hz: float) -> int:
    return int(np.argmin(np.abs(fr - f_hz)))


def marginal(f_hz: float, s, fr, dvfs: list, tol: float) -> bool:
    """A DVF that one file lists and the other (PSD ``s``, DVFs ``dvfs``) not
    is a peak on the edge of models.random_vibration.dominant_frequencies'
    tests, which a change within ``tol`` moves: a local maximum by less than
    ``tol`` over a neighbour (a shoulder), or within ``tol`` of a cut (10 % of
    the largest, or the weakest of three listed)."""
    i = nearest(fr, f_hz)
    x = s[i]
    near = [s[j] for j in (i - 1, i + 1) if 0 <= j < len(s)]
    near += [0.1 * s.max()] + ([s[nearest(fr, dvfs[-1])]] if len(dvfs) == 3 else [])
    return any(abs(x - c) <= tol * x for c in near)


def compare(a_path: Path, b_path: Path, tol: float) -> bool:
    """a: the FMUs' file, b: the monolithic's.  Per channel: the DVF sets
    (apart from peaks at the list's cuts, said so), the PSD at every DVF of
    either, the PSD peak, the peak SD."""
    (_, a), (fr, b) = peaks(a_path), peaks(b_path)
    ok = True
    print("| channel | DVFs FMUs (Hz) | DVFs monolithic (Hz) | PSD at the DVFs | PSD peak "
          "| peak SD |")
    print("|---|---|---|---|---|---|")
    for name, (dvf_b, s_b, sd_b) in b.items():
        dvf_a, s_a, sd_a = a[name]
        odd = sorted(set(dvf_a) ^ set(dvf_b))
        cut = all(marginal(x, s_a, fr, dvf_a, tol) if x in dvf_b else
                  marginal(x, s_b, fr, dvf_b, tol) for x in odd)
        at = max((rel(s_a[i], s_b[i]) for i in
                  (nearest(fr, x) for x in set(dvf_a) | set(dvf_b))), default=0.0)
        peak, sd = rel(s_a.max(), s_b.max()), rel(sd_a, sd_b)
        good = cut and at <= tol and peak <= tol
        ok &= good
        note = "" if not odd else (" (a peak on the edge of the DVF tests)" if cut else " FAIL: DVFs differ")
        print(f"| {name} | {_hz(dvf_a)} | {_hz(dvf_b)} | {at:.3%} | {peak:.3%} | {sd:.3%} |"
              + note + ("" if good or not cut else " FAIL"))
    return ok


def _hz(xs) -> str:
    return ", ".join(f"{x:.2f}" for x in xs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scenario_args(ap)
    ap.add_argument("--engine", action="append", choices=ENGINES,
                    help="run only this engine (compare once both files exist)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out-dir", default="bench/out")
    ap.add_argument("--tag", default="agreement", help="file name stem")
    ap.add_argument("--psd-tol", type=float, default=0.005)
    ap.add_argument("--reuse", action="store_true")
    args = ap.parse_args()
    sc = scenario_of(args)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {e: out / f"{args.tag}_{e}.h5" for e in ENGINES}
    for engine in args.engine or ENGINES:
        run(sc, engine, paths[engine], args.workers, args.reuse)
    if not all(p.exists() for p in paths.values()):
        return 0
    print(f"scenario {args.scenario} {' '.join(args.set)}: FMUs against monolithic, "
          f"PSD tolerance {args.psd_tol:.1%}\n")
    ok = compare(paths["cosim"], paths["monolithic"], args.psd_tol)
    print(f"\n{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
