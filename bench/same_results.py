"""Compare two railquake results files dataset by dataset: the largest
difference of each numeric dataset relative to its largest magnitude, and
the attributes that differ.  Used to show that a change of structure left
the numbers as they were (to round-off).

    python bench/same_results.py A.h5 B.h5 [--tol 1e-9]

Exit code 0 when every dataset agrees within --tol, 1 otherwise.
"""
from __future__ import annotations

import argparse
import sys

import h5py
import numpy as np

SKIP_ATTRS = {"wall", "wall_s", "cpu_s", "created", "run_key", "version"}


def _datasets(f: h5py.File) -> dict:
    out = {}
    f.visititems(lambda name, obj: out.__setitem__(name, obj)
                 if isinstance(obj, h5py.Dataset) and name != "raw/batch_seconds"
                 else None)  # timings, not results
    return out


def compare(a_path: str, b_path: str, tol: float) -> int:
    worst, bad = 0.0, []
    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        da, db = _datasets(a), _datasets(b)
        for name in sorted(set(da) ^ set(db)):
            bad.append(f"{name}: only in {'A' if name in da else 'B'}")
        for name in sorted(set(da) & set(db)):
            x, y = da[name][()], db[name][()]
            if x.shape != y.shape:
                bad.append(f"{name}: shapes {x.shape} and {y.shape}")
                continue
            if x.dtype.kind not in "fiub":
                if not np.array_equal(x, y):
                    bad.append(f"{name}: differs")
                continue
            x, y = x.astype(float), y.astype(float)
            scale = max(np.nanmax(np.abs(x)) if x.size else 0.0, 1e-300)
            rel = float(np.nanmax(np.abs(x - y)) / scale) if x.size else 0.0
            worst = max(worst, rel)
            if rel > tol:
                bad.append(f"{name}: max |A - B| / max |A| = {rel:.3g}")
        for name, obj in (("/", a), *((n, a[n]) for n in a if n in b)):
            other = b[name]
            for k in set(obj.attrs) | set(other.attrs):
                if k in SKIP_ATTRS:
                    continue
                va, vb = obj.attrs.get(k), other.attrs.get(k)
                same = (np.allclose(va, vb, rtol=tol, atol=0)
                        if isinstance(va, (float, np.floating)) and vb is not None
                        else np.array_equal(np.asarray(va), np.asarray(vb)))
                if not same:
                    bad.append(f"{name} attribute {k}: {va!r} / {vb!r}")
    print(f"{len(da)} datasets compared; largest relative difference {worst:.3g}")
    for line in bad:
        print("  " + line)
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args()
    return compare(args.a, args.b, args.tol)


if __name__ == "__main__":
    sys.exit(main())
