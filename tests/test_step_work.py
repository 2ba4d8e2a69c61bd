"""The work a step does not repeat (docs/performance.md, "The units' own
Python and the monolithic floor"): each shortcut against the computation it
replaces, on states where the two could differ."""
from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from railquake.fmus.base import C, V, VectorSlave
from railquake.master.scenario import from_dict
from railquake.models import coupled_solver, reduced, structure_coupling as coupling, system
from railquake.models import variants
from railquake.models import vehicle
from railquake.models.cosim_sides import StructureSide, VehicleSide, jacobian_blocks
from railquake.models.excitation import LaneSet, Zero, pem_plan
from railquake.models.integrators import scheme as make_scheme
from railquake.models.monolithic import Monolithic
from railquake.models.system import StructureSystem, System
from railquake.models.train import axles_from_data, car_sequence, wheelset_cars

SMALL = {"train": {"n_trailers": 0, "n_motor_cars": 1}, "bridge": {"n_spans": 2},
         "approach": {"margin": 5.0},
         "pem": {"n_irregularity": 3, "n_seismic": 3, "grid": "log"}}


@pytest.fixture(scope="module")
def small():
    p = from_dict({**SMALL, "solver": {"structure": "modal"}}).params
    return p, System(p)


def _lanes(p, speed):
    """The mean lane and a few pseudo-excitation lanes (track and ground)."""
    pem, _ = pem_plan(p, speed)
    picked = pem[:2] + [lane for lane in pem if lane.source.startswith("seismic")][:2]
    return LaneSet(1, picked), np.array([1.0] + [0.0] * len(picked))


def test_a_steps_contact_rows_are_the_products_with_its_state(small):
    """The contact rows a Newmark step keeps (Step.rows: sums of the
    solve's own products) equal the operators' products with the state it
    returns, and the channels computed with them equal those computed by
    the products, to round-off."""
    p, sys_ = small
    mono = Monolithic(sys_)
    lanes, grav = _lanes(p, mono.speed)
    exc = lanes.excitation(p, mono.speed)
    st = mono.begin(exc, grav)
    nv = mono.nv
    for _ in range(40):
        st = mono.advance(st, exc, grav)
    assert st.rows is not None
    u, ud, ua, ops, r = st.X[nv:], st.V[nv:], st.A[nv:], st.ops, st.rows
    R, n = r.R, r.n
    pairs = [(r.u[:R], ops.L @ u), (r.u[R:2 * R], ops.L1 @ u), (r.u[2 * R:], ops.Hz2 @ u),
             (r.v[:R], ops.L @ ud), (r.v[R:], ops.Hz1 @ ud),
             (r.a[:R], ops.L @ ua), (r.a[R:2 * R], ops.L1 @ ua), (r.a[2 * R:], ops.Hz2 @ ua)]
    for got, ref in pairs:
        assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()
    a = mono.outputs(st.t, st.X, st.V, st.A, ops, st.values, grav, rows=r)
    b = mono.outputs(st.t, st.X, st.V, st.A, ops, st.values, grav)
    scale = np.abs(b).max()
    assert np.abs(a - b).max() <= 1e-12 * scale
    # the wheels' vertical accelerations of the structure unit's motion
    got = coupling.wheel_vertical_accelerations(ops, mono.speed, u, ud, ua, st.values, r)
    ref = coupling.port_accelerations(ops, mono.speed, u, ud, ua, st.values)[:n]
    assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()


def test_wilson_steps_keep_no_rows(small):
    """With Wilson-theta the solve is at t + theta dt, not at the step's end:
    no rows are kept and the outputs take the products."""
    p = from_dict({**SMALL, "solver": {"structure": "modal", "integrator": "wilson"}}).params
    mono = Monolithic(System(p))
    assert mono.scheme.name == "wilson" and mono._reduced is not None
    lanes, grav = _lanes(p, mono.speed)
    exc = lanes.excitation(p, mono.speed)
    st = mono.advance(mono.begin(exc, grav), exc, grav)
    assert st.rows is None


def _structure_side(p, sys_):
    """A structure side as the structure unit builds it, for the sys_'s train."""
    train = sys_.train
    port = vehicle.stack_ports([variants.sprung_port(train.variant, c,
                                                     p["wheel_rail"]["wheel_radius"])
                                for c in train.car_params])
    Ju, Jv = jacobian_blocks(port, train.n_axles)
    a = train.axle_data()
    ssys = StructureSystem(p, axles_from_data(a, p["train"]["speed_kmh"] / 3.6))
    return StructureSide(ssys, wheelset_cars(a), car_sequence(p), p["wheel_rail"], Ju, Jv,
                         np.array([1.0, 0.0, 0.0]))


def test_frozen_forces_change_the_load_by_their_own_part(small):
    """A structure side that receives new forces at a step's start updates
    the step's load by the forces' part (the load is linear in them): equal
    to the load made again from nothing."""
    p, sys_ = small
    side = _structure_side(p, sys_)
    exc = Zero(3, None)
    rng = np.random.default_rng(3)
    side.equilibrium(exc)
    side.start(exc)
    nq = side.f_state0.shape[0]
    for k in range(4):
        f, fr = rng.standard_normal((nq, 3)), rng.standard_normal((nq, 3))
        side.freeze(side.st.t, 1e3 * f, 1e3 * fr)
        # the start load made again for them (Wilson's freeze does; Newmark's
        # step does not take it: test_structure_step_work)
        st = side.st = side._with_f_state(side.f_state_at(side.st.t))
        ref = side.solver.load(st.t, st.ops, st.values, side.gravity,
                               side.f_state_at(st.t))
        assert np.abs(st.F - ref).max() <= 1e-12 * np.abs(ref).max(), k
        side.step(exc)


def test_the_vehicle_step_by_sparse_blocks_is_the_dense_solve(small):
    """The vehicle side's step (sparse matrices, the step matrix's block
    inverse) equals the dense solve of M + c1 C + c2 K."""
    p, sys_ = small
    port = vehicle.stack_ports([variants.sprung_port(sys_.train.variant, c,
                                                     p["wheel_rail"]["wheel_radius"])
                                for c in sys_.train.car_params])
    sc = make_scheme(p)
    side = VehicleSide(port, sc, 4)
    rng = np.random.default_rng(5)
    side.x, side.v, side.a = (rng.standard_normal((port.n, 4)) for _ in range(3))
    q, qd = (rng.standard_normal((port.Bu.shape[1], 4)) for _ in range(2))
    x, v, a = side.x.copy(), side.v.copy(), side.a.copy()
    f0, f1 = side.load(q, qd), side.load(2 * q, 3 * qd)
    side.step(f0, f1)
    up, vp = sc.predict(x, v, a)
    A = port.M + sc.c1 * port.C + sc.c2 * port.K
    a_star = np.linalg.solve(A, sc.load(port.Bu @ q + port.Bv @ qd,
                                        port.Bu @ (2 * q) + port.Bv @ (3 * qd))
                             - port.C @ vp - port.K @ up)
    for got, ref in zip((side.x, side.v, side.a), sc.correct(x, v, a, a_star)):
        assert np.abs(got - ref).max() <= 1e-10 * np.abs(ref).max()
    ref = port.Dx @ side.x + port.Dv @ side.v + port.Eu @ q + port.Ev @ qd
    assert np.allclose(side.forces(q, qd), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("sizes", [(3, 5, 2), (8,) * 12])
def test_a_block_inverse_is_the_inverse_with_the_blocks_pattern(sizes):
    """Dense when small (3 blocks, 10 rows), sparse when that pays (12
    blocks of 8: 8 % full)."""
    rng = np.random.default_rng(7)
    A = sla.block_diag(*(rng.standard_normal((k, k)) + 4 * np.eye(k) for k in sizes))
    perm = rng.permutation(len(A))
    A = A[np.ix_(perm, perm)]
    inv = coupled_solver.block_inverse(A)
    assert sp.issparse(inv) == (len(sizes) == 12)
    dense = inv.toarray() if sp.issparse(inv) else inv
    assert np.allclose(dense, np.linalg.inv(A), rtol=0, atol=1e-12)
    assert np.count_nonzero(dense) == sum(k * k for k in sizes)


def test_a_structure_is_built_once_per_process_for_its_parameters(small):
    """Batches of the same scenario share the structure model (FE and
    reduction); other parameters build their own."""
    p, _ = small
    sys_, again = System(p), System(p)
    assert again.structure is sys_.structure and again.full is sys_.full
    q = {**p, "bridge": {**p["bridge"], "n_spans": 3}}
    other = System(q)
    assert other.structure is not sys_.structure
    assert other.full.n_dof > sys_.full.n_dof
    assert system._digest(np.arange(3.0)) != system._digest(np.arange(3.0) + 1)


class _Unit(VectorSlave):
    """A unit with an output computed from an input (for the declarations)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.i_in = self.lane_block(["x"], causality=C.input)
        self.i_out = self.lane_block(["y"], causality=C.output)
        self.output_group(self.i_out, self._out)
        self.finish_declarations()
        self.made = 0

    def _out(self):
        self.made += 1
        self._r[self.i_out] = 2 * self._r[self.i_in]


def _unit(tmp_path, name, lanes):
    res = tmp_path / name
    res.mkdir()
    (res / "railquake_fmu.json").write_text(json.dumps({"lanes": lanes}))
    u = _Unit(instance_name=name, resources=str(res))
    u.enter_initialization_mode()
    u.exit_initialization_mode()
    return u


def test_instances_of_a_unit_copy_its_declarations_and_own_their_values(tmp_path):
    """A unit's second instance takes the first's declarations (not made
    again) with values, state and output groups of its own; another
    configuration declares anew."""
    a, b = _unit(tmp_path, "a", 3), _unit(tmp_path, "b", 3)
    assert b._decl is a._decl and b._r is not a._r
    vr = np.ascontiguousarray(a.i_in.ravel(), dtype=np.intp)
    a.set_real(vr, [1.0, 2.0, 3.0])
    b.set_real(vr, [4.0, 5.0, 6.0])
    out = [int(v) for v in a.i_out.ravel()]
    assert a.get_real(out) == [2.0, 4.0, 6.0] and b.get_real(out) == [8.0, 10.0, 12.0]
    assert a.made == b.made == 1
    c = _unit(tmp_path, "c", 2)
    assert c._decl is not a._decl and len(c._r) == 4


class _Declares(VectorSlave):
    """Lane blocks between variables declared one by one, units per row."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.real("a", C.parameter, V.fixed, unit="m", start=1.5)
        self.i_x = self.lane_block(["x", "z"], causality=C.input, unit="N", start=2.0)
        self.real("b", C.output)
        self.i_y = self.lane_block(["y"], causality=C.output)
        self.set_unit(self.i_x[1], "m/s")
        self.set_unit(self.i_y, "rad")
        self.set_unit([self.idx("b")], "s")
        self.finish_declarations()


def test_lane_blocks_declare_the_variables_one_by_one_declarations_would(tmp_path):
    """A lane block's variables (made only for the modelDescription) are
    those ``real`` would declare one by one: names lane fastest, references
    in order, starts, causalities and units per row; a unit is set for
    whole rows only."""
    res = tmp_path / "r"
    res.mkdir()
    (res / "railquake_fmu.json").write_text(json.dumps({"lanes": 3}))
    u = _Declares(instance_name="u", resources=str(res))
    got = [(v.name, v.causality, v.unit, v.start) for v in u.declared("real")]
    assert got == [("a", C.parameter, "m", 1.5),
                   *[(f"x[{l}]", C.input, "N", 2.0) for l in range(3)],
                   *[(f"z[{l}]", C.input, "m/s", 2.0) for l in range(3)],
                   ("b", C.output, "s", 0.0),
                   *[(f"y[{l}]", C.output, "rad", 0.0) for l in range(3)]]
    assert u.i_x.tolist() == [[1, 2, 3], [4, 5, 6]] and u.i_y.tolist() == [[8, 9, 10]]
    assert u._r.tolist() == [1.5] + [2.0] * 6 + [0.0] * 4
    assert u._input_r.tolist() == [False] + [True] * 6 + [False] * 4
    with pytest.raises(ValueError, match="whole rows"):
        u.set_unit(u.i_x[0, 1:], "kg")
    with pytest.raises(IndexError):
        u.set_unit([11], "kg")


@pytest.mark.parametrize("shaken", [False, True])
def test_the_force_rates_matrix_is_the_trial_step(small, shaken):
    """The vehicle's predicted force rates by the matrix of the trial step
    equal the trial step itself, for arbitrary states, inputs and ground
    accelerations (a shaken train: the ground force on the bodies)."""
    p, sys_ = small
    port = vehicle.stack_ports([variants.sprung_port(sys_.train.variant, c,
                                                     p["wheel_rail"]["wheel_radius"])
                                for c in sys_.train.car_params])
    ground = vehicle.ground_force(port) if shaken else None
    side = VehicleSide(port, make_scheme(p), 5, ground)
    rng = np.random.default_rng(11)
    side.x, side.v, side.a = (rng.standard_normal((port.n, 5)) for _ in range(3))
    q, qd, qdd = (rng.standard_normal((port.Bu.shape[1], 5)) for _ in range(3))
    ag = (rng.standard_normal((2, 5)), rng.standard_normal((2, 5)))
    h = 2 * p["solver"]["dt"]
    for g in (None, ag):
        ref = side._trial_rates(q, qd, qdd, h, g)
        got = side.predicted_rates(q, qd, qdd, h, g)
        assert np.abs(got - ref).max() <= 1e-9 * np.abs(ref).max()
    if shaken:  # the ground enters
        assert not np.allclose(side.predicted_rates(q, qd, qdd, h, ag),
                               side.predicted_rates(q, qd, qdd, h, None))


def _dense_rows(red, loc, k):
    """The contact rows' k-th x-derivative as dense (R, rail DOFs) rows."""
    N = np.zeros((loc.R, len(red.J)))
    np.add.at(N, (np.arange(loc.R)[:, None], loc.j), loc.n[k])
    return N


def test_an_instants_forms_are_the_band_matrices_between_its_rows(small):
    """The forms an instant makes from its gathered pairs (the pairs kept
    while the train moves, the band entries gathered only for rows that
    changed element) equal N_a A N_b^T of the whole band matrices read from
    the reduction's file, and its rows N_k Phi_J, over a run of instants
    that crosses elements."""
    p, sys_ = small
    red, con = sys_.structure, sys_.contacts
    with np.load(red.cache_file) as z:
        band = reduced.load(red.cache_file, str(z["key"])).band
    red._cache.clear()
    red._last = None
    dt = p["solver"]["dt"]
    crossed = 0
    last_j = None
    for k in range(0, 400, 7):
        x = con.axle_x(0.3 + k * dt)
        loc = red._local(x)
        crossed += last_j is not None and not np.array_equal(last_j, loc.j)
        last_j = loc.j.copy()
        N = [_dense_rows(red, loc, d) for d in range(3)]
        for name, A in band.items():
            for a, b in ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
                ref = N[a] @ (A @ N[b].T)
                got = loc.form(name, a, b)
                assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max(), (name, a, b)
        for d in range(3):
            ref = N[d] @ red.PhiJ
            assert np.abs(loc.rows("phi", d) - ref).max() <= 1e-12 * np.abs(ref).max()
    assert crossed > 10  # the gather was exercised, not only the first instant


@pytest.mark.parametrize("batched", [True, False])
def test_the_schur_complements_grouped_products_solve_the_assembled_system(small, batched):
    """The step's Schur complement with its row groups' products batched
    (groups of one size) or one group after the other (any sizes), the
    wheelsets' inertia folded into the groups' blocks: the accelerations of
    the assembled system M + c1 C + c2 K, to round-off."""
    p, sys_ = small
    mono = Monolithic(sys_)
    step = mono._reduced
    assert step._batched is not None  # one car: one group
    if not batched:
        step._batched = None
    sc, n = mono.scheme, mono.nv + mono.ns
    rng = np.random.default_rng(2)
    for t in (0.31, 0.318, 0.45):
        up, vp, f = (rng.standard_normal((n, 3)) for _ in range(3))
        M, C_, K, _ = mono.matrices(t)
        ref = np.linalg.solve(M + sc.c1 * C_ + sc.c2 * K, f - C_ @ vp - K @ up)
        got = step.solve(t, f, up, vp)
        assert np.abs(got - ref).max() <= 1e-10 * np.abs(ref).max()
