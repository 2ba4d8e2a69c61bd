"""Co-simulation of the three FMUs against the monolithic reference (docs/verification.md,
verification rung 6) and the communication-step study (docs/coupling.md)."""
from __future__ import annotations

import numpy as np
import pytest

from railquake.master.cosim import CosimDivergence, CosimEngine, CosimRun
from railquake.master.batch import Batch, lanes_of
from railquake.master.scenario import load
from railquake.models import excitation as ex
from railquake.models.monolithic import Monolithic
from railquake.models.system import System

pytestmark = pytest.mark.slow


def quick(changes=None):
    p = load("scenarios/quick.toml").params
    p["pem"]["n_irregularity"] = p["pem"]["n_seismic"] = 3  # 36 PEM lanes + the mean
    for (sec, key), val in (changes or {}).items():
        p[sec][key] = val
    return p


def batch(p):
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    lanes, gravity = lanes_of(Batch("pem", True, pem, (0, len(pem) // 2)))
    p["run"]["lanes"] = len(gravity)
    return lanes, gravity


def errors(ref, res):
    """Per channel: MV error relative to the MV peak, SD error relative to
    the SD peak (PEM pairs from lane 1 on).  Channels whose MV is zero by
    symmetry (peak below 1e-6 of their SD peak) are compared in absolute
    terms against that floor."""
    sd = lambda v: np.sqrt((v[:, :, 1::2] ** 2 + v[:, :, 2::2] ** 2).sum(axis=2))
    s_ref, s_res = sd(ref.values), sd(res.values)
    out = {}
    for i, name in enumerate(ref.names):
        sd_peak = s_ref[i].max()
        mv = ref.values[i, :, 0]
        floor = 1e-6 * sd_peak
        mv_peak = max(np.abs(mv).max(), floor)
        e_mv = np.abs(res.values[i, :, 0] - mv).max() / mv_peak
        out[name] = (e_mv, np.abs(s_res[i] - s_ref[i]).max() / sd_peak)
    return out


@pytest.fixture(scope="module")
def reference():
    p = quick()
    lanes, gravity = batch(p)
    mono = Monolithic(System(p)).run_lanes(lanes, gravity, out_every=5)
    return p, lanes, gravity, mono


def run_cosim(p, lanes, gravity, tmp, out_every=5):
    return CosimEngine(p, fmu_dir=tmp).run_lanes(lanes, gravity, out_every=out_every)


@pytest.fixture(scope="module")
def default_step(reference, tmp_path_factory):
    """The co-simulation at the default communication step (Gauss-Seidel,
    cosim.step = solver.dt), output as often as the reference."""
    p, lanes, gravity, _ = reference
    return run_cosim(p, lanes, gravity, tmp_path_factory.mktemp("fmus"))


def test_cosim_equals_monolithic_at_the_default_step(reference, default_step):
    """Gravity (MV) and pseudo-excitation lanes through the FMUs: every report
    channel within 1 % (of its MV peak, of its peak SD)."""
    mono, res = reference[3], default_step
    assert res.names == mono.names
    err = errors(mono, res)
    worst_mv = max(err.items(), key=lambda kv: kv[1][0])
    worst_sd = max(err.items(), key=lambda kv: kv[1][1])
    assert worst_mv[1][0] < 0.01, worst_mv
    # 0.02 % measured: the structure takes the excitation's own accelerations
    # at the end of a step (models.signals; with the cubic's second
    # derivative there instead it was 0.39 %, docs/coupling.md)
    assert worst_sd[1][1] < 0.001, worst_sd


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_step_study_converges_and_stays_stable(reference, default_step, tmp_path_factory,
                                               ordering):
    """Error against the monolithic run as the communication step grows
    (internal step fixed at 1 ms): bounded at every step tried (no blow-up:
    below 100 % of the channel scale), larger at the larger step; the
    default, Gauss-Seidel at 1 ms, within 1 %.  (Jacobi's errors, about an
    order of magnitude larger, are tabulated in docs/coupling.md.)  Compared
    on the output instants of the longer step; the default step's run is the
    one the test above checked."""
    p0, lanes, gravity, mono = reference
    tmp = tmp_path_factory.mktemp("fmus_study")
    runs = {}
    for m in (4, 1):
        if m == 1 and ordering == "gauss-seidel":
            runs[m] = default_step
            continue
        p = quick({("cosim", "step"): m * p0["solver"]["dt"],
                   ("cosim", "ordering"): ordering, ("run", "output_every"): 20})
        p["run"]["lanes"] = len(gravity)
        runs[m] = run_cosim(p, lanes, gravity, tmp, out_every=20)
    times = runs[4].time
    worst = []
    for m in (1, 4):
        res = _subsample(runs[m], times)
        assert np.allclose(res.time, times)
        e = errors(_subsample(mono, times), res)
        worst.append(max(max(v) for v in e.values()))
        assert np.isfinite(runs[m].values).all()
    assert worst[1] >= worst[0]
    assert max(worst) < 1.0
    if ordering == "gauss-seidel":
        assert worst[0] < 0.01


def test_only_values_that_can_differ_from_zero_cross(tmp_path_factory):
    """The links of a batch leave out what the lane table makes zero at
    every instant (fmus.protocol.exchanged): the mean lane has no
    irregularity, a PEM lane only its own source, an idle (padding) lane
    nothing at all; samples and the motion and forces of live lanes cross
    whole.  That these are zero is tests/test_excitation.py's; that the
    results do not change, the 1 % test above (and, bit for bit against the
    code before the change, docs/performance.md)."""
    from railquake.fmus import interface as nm

    p = quick()
    p["run"]["lanes"] = 6
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    first = {lane.source: lane for lane in reversed(pem)}
    lanes = ex.LaneSet(1, [first["vertical"], first["seismic_y"]], range(3, 4))
    table = {k: np.concatenate([v, np.zeros(2, v.dtype)]) for k, v in lanes.table().items()}
    gravity = np.array([1.0, 0, 0, 1, 0, 0])
    eng = CosimEngine(p, fmu_dir=tmp_path_factory.mktemp("fmus_links"))
    with CosimRun(eng, table, gravity) as run:
        def crossing(link):
            out = {}
            for n in link.names:
                src = nm.source_of(nm.base_name(n, 6))
                out.setdefault(nm.lane_of(n, 6), set()).add(src)
            return out

        exc, ground = crossing(run.l_exc), crossing(run.l_ground)
        # the structure takes the irregularities and the ground acceleration
        assert set(exc) == {1, 2, 3} and exc[1] == {"vertical"} and exc[2] == {"seismic_y"}
        assert exc[3] == set(ex.SOURCES)
        assert set(ground) == {2, 3} and ground[2] == {"seismic_y"}
        assert ground[3] == set(ex.GROUND)
        for link in (run.l_q, run.l_f):
            lanes_seen = crossing(link)
            assert set(lanes_seen) == {0, 1, 2, 3} and lanes_seen[0] == {None}
            per_lane = len(link.names) // 4
            assert all(sum(nm.lane_of(n, 6) == l for n in link.names) == per_lane
                       for l in range(4))


def test_a_block_crosses_in_slices(tmp_path_factory, monkeypatch):
    """A block longer than master.fmu_unit.CHUNK is read and set in slices
    (long calls cost more per value inside a step): the same
    values as in one call, every slice's references and values in place."""
    from railquake.master import fmu_unit

    p = quick()
    p["run"]["lanes"] = 2
    pem, _ = ex.pem_plan(p, p["train"]["speed_kmh"] / 3.6)
    eng = CosimEngine(p, fmu_dir=tmp_path_factory.mktemp("fmus_slices"))
    with CosimRun(eng, ex.LaneSet(1, pem[:1]).table(), np.array([1.0, 0.0])) as run:
        for k in range(3):
            run.step(k * 1e-3, 1e-3)
        st, names = run.u["structure"], run.l_q.names
        whole = st.get(st.block(names)).copy()
        monkeypatch.setattr(fmu_unit, "CHUNK", 7)
        monkeypatch.setattr(fmu_unit, "BUFFER_CHUNK", 7)  # (our layer: one call a block)
        sliced = st.block(names)
        assert len(sliced.slices) == -(-len(names) // 7) > 1
        assert np.array_equal(st.get(sliced), whole)
        # set in slices, read back in one call: every value where it belongs
        veh, inputs = run.u["vehicle"], run.l_q.names
        values = np.arange(1.0, len(inputs) + 1)
        veh.set(veh.block(inputs), values)
        monkeypatch.setattr(fmu_unit, "CHUNK", 10**9)
        monkeypatch.setattr(fmu_unit, "BUFFER_CHUNK", 10**9)
        assert np.array_equal(veh.get(veh.block(inputs)), values)


def test_exchanged_leaves_out_idle_lanes_and_sources_a_lane_does_not_excite():
    """fmus.protocol.exchanged, by hand on two lanes: lane 1 idle, lane 0
    excites the vertical profile and not the lateral ground; a value that is
    not per lane or carries no source always crosses.  The same names asked
    again (a second batch) give the same answer from the parsed names kept."""
    from railquake.fmus import interface as nm
    from railquake.fmus import protocol

    names = [nm.lane(nm.irregularity(1, "vertical", 0), l, 2) for l in (0, 1)]
    names += [nm.lane(nm.irregularity(1, "alignment", 1), l, 2) for l in (0, 1)]
    names += [nm.lane("ground.acc_y", l, 2) for l in (0, 1)]
    names += [nm.lane(nm.force(1, "Fz", 0), l, 2) for l in (0, 1)]
    names += ["duration"]
    excited = {"vertical": [True, True], "alignment": [False, True],
               "seismic_y": [False, False], "seismic_z": [True, True]}
    want = [names[0], names[6], "duration"]
    for _ in range(2):
        assert protocol.exchanged(names, 2, excited, [False, True]) == want
    assert protocol.exchanged(names, 2, excited, [False, False]) == \
        [names[0], names[1], names[3], names[6], names[7], "duration"]


def test_a_value_is_left_out_only_where_the_input_starts_at_zero():
    """A value left out stays at the input's start value: an input that
    starts elsewhere (a user's FMU may declare so) is always set."""
    from types import SimpleNamespace as NS

    from railquake.master import cosim

    class Unit:
        def __init__(self, causality, starts):
            self.vars = {n: NS(start=v, causality=causality) for n, v in starts.items()}

        def names(self, causality, kind):
            return [n for n, v in self.vars.items() if v.causality == causality]

        def block(self, names):
            return names

    src = Unit("output", {"a": None, "b": None, "c": None, "d": None})
    dst = Unit("input", {"a": "0", "b": "0.0", "c": "1.5", "d": None})
    lk = cosim.link(src, dst, keep=lambda names: [])
    assert lk.names == ["c", "d"]
    assert cosim.link(src, Unit("input", {"a": "0"}), keep=lambda names: []) is None


def _subsample(run, times):
    idx = [int(np.argmin(np.abs(run.time - t))) for t in times]
    from dataclasses import replace

    return replace(run, time=run.time[idx], values=run.values[:, idx])


def test_divergence_check_on_nan():
    """The check itself: a non-finite wheelset displacement names the unit,
    the variable, the time and what to change."""
    eng = CosimRun.__new__(CosimRun)
    eng.p = {"cosim": {"step": 0.001}}

    class Blk:
        val = np.array([0.0, np.nan, 5.0])

    class L:
        names = ["wheelset[1].z", "wheelset[1].y", "wheelset[1].z_accel"]

    eng.q_block, eng.l_q = Blk(), L()
    eng.q_disp = np.array([True, True, False])
    eng.q_limit = 1.0  # uniform ground motion (with wave passage 1e3 m: absolute wheelsets)
    with pytest.raises(CosimDivergence, match=r"wheelset\[1\]\.y .* t = 0\.2500 s.*cosim\.step"):
        eng._check(0.25)
