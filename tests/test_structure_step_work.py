"""The structure unit's step and the FMI value path without work they did
not need (docs/performance.md, "The structure unit's step and the value
path"): each new path against the formula it replaces, to round-off or bit
for bit where it is the same arithmetic."""
from __future__ import annotations

import numpy as np
import pytest

from railquake.fmus.base import Slots, run_of
from railquake.master.cosim import CosimDivergence, CosimRun
from railquake.master.scenario import from_dict
from railquake.models import structure_coupling as coupling
from railquake.models.excitation import LaneSet, pem_plan
from railquake.models.system import System

from test_step_work import SMALL, _structure_side


def _side_run(integrator: str):
    """A structure side as the unit builds it, stepped with received forces
    under irregularity and seismic lanes (the mean lane with gravity)."""
    p = from_dict({**SMALL, "solver": {"structure": "modal", "integrator": integrator}}).params
    sys_ = System(p)
    side = _structure_side(p, sys_)
    pem, _ = pem_plan(p, side.solver.speed)
    picked = pem[:1] + [lane for lane in pem if lane.source.startswith("seismic")][:1]
    exc = LaneSet(1, picked).excitation(p, side.solver.speed)
    side.equilibrium(exc)
    side.start(exc)
    rng = np.random.default_rng(5)
    nq = side.f_state0.shape[0]
    for _ in range(30):
        f, fr = 1e3 * rng.standard_normal((nq, 3)), 1e3 * rng.standard_normal((nq, 3))
        side.freeze(side.st.t, f, fr)
        side.step(exc)
    return side


@pytest.fixture(scope="module")
def side_run():
    return _side_run("newmark")


def _close(got, ref, rel=1e-13):
    assert got.shape == ref.shape
    assert np.abs(got - ref).max() <= rel * np.abs(ref).max()


def test_the_wheelset_motion_is_the_old_products(side_run):
    """q, q', q'' from the vertical contact rows and the pick of the
    wheelset states equal Qw w + Qx x_w of the full port inputs (with the
    step's contact rows and with the operators' products)."""
    side = side_run
    st, s, nv, n = side.st, side.solver, side.solver.nv, side.sys.contacts.n
    assert st.rows is not None and side._Qx_pick is not None
    u, ud, ua = st.X[nv:], st.V[nv:], st.A[nv:]
    for rows in (st.rows, None):
        w, wd = coupling.port_inputs(st.ops, s.speed, u, ud, st.values, rows)
        wv, wdv = coupling.port_inputs(st.ops, s.speed, u, ud, st.values, rows, vertical=True)
        assert np.array_equal(wv, w[:n]) and np.array_equal(wdv, wd[:n])
    w, wd = coupling.port_inputs(st.ops, s.speed, u, ud, st.values, st.rows)
    wdd = coupling.wheel_vertical_accelerations(st.ops, s.speed, u, ud, ua, st.values, st.rows)
    ref = (side.Qw @ w[:n] + side.Qx @ st.X[:nv], side.Qw @ wd[:n] + side.Qx @ st.V[:nv],
           side.Qw @ wdd + side.Qx @ st.A[:nv])
    got = side._motion_of(st)
    assert np.abs(ref[0]).max() > 0
    for g, r in zip(got, ref):
        assert np.array_equal(g, r)  # the same sums: a pick adds exact zeros


def _saved(side):
    return (side.st, side.f_state0, side.f_state_rate, side.t_f_state, side._F_with)


def _restore(side, saved):
    side.st, side.f_state0, side.f_state_rate, side.t_f_state, side._F_with = saved


def _forces(side, seed):
    rng = np.random.default_rng(seed)
    shape = side.f_state0.shape
    return 1e3 * rng.standard_normal(shape), 1e3 * rng.standard_normal(shape)


def test_the_forces_state_part_is_the_dense_feedthrough(side_run):
    """f_state = f - Ju q - Jv q' and its rate by the per-axle blocks equal
    the products with the block-diagonal matrices; the load the state
    carries equals the load made again with the forces it records having
    been made with."""
    side = side_run
    q, qd, qdd = side.motion()
    f, fr = _forces(side, 11)
    _close(side.f_state_from(f), f - side.Ju @ q - side.Jv @ qd)
    saved = _saved(side)
    try:
        side.freeze(side.st.t, f, fr)
        _close(side.f_state0, f - side.Ju @ q - side.Jv @ qd)
        _close(side.f_state_rate, fr - side.Ju @ qd - side.Jv @ qdd)
        st = side.st
        made, with_forces = side._F_with
        assert made is st
        ref = side.solver.load(st.t, st.ops, st.values, side.gravity, with_forces)
        _close(st.F, ref, 1e-12)
    finally:
        _restore(side, saved)


def test_newmark_steps_without_the_start_load_made_again(side_run):
    """Newmark's step takes the end load alone: after a freeze the state
    keeps the load of the forces before, and the step from it is the step
    from the state with its load made again for the new forces, bit for bit."""
    side = side_run
    assert not side.solver.scheme.takes_start_load
    f, fr = _forces(side, 12)
    saved = _saved(side)
    got = []
    try:
        for again in (False, True):
            _restore(side, saved)
            side.freeze(side.st.t, f, fr)
            if again:  # as the freeze made it before
                side.st = side._with_f_state(side.f_state_at(side.st.t))
                assert side._F_with[1] is not saved[4][1]
            else:
                assert side.st is saved[0]
            side.step(side.excitation)
            got.append((side.st.X, side.st.V, side.st.A))
    finally:
        _restore(side, saved)
    for a, b in zip(*got):
        assert np.array_equal(a, b)


def test_wilson_makes_the_start_load_for_the_forces_received():
    """Wilson's step takes the start load: the freeze makes it again."""
    side = _side_run("wilson")
    assert side.solver.scheme.takes_start_load
    f, fr = _forces(side, 13)
    side.freeze(side.st.t, f, fr)
    st = side.st
    ref = side.solver.load(st.t, st.ops, st.values, side.gravity, side.f_state_at(st.t))
    _close(st.F, ref, 1e-12)


def test_a_run_of_indices_is_a_view_and_others_an_index():
    """Slots over a run of references read and write the values as the
    fancy index does (a view for a run; any other order by index)."""
    values = np.arange(100.0)
    run = np.arange(10, 34).reshape(4, 6)
    assert run_of(run) == slice(10, 34)
    for idx in (run, run[:, ::-1], np.array([[3, 4], [6, 7]]), np.array([5, 5, 6])):
        s = Slots(idx)
        assert (s.run is not None) == (idx is run)
        assert np.array_equal(s.read(values), values[idx])
        a, b = values.copy(), values.copy()
        x = -np.arange(idx.size, dtype=float).reshape(idx.shape)
        s.write(a, x)
        b[idx] = x
        assert np.array_equal(a, b)
    assert run_of(np.array([], dtype=int)) is None
    assert np.shares_memory(Slots(run).read(values), values)


@pytest.mark.parametrize("limit", [1.0, 1e3])
def test_the_divergence_check_flags_what_the_mask_flagged(limit):
    """_check's one comparison |q| < bound (q_limit for displacements,
    infinity for rates) passes and fails where the old mask (not finite, or
    a displacement at q_limit or more) did."""
    rng = np.random.default_rng(2)
    disp = rng.random(40) < 0.5
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, limit, -limit,
                        np.nextafter(limit, 0), 2 * limit, 1e300])
    for k in range(400):
        q = rng.normal(scale=0.1 * limit, size=40)
        if k % 2:
            where = rng.integers(0, 40, 2)
            q[where] = rng.choice(special, 2)
        run = CosimRun.__new__(CosimRun)
        run.p = {"cosim": {"step": 0.001}}
        run.q_block = type("B", (), {"val": q})()
        run.l_q = type("L", (), {"names": [f"v{i}" for i in range(40)]})()
        run.q_disp, run.q_limit = disp, limit
        old_bad = (~np.isfinite(q) | (disp & (np.abs(q) >= limit))).any()
        if old_bad:
            with pytest.raises(CosimDivergence):
                run._check(0.0)
        else:
            run._check(0.0)
