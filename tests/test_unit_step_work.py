"""The vehicle and excitation units' per-step work against what it replaces
(docs/performance.md, "The vehicle and excitation units' step"): the same
values, computed with less Python per step."""
from __future__ import annotations

import numpy as np
import pytest

from railquake.fmus import interface as nm
from railquake.fmus.build import build_unit
from railquake.master.fmu_unit import FmuUnit
from railquake.master.scenario import from_dict, to_toml
from railquake.models import excitation as ex
from railquake.models import seismic, variants, vehicle
from railquake.models.cosim_sides import VehicleSide
from railquake.models.coupled_solver import port_ground_force
from railquake.models.excitation.fade_in import faded
from railquake.models.integrators import scheme as make_scheme
from railquake.models.outline import outline
from railquake.models.signals import Signal
from railquake.models.train import build_train

SMALL = {"train": {"n_trailers": 0, "n_motor_cars": 1}, "bridge": {"n_spans": 2},
         "pem": {"n_irregularity": 3, "n_seismic": 3}}


def _harmonic_all_lanes(h, t, x, speed):
    """Harmonic's values by its formula over every lane of every process
    some lane carries (what it computed before it kept to those lanes)."""
    out = ex.zeros(len(x), h.lanes, None if h.delays is None else len(h.delays))
    for i, s in enumerate(ex.SOURCES):
        A = h.A[i]
        if not A.any():
            continue
        if s in ex.TRACK:
            ph = h.k[i][None, :] * x[:, None] + h.phi[i][None, :]
            c, sn = np.cos(ph), np.sin(ph)
            kv = h.k[i] * speed
            out.r[s], out.dr[s], out.ddr[s] = faded(t, h.fade_in, A * c, -A * kv * sn,
                                                    -A * kv**2 * c)
        else:
            ts = t if h.delays is None else (t - np.asarray(h.delays))[:, None]
            g = seismic.modulation(ts, h.p_seismic)
            gd = seismic.modulation_rate(ts, h.p_seismic)
            ph = h.k[i] * ts + h.phi[i]
            out.ag[s] = g * A * np.cos(ph)
            out.dag[s] = A * (gd * np.cos(ph) - g * h.k[i] * np.sin(ph))
    return out


def _fields(v):
    return [(a, s, getattr(v, a)[s]) for a in ("r", "dr", "ddr", "ag", "dag")
            for s in getattr(v, a)]


def _assert_same(a, b, scale=1.0):
    for (attr, s, x), (_, _, y) in zip(_fields(a), _fields(b)):
        assert x.shape == y.shape, (attr, s)
        assert np.abs(x - y).max() <= 1e-15 * max(scale, np.abs(x).max()), (attr, s)


def _plan(wave: bool):
    q = {**SMALL, "seismic": {"apparent_velocity": 800.0}} if wave else SMALL
    p = from_dict(q).params
    speed = p["train"]["speed_kmh"] / 3.6
    pem, _ = ex.pem_plan(p, speed)
    return p, speed, pem


@pytest.mark.parametrize("wave", [False, True])
def test_a_harmonic_computes_only_the_lanes_of_each_process(wave):
    """Kept to the lanes that carry each process (a pseudo-excitation lane
    carries one), Harmonic gives every lane's values of the formula over all
    lanes, within the fade-in and after it, under uniform ground motion and
    with wave passage; into ``out`` the same values, whatever out held."""
    p, speed, pem = _plan(wave)
    h = ex.pem_excitation(pem, p, speed)
    assert all(on is not None for _, _, on in h._sources())  # every process: lanes left out
    assert {s for _, s, _ in h._sources()} == set(ex.SOURCES)
    one = ex.pem_excitation([lane for lane in pem if lane.source == "vertical"], p, speed)
    assert [on for _, _, on in one._sources()] == [None]  # every lane
    x = np.linspace(0.0, 40.0, 4)
    for t, h in ((0.3 * h.fade_in, h), (1.5, h), (4.0, h), (0.5 * h.fade_in, one), (4.0, one)):
        ref = _harmonic_all_lanes(h, t, x + speed * t, speed)
        _assert_same(h(t, x + speed * t, speed), ref)
        out = ex.zeros(len(x), h.lanes, seismic.n_supports(p))
        for _, _, arr in _fields(out):
            arr.fill(np.nan)
        got = h(t, x + speed * t, speed, out=out)
        assert got is out
        _assert_same(out, ref)


def test_lanes_of_mixed_modes_write_into_out_as_they_scatter():
    """LaneExcitation into ``out`` (a unit's outputs) gives the values of
    its scatter of the groups into zeros, for zero, pseudo-excitation and
    sample lanes out of order, the lanes of no group 0 whatever out held;
    one group of every lane gives its generator's values."""
    p, speed, pem = _plan(False)
    table = ex.lane_table(2 + 4 + 3)
    table["mode"][:] = [1, 0, 2, 1, 1, 2, 0, 1, 2]
    pl = [pem[j] for j in (0, 2, 5, 7)]
    for i, lane in zip(np.flatnonzero(table["mode"] == 1), pl):
        table["source"][i] = ex.SOURCES.index(lane.source) if lane.source != "all" else -1
        table["frequency_index"][i], table["part"][i] = lane.j, lane.part
    table["sample"][table["mode"] == 2] = [3, 1, 4]
    gen = ex.lane_excitation(p, speed, table)
    assert not any(isinstance(at, slice) for at in gen._at)
    t = 0.3
    x = outline(p, build_train(p)).x0 + speed * t
    ref = ex.zeros(len(x), 9)
    for idx, g in gen.groups:
        v = g(t, x, speed)
        for (attr, s, dst), (_, _, src) in zip(_fields(ref), _fields(v)):
            dst[..., idx] = src
    out = ex.zeros(len(x), 9)
    for _, _, arr in _fields(out):
        arr.fill(np.nan)
    assert gen(t, x, speed, out=out) is out
    _assert_same(out, ref)
    _assert_same(gen(t, x, speed), ref)
    whole = ex.LaneSet(0, pem[:5]).excitation(p, speed)
    assert whole._whole
    _assert_same(whole(t, x, speed), whole.groups[0][1](t, x, speed))
    # a batch of samples only: one group, whose generator may not write into out
    samples = ex.LaneSet(0, [], range(4)).excitation(p, speed)
    assert samples._whole
    out = ex.zeros(len(x), 4)
    for _, _, arr in _fields(out):
        arr.fill(np.nan)
    assert samples(t, x, speed, out=out) is out
    _assert_same(out, samples.groups[0][1](t, x, speed))


def test_lanes_in_runs_are_written_into_out_by_their_generators():
    """A PEM batch as LaneSet makes it (the mean lane, then PEM lanes, a
    run): the pseudo-excitation writes its lanes of ``out`` itself, the
    values of the scatter into zeros, the mean lane 0 whatever out held."""
    p, speed, pem = _plan(True)
    gen = ex.LaneSet(1, pem[:7]).excitation(p, speed)
    assert gen._direct and not gen._whole
    t = 0.3
    x = outline(p, build_train(p)).x0 + speed * t
    ref = ex.zeros(len(x), 8, gen.n_supports)
    for idx, g in gen.groups:
        v = g(t, x, speed)
        for (attr, s, dst), (_, _, src) in zip(_fields(ref), _fields(v)):
            dst[..., idx] = src
    out = ex.zeros(len(x), 8, gen.n_supports)
    for _, _, arr in _fields(out):
        arr.fill(np.nan)
    assert gen(t, x, speed, out=out) is out
    _assert_same(out, ref)
    assert np.abs(ref.r[ex.TRACK[0]]).max() > 0


def test_a_signal_names_the_end_a_step_instant_lands_on():
    """Signal.instant: at an end of the step the tuple whose values ``at``
    returns there, between them and in Taylor mode None."""
    sig = Signal(at_end=True)
    rng = np.random.default_rng(3)
    sig.start(0.0, *rng.standard_normal((3, 2, 5)))
    assert sig.instant(0.0) is None  # no step yet
    sig.update(0.0, *rng.standard_normal((3, 2, 5)), h=1e-3)
    first = sig.cur
    for t, end in ((0.0, sig.prev), (1e-3, sig.cur), (3e-3 * (1 / 3), sig.cur)):
        assert sig.instant(t) is end
        assert all(np.array_equal(a, b) for a, b in zip(sig.at(t), end[1:3]))
    assert sig.instant(0.5e-3) is None
    sig.update(1e-3, *rng.standard_normal((3, 2, 5)), h=1e-3)
    assert sig.instant(1e-3) is first  # the last step's end: the same values
    taylor = Signal(at_end=False)
    taylor.start(0.0, *rng.standard_normal((3, 2, 5)))
    assert taylor.instant(0.0) is None


@pytest.fixture(scope="module", params=["wilson", "newmark"])
def shaken_vehicle(request, tmp_path_factory):
    # Wilson-theta first: its step takes the load at the start (Newmark's only the end's)
    sc = from_dict({**SMALL, "seismic": {"formulation": "consistent"},
                    "solver": {"integrator": request.param}})
    text = to_toml(sc.params)
    return sc.params, build_unit("vehicle", text, 1, tmp_path_factory.mktemp("veh"))


def test_the_vehicle_unit_steps_on_the_loads_at_both_ends(shaken_vehicle):
    """With inputs at the step's end (a Gauss-Seidel master) the vehicle
    unit, which makes the load of a step's start only when it is not the
    last step's end, integrates as VehicleSide does with the loads of both
    ends made afresh every step: the same forces and force rates after
    steps whose wheelset motion and ground acceleration change every step
    (a state saved and restored between them included)."""
    p, path = shaken_vehicle
    h, n = p["cosim"]["step"], 6
    train = build_train(p)
    motion = [nm.motion(k + 1, q, o) for k in range(train.n_axles) for q in nm.MOTION
              for o in range(3)]
    ground = [nm.ground(g, o) for g in ex.GROUND for o in range(2)]
    rng = np.random.default_rng(5)
    qs = 1e-4 * rng.standard_normal((n + 1, len(motion)))
    gs = rng.standard_normal((n + 1, len(ground)))
    forces = [nm.force(k + 1, f, o) for o in range(2) for k in range(train.n_axles)
              for f in nm.FORCES]

    u = FmuUnit(path, "v")
    try:
        u.set_values({"inputs_at_step_end": 1, "ground_at_step_end": 1, "gravity": 1})
        bq, bg = u.block(motion), u.block(ground)
        u.do("enterInitializationMode")
        u.set(bq, qs[0])
        u.set(bg, gs[0])
        u.do("exitInitializationMode")
        for k in range(n):
            u.set(bq, qs[k + 1])
            u.set(bg, gs[k + 1])
            u.do("doStep", k * h, h)
            if k == 2:  # back to the state after this step, then on
                state = u.fmu.getFMUstate()
                u.do("doStep", (k + 1) * h, h)
                u.fmu.setFMUstate(state)
                u.fmu.freeFMUstate(state)
        got = u.get(u.block(forces)).copy()
    finally:
        u.close()

    port = vehicle.stack_ports([variants.sprung_port(train.variant, c,
                                                     p["wheel_rail"]["wheel_radius"])
                                for c in train.car_params])
    side = VehicleSide(port, make_scheme(p), 1, port_ground_force(port, p))
    assert side.ground is not None
    nq = len(motion) // 3
    qv = qs.reshape(n + 1, nq, 3)  # (step, wheelset motion, order)
    gv = gs.reshape(n + 1, 2, 2)  # (step, direction, order)
    q = lambda k, o: qv[k, :, o][:, None]
    ag = lambda k, o: gv[k, :, o][:, None]
    side.equilibrium(q(0, 0), q(0, 1), [1.0])
    side.start(q(0, 0), q(0, 1), ag(0, 0))
    load = lambda k: side.load(q(k, 0), q(k, 1), ag(k, 0))
    for k in range(n):
        side.step(load(k), load(k + 1))
    f = side.forces(q(n, 0), q(n, 1))
    fr = side.predicted_rates(q(n, 0), q(n, 1), q(n, 2), h, (ag(n, 0), ag(n, 1)))
    ref = np.concatenate([f.ravel(), fr.ravel()])
    assert np.abs(fr).max() > 0 and np.abs(f).max() > 0
    assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()
