"""The monolithic step against the same step of an older commit, in one
process (docs/performance.md, "Fixed work (2026-12-20, fourth session)").

    python bench/fixed_work.py --old main --case scenarios/paper_7_1.toml --lanes 1

The older commit's models/reduced.py and models/coupled_solver.py are read
with ``git show`` and loaded beside the package's; the reduced structure and
the reduced step of the older code are made over the same structure (its
band matrices read again from the reduction's file), and the two steps are
timed in alternation: CPU seconds (``time.process_time``) of ``--steps``
steps (advance and outputs, as bench_engines.py's ``_stepping``), medians of
``--reps``, the ratio new/old of the medians and the median of the ratios of
the pairs (old and new one after the other).  A loaded machine shifts both alike; the
ratio is what to compare.  First the two solves are compared on the same
inputs (largest difference relative to the largest value)."""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_engines import _floor, _stepping, params, pem_batch  # noqa: E402
from railquake.models import reduced  # noqa: E402
from railquake.models.monolithic import Monolithic  # noqa: E402
from railquake.models.system import System  # noqa: E402


def old_module(rev: str, path: str, name: str, tmp: Path):
    """``path`` at git revision ``rev`` as module railquake.models.<name>."""
    src = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    f = tmp / f"{name}.py"
    f.write_text(src)
    spec = importlib.util.spec_from_file_location(f"railquake.models.{name}", f)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def old_structure(old_reduced, red):
    """The older code's reduced structure over ``red``'s reduction."""
    o = object.__new__(old_reduced.ReducedStructure)
    o.__dict__.update(red.__dict__)
    with np.load(red.cache_file) as z:
        key = str(z["key"])
    o.bands = old_reduced._Bands(reduced.load(red.cache_file, key).band)
    o._cache, o._last = {}, None
    return o


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="main", help="the older commit (default main)")
    ap.add_argument("--case", default="scenarios/paper_7_1.toml")
    ap.add_argument("--lanes", type=int, default=1, help="1 (the mean lane) or more")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old_red_mod = old_module(a.old, "models/reduced.py", "_old_reduced", Path(tmp))
        old_cs_mod = old_module(a.old, "models/coupled_solver.py", "_old_coupled_solver",
                                Path(tmp))
    p = params(a.case)
    mono = Monolithic(System(p))
    new_step, new_con = mono._reduced, mono.sys.contacts
    old_con = copy.copy(new_con)
    old_con.structure = old_structure(old_red_mod, mono.sys.structure)
    old_step = old_cs_mod._ReducedStep(mono)
    old_step.red, old_step.con = old_con.structure, old_con
    lanes, grav = pem_batch(p, a.lanes - 1, mean=True)

    def use(step, con):
        mono._reduced, mono.sys.contacts, mono.sys.structure = step, con, con.structure

    # the two solves on the same inputs, along a run
    exc, g, sc = lanes.excitation(p, mono.speed), np.asarray(grav, float), mono.scheme
    use(new_step, new_con)
    st, worst = mono.begin(exc, g), 0.0
    for _ in range(30):
        up, vp = sc.predict(st.X, st.V, st.A)
        t1 = st.t + sc.dt
        vals = mono._with_ground(mono.sys.excite(exc, t1), t1, st.values)
        f = sc.load(st.F, mono.load(t1, new_con.ops(t1), vals, g))
        new, old = (s.solve(st.t + sc.tau, f, up, vp) for s in (new_step, old_step))
        worst = max(worst, float(np.abs(new - old).max() / np.abs(old).max()))
        st = mono.advance(st, exc, g)
    res = {"old": [], "new": []}
    for _ in range(a.reps):
        for name, step, con in (("old", old_step, old_con), ("new", new_step, new_con)):
            use(step, con)
            res[name].append(1e3 * _stepping(mono, p, lanes, grav, a.steps, 3)[0] / a.steps)
    use(new_step, new_con)
    o, n = float(np.median(res["old"])), float(np.median(res["new"]))
    lu, gemm = _floor(mono.ns, 2 * new_con.n, reps=10)
    print(json.dumps({"case": Path(a.case).stem, "lanes": len(grav), "old": a.old,
                      "solve_rel_diff": worst, "old_cpu_ms_per_step": round(o, 3),
                      "new_cpu_ms_per_step": round(n, 3), "ratio": round(n / o, 3),
                      "ratio_of_pairs": round(float(np.median(np.divide(res["new"],
                                                                        res["old"]))), 3),
                      "floor_lu_ms": round(lu, 3), "floor_product_ms": round(gemm, 3),
                      "runs": {k: [round(x, 3) for x in v] for k, v in res.items()}}))


if __name__ == "__main__":
    main()
