"""Shared fixtures and small helpers of the verification tests.

Nothing here computes a reference value: the helpers build small models from
``models.beam`` / ``models.assembly`` and step them with the project's own
``models.integrators`` schemes; every test compares those against a closed
form, a textbook matrix or the paper's numbers.
"""
from __future__ import annotations

import fcntl
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from railquake.models import beam  # noqa: E402
from railquake.models.assembly import Assembler  # noqa: E402
from railquake.models.integrators import Scheme  # noqa: E402
from railquake.models.parameters import defaults  # noqa: E402
from railquake.models.recorder import RunResult  # noqa: E402
from railquake.models.track_bridge import BeamLine  # noqa: E402

# paper Table 2 girder (the torsion values are the project's A11 assumptions,
# they only matter for keeping the bare beam non-singular)
GIRDER = dict(E=3.45e10, Iy=12.744, Iz=96.435, mass=2.972e4, GJ=3.6e11, rho_ip=2.9e5)
SPAN = 32.0
N_ELEMENTS = 51  # 32/51 m elements: midspan falls inside an element, not on a node


@pytest.fixture
def params():
    """Fresh copy of the paper-default parameter dict."""
    return defaults()


@pytest.fixture(scope="session")
def paper_system():
    """The paper's model (15 spans, 8 cars) with the full FE structure, built
    once per session.  ``solver.structure = "full"`` avoids the modal
    reduction (an eigen-solve up to 150 Hz, cached on disk) that the tests do
    not need; ``system.full`` is the FE model either way."""
    from railquake.models.system import System

    p = defaults()
    if "structure" in p["solver"]:
        p["solver"]["structure"] = "full"
    return System(p)


# ------------------------------------------------------- shared by the session
# Work that several test files need identically (the same FMUs, the same run)
# is done once per test session, not once per file: in a folder all
# pytest-xdist workers of the session share (each worker's base temp is a
# sub-folder of it), the first worker to need an item computes it under a
# lock on the item while another that needs it waits, then reads it.  A new
# session starts empty, so every session still builds and runs everything
# once with the code under test.
@pytest.fixture(scope="session")
def session_dir(tmp_path_factory) -> Path:
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    d = root / "shared"
    d.mkdir(exist_ok=True)
    return d


@pytest.fixture(scope="session")
def session_fmu_dir(session_dir) -> Path:
    """An FMU cache folder (fmus.build's layout and its per-unit lock) for
    the tests that only run the units: one build per unit per session."""
    d = session_dir / "fmus"
    d.mkdir(exist_ok=True)
    return d


@contextmanager
def _locked(path: Path):
    fd = os.open(path.with_name(path.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def shared_run(session_dir: Path, key: str, compute):
    """The RunResult ``compute()`` returns, computed once per session under
    ``key`` (it must name everything the run depends on) and kept as plain
    arrays (no pickle); a later call, in any worker, reads it back."""
    path = session_dir / f"run-{key}.npz"
    with _locked(path):
        if not path.exists():
            r = compute()
            part = path.with_name(path.name + ".part.npz")
            np.savez(part, time=r.time, names=np.array(r.names, dtype=str),
                     units=np.array(r.units, dtype=str), values=r.values, max=r.max,
                     min=r.min, wall=r.wall, steps=r.steps)
            os.replace(part, path)
            return r
    with np.load(path, allow_pickle=False) as z:
        return RunResult(z["time"], [str(n) for n in z["names"]], [str(u) for u in z["units"]],
                         z["values"], z["max"], z["min"], float(z["wall"]), int(z["steps"]))


@pytest.fixture(scope="session")
def shared(session_dir):
    """shared(key, compute): shared_run in this session's folder."""
    return lambda key, compute: shared_run(session_dir, key, compute)


class SimpleBeam:
    """A simply supported 5-DOF track beam assembled with the project's
    element matrices: lateral and vertical displacement and twist fixed at
    both ends, rotations free."""

    def __init__(self, length=SPAN, n_el=N_ELEMENTS, props=None):
        pr = dict(GIRDER if props is None else props)
        x = np.linspace(0.0, length, n_el + 1)
        d = np.arange(len(x) * beam.TRACK_NODE_DOFS).reshape(len(x), -1)
        fixed = np.zeros_like(d, dtype=bool)
        for node in (0, -1):
            fixed[node, [beam.Y, beam.Z, beam.RX]] = True
        dofs = -np.ones_like(d)
        dofs[~fixed] = np.arange((~fixed).sum())
        self.n = int((~fixed).sum())
        self.line = BeamLine("beam", x, dofs)
        self.length = length
        self.props = pr
        asm = Assembler(self.n)
        for e, l in enumerate(np.diff(x)):
            k, m = beam.track_beam_matrices(l, pr["E"], pr["Iy"], pr["Iz"], pr["GJ"],
                                            pr["mass"], pr["rho_ip"])
            ed = np.concatenate([dofs[e], dofs[e + 1]])
            asm.add("K", ed, k)
            asm.add("M", ed, m)
        self.K = asm.matrix("K").tocsc()
        self.M = asm.matrix("M").tocsc()

    def point_vector(self, x, comp):
        """Global row of component ``comp`` ('y', 'z', 'rx') at position x:
        displacement = row @ u, and a point force P gives the load P * row."""
        from railquake.models.track_bridge import line_rows

        d, rows = line_rows(self.line, np.array([float(x)]), deriv=0)
        out = np.zeros(self.n)
        ok = d[0] >= 0
        np.add.at(out, d[0][ok], rows[comp][0][ok])
        return out

    def node_dof(self, node, comp):
        return int(self.line.dofs[node, comp])


@pytest.fixture(scope="session")
def girder_beam():
    return SimpleBeam()


def integrate(M, C, K, force, dt, n_steps, name="newmark", theta=1.4, record=None,
              u0=None, v0=None):
    """Step ``M u'' + C u' + K u = force(t)`` (lanes in the columns) from rest
    (or u0, v0) with the project's :class:`models.integrators.Scheme`, the way
    the solvers use it.  ``record(step, t, u, v, a)`` is called at every step
    (step 0 included).  Works with dense or sparse matrices."""
    sch = Scheme(name, dt, theta)
    f0 = np.asarray(force(0.0), dtype=float)
    if f0.ndim == 1:
        f0 = f0[:, None]
    u = np.zeros_like(f0) if u0 is None else np.array(u0, dtype=float).reshape(f0.shape)
    v = np.zeros_like(f0) if v0 is None else np.array(v0, dtype=float).reshape(f0.shape)
    sparse = sp.issparse(M)
    if sparse:
        solve_m = spla.splu(sp.csc_matrix(M)).solve
        lu = spla.splu(sp.csc_matrix(M + sch.c1 * C + sch.c2 * K))
        solve = lu.solve
    else:
        fm = sla.lu_factor(M)
        solve_m = lambda b: sla.lu_solve(fm, b)  # noqa: E731
        inv = np.linalg.inv(M + sch.c1 * C + sch.c2 * K)
        solve = lambda b: inv @ b  # noqa: E731
    a = solve_m(f0 - C @ v - K @ u)
    if record is not None:
        record(0, 0.0, u, v, a)
    for n in range(n_steps):
        t1 = (n + 1) * dt
        f1 = np.asarray(force(t1), dtype=float)
        if f1.ndim == 1:
            f1 = f1[:, None]
        up, vp = sch.predict(u, v, a)
        a_star = solve(sch.load(f0, f1) - C @ vp - K @ up)
        u, v, a = sch.correct(u, v, a, a_star)
        f0 = f1
        if record is not None:
            record(n + 1, t1, u, v, a)
    return u, v, a


# The files that take longest, heaviest first (make test's --durations on the
# 2-core machine, 2026-12-21; each file's setup and calls summed).  With
# --dist loadfile pytest-xdist hands whole files to the workers as they free
# up, in collection order (pyproject.toml: --no-loadscope-reorder; xdist's own
# order, most tests first, started these few-test files last, and the suite
# ended on one of them with the other worker idle).  Started first, they
# leave the short files to fill the end.  test_system_fmu.py reads the runs
# test_ssp_libcosim.py makes (conftest.shared): far apart, it does not wait
# for them.  A file not named keeps its place after these.
LONG_FILES = ("test_pem_mcm.py", "test_cosim.py", "test_run.py", "test_reduced.py",
              "test_ssp_libcosim.py", "test_seismic_grid.py", "test_paper_comparison.py",
              "test_wave_passage_cosim.py", "test_safety.py", "test_compare.py",
              "test_study_report.py", "test_hostile.py", "test_trust.py",
              "test_vehicle_fmu.py", "test_pem_sdof.py", "test_window.py", "test_sweep.py",
              "test_wave_passage.py", "test_system_fmu.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FILES)))  # stable


# libcosim (tests/test_ssp_libcosim.py) can abort the interpreter at exit, after
# every test has finished, with glibc's "corrupted double-linked list" while its
# native objects and the Python FMUs it loaded are torn down (seen here
# intermittently; docs/ssp.md).  When libcosimpy was loaded, leave the process
# with pytest's own exit status once pytest has reported, instead of running
# the interpreter's teardown.
_EXIT = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    if "libcosimpy" in sys.modules and "status" in _EXIT:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT["status"])
