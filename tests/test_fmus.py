"""The three FMUs as FMI 2.0 units: fmpy's validation, standalone runs with
their defaults, FMU state, the vectorized lane interface, vehicle variants."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from railquake.fmus import interface as nm
from railquake.fmus.build import build_all, build_unit
from railquake.master.fmu_unit import FmuUnit
from railquake.master.scenario import from_dict, to_toml

SMALL = {"train": {"n_trailers": 0, "n_motor_cars": 1}, "bridge": {"n_spans": 2},
         "pem": {"n_irregularity": 2, "n_seismic": 2}}


@pytest.fixture(scope="module")
def small_fmus(tmp_path_factory):
    sc = from_dict(SMALL)
    return build_all(to_toml(sc.params), 1, tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="module")
def lane_fmus(tmp_path_factory):
    sc = from_dict(SMALL)
    return build_all(to_toml(sc.params), 3, tmp_path_factory.mktemp("fmus3"))


@pytest.mark.parametrize("kind", ["vehicle", "structure", "excitation"])
def test_fmpy_validation(small_fmus, kind):
    assert validate_fmu(str(small_fmus[kind])) == []


@pytest.mark.parametrize("kind", ["vehicle", "structure", "excitation"])
def test_runs_alone_with_defaults(small_fmus, kind):
    res = simulate_fmu(str(small_fmus[kind]), stop_time=0.02, output_interval=0.001)
    assert len(res) == 21
    for name in res.dtype.names:
        assert np.isfinite(res[name]).all(), name


@pytest.mark.parametrize("kind", ["vehicle", "structure", "excitation"])
def test_master_reads_the_variables_fmpy_reads(lane_fmus, kind):
    """The master's streaming reader (master.variable_table.read_variables)
    gives the names, value references, types, causalities and starts of
    fmpy's, read from the cache too, and by name."""
    from railquake.master.variable_table import read_variables

    md = read_model_description(str(lane_fmus[kind]))
    guid, ident, got = read_variables(lane_fmus[kind])
    assert (guid, ident) == (md.guid, md.coSimulation.modelIdentifier)
    want = [(v.name, v.valueReference, v.type, v.causality, v.start)
            for v in md.modelVariables]
    assert [tuple(v) for v in got] == want
    assert [tuple(v) for v in read_variables(lane_fmus[kind])[2]] == want  # the kept table
    assert [tuple(got.by_name[w[0]]) for w in want] == want
    outputs = [w[0] for w in want if w[3] == "output" and w[2] == "Real"]
    assert got.names("output", "Real") == outputs
    assert got.references(outputs).tolist() == [w[1] for w in want if w[0] in set(outputs)]


def test_the_variable_table_is_parsed_once_per_fmu_content(lane_fmus, tmp_path, monkeypatch):
    """read_variables keeps the parsed table under the FMU's SHA-256: a
    second read is the cached table, equal to the parse; a damaged or
    foreign entry, or one of the older format, is parsed anew and replaced;
    keep_variables parses only what is not kept; another FMU has its own
    entry."""
    from railquake.master import variable_table as vt

    monkeypatch.setattr(vt, "VARIABLES_CACHE", tmp_path)
    path = lane_fmus["excitation"]
    parsed = vt.parse_variables(path)
    assert vt.read_variables(path) == parsed
    (entry,) = tmp_path.glob("*.json")
    assert entry.stem == hashlib.sha256(path.read_bytes()).hexdigest()
    calls = []
    monkeypatch.setattr(vt, "parse_variables", lambda p: calls.append(p) or parsed)
    assert vt.read_variables(path) == parsed and not calls  # from the table
    good = '"guid": "g", "ident": "i", "names": ["a"], "types": "0", "causalities": "2"'
    for damage in ('{"format": 2, "guid"', '{"format": 0}', '[1, 2]',
                   '{"format": 1, "guid": "g", "ident": "i", "variables": [["a", 0, "Real", '
                   '"input", null]]}',  # the older format: rows
                   '{"format": 2, %s, "refs": ["0"], "starts": [null]}' % good,
                   '{"format": 2, %s, "refs": [0, 1], "starts": [null]}' % good,
                   '{"format": 2, %s, "refs": [0], "starts": [null]}' % good.replace(
                       '"2"', '"9"'),
                   '{"format": 2, %s, "refs": [0], "starts": [null]}' % good.replace(
                       '"0"', '"x"')):
        entry.write_text(damage)
        assert vt.read_variables(path) == parsed and len(calls) == 1
        calls.clear()
        assert vt.read_variables(path) == parsed and not calls  # replaced whole
    entry.unlink()
    vt.keep_variables(path)  # the master's, before its workers start
    assert len(calls) == 1 and entry.is_file()
    vt.keep_variables(path)
    assert len(calls) == 1  # kept already: not parsed again
    monkeypatch.undo()
    other_cache = tmp_path / "other"
    monkeypatch.setattr(vt, "VARIABLES_CACHE", other_cache)
    vt.read_variables(lane_fmus["vehicle"])
    vt.read_variables(path)
    assert len(list(other_cache.glob("*.json"))) == 2


def test_interface_names_units_and_causality(small_fmus):
    md = {k: read_model_description(str(p)) for k, p in small_fmus.items()}
    var = {k: {v.name: v for v in m.modelVariables} for k, m in md.items()}
    # structured names with units, as documented in fmus/interface.py
    assert var["vehicle"]["wheelset[2].Fz"].unit == "N"
    assert var["vehicle"]["wheelset[2].yaw_rate"].unit == "rad/s"
    assert var["structure"]["wheelset[2].z_accel"].unit == "m/s2"
    assert var["structure"]["axle[1].vertical_rate"].unit == "m/s"
    assert var["excitation"]["ground.acc_y"].unit == "m/s2"
    assert var["vehicle"]["axle[3].wheel_load"].causality == "calculatedParameter"
    assert var["structure"]["axle[3].wheel_load"].causality == "parameter"
    assert var["structure"]["axle[3].x0"].causality == "calculatedParameter"
    assert var["excitation"]["axle[3].x0"].causality == "parameter"
    # every input of the structure is an output of another unit (connection rule)
    outs = {n for k in ("vehicle", "excitation") for n, v in var[k].items()
            if v.causality == "output"}
    ins = [n for n, v in var["structure"].items() if v.causality == "input"]
    assert ins and all(n in outs for n in ins)
    ins_v = [n for n, v in var["vehicle"].items() if v.causality == "input"]
    outs_s = {n for n, v in var["structure"].items() if v.causality == "output"}
    outs_e = {n for n, v in var["excitation"].items() if v.causality == "output"}
    assert ins_v and all(n in outs_s or n.startswith("ground.") for n in ins_v)
    # the ground acceleration (effective forces, absolute channels) from the excitation
    assert {n for n in ins_v if n.startswith("ground.")} == {
        "ground.acc_y", "ground.acc_z", "ground.acc_y_rate", "ground.acc_z_rate"} <= outs_e
    assert md["vehicle"].coSimulation.canGetAndSetFMUstate


def test_fmu_state_round_trip(small_fmus):
    """Getting the state, stepping on, restoring it and stepping again gives
    the same outputs (structure unit, the one with the most state)."""
    u = FmuUnit(small_fmus["structure"], "s")
    try:
        u.do("enterInitializationMode")
        u.do("exitInitializationMode")
        out = u.block([n for n in u.names("output", "Real")])
        for k in range(3):
            u.do("doStep", 0.001 * k, 0.001)
        state = u.fmu.getFMUstate()
        blob = u.fmu.serializeFMUstate(state)
        steps = lambda: [u.do("doStep", 0.001 * (3 + k), 0.001) for k in range(4)]
        steps()
        first = u.get(out).copy()
        u.fmu.setFMUstate(u.fmu.deSerializeFMUstate(blob))
        steps()
        assert np.array_equal(u.get(out), first)
        u.fmu.freeFMUstate(state)
    finally:
        u.close()


def test_lanes_are_independent_realizations(lane_fmus):
    """A 3-lane excitation unit gives, lane by lane, what 3 units of one lane
    give: lanes carry different pseudo-excitations in lock-step."""
    u = FmuUnit(lane_fmus["excitation"], "e")
    try:
        lanes = {"mode": [1, 1, 2], "source": [0, 4, 0], "frequency_index": [1, 0, 0],
                 "part": [0, 1, 0], "sample": [0, 0, 7]}
        u.set_values({nm.lane(k, l, 3): v[l] for k, v in lanes.items() for l in range(3)})
        u.do("enterInitializationMode")
        u.do("exitInitializationMode")
        for k in range(5):
            u.do("doStep", 0.001 * k, 0.001)
        names = [nm.irregularity(2, "vertical"), nm.ground("seismic_y")]
        got = u.get(u.block([nm.lane(n, l, 3) for n in names for l in range(3)]))
    finally:
        u.close()
    from railquake.models import excitation as ex

    p = from_dict(SMALL).params
    table = {k: np.array(v) for k, v in lanes.items()}
    gen = ex.lane_excitation(p, p["train"]["speed_kmh"] / 3.6, table)
    x0 = FmuUnit(lane_fmus["excitation"], "e2")
    try:
        x_axles = np.array([x0.vars[nm.axle_data(k + 1, "x0")].start
                            for k in range(4)], dtype=float)
    finally:
        x0.close()
    v = p["train"]["speed_kmh"] / 3.6
    vals = gen(0.005, x_axles + v * 0.005, v)
    expect = np.concatenate([vals.r["vertical"][1], vals.ag["seismic_y"]])
    assert np.allclose(got, expect, rtol=1e-12, atol=1e-15)
    assert got[1] == 0.0 and got[3] == 0.0  # lane 1 is seismic only, lane 0 track only


def test_vehicle_variant_has_the_same_interface(tmp_path):
    sc = from_dict({**SMALL, "train": {**SMALL["train"], "vehicle_model": "ice3_5dof"}})
    text = to_toml(sc.params)
    a = read_model_description(str(build_unit("vehicle", text, 1, tmp_path,
                                              "ice3_5dof")))
    b = read_model_description(str(build_unit("vehicle", text, 1, tmp_path)))
    assert a.coSimulation.modelIdentifier == "TrainVehicle_ice3_5dof"
    iface = lambda m: {(v.name, v.causality) for v in m.modelVariables
                       if v.causality in ("input", "calculatedParameter")
                       or v.name.startswith("wheelset[")}
    assert iface(a) == iface(b)


# ---------------------------------------------------------------------- FMI semantics
def test_scenario_start_value_is_the_scenario_text(small_fmus):
    """The `scenario` String start value survives XML attribute normalization
    (newlines written as &#10;): a tool that reads the modelDescription gets
    the TOML the unit was built from."""
    import tomllib

    text = to_toml(from_dict(SMALL).params)
    assert "\n" in text
    for kind, path in small_fmus.items():
        var = {v.name: v for v in read_model_description(str(path)).modelVariables}
        assert var["scenario"].start == text, kind
        assert tomllib.loads(var["scenario"].start) == tomllib.loads(text), kind


def test_excitation_axle_positions_default_to_the_structure_ones(small_fmus):
    """axle[k].x0 of the excitation unit starts at what the structure unit
    publishes for the build scenario."""
    md = {v.name: v for v in read_model_description(str(small_fmus["excitation"])).modelVariables}
    names = [nm.axle_data(k + 1, "x0") for k in range(4)]
    st = FmuUnit(small_fmus["structure"], "s")
    try:
        st.do("enterInitializationMode")
        published = st.get_real(names)
    finally:
        st.close()
    assert np.allclose([float(md[n].start) for n in names], published, rtol=1e-15, atol=0)


def test_parameters_set_in_initialization_mode_are_honoured(small_fmus):
    """FMI 2.0 lets a master set fixed parameters in initialization mode; the
    unit builds its model again (the structure's duration follows the speed)."""
    def duration(speed, in_init):
        u = FmuUnit(small_fmus["structure"], "s")
        try:
            if not in_init:
                u.set_values({"speed_kmh": speed})
            u.do("enterInitializationMode")
            if in_init:
                u.get_real(["duration"])
                u.set_values({"speed_kmh": speed})
            return u.get_real(["duration"])[0]
        finally:
            u.close()

    md = read_model_description(str(small_fmus["structure"]))
    default = float(next(v.start for v in md.modelVariables if v.name == "speed_kmh"))
    slow = duration(default / 2, True)
    assert slow == duration(default / 2, False)
    assert slow == pytest.approx(2 * duration(default, False), rel=1e-12)


def _step_unit(path, reads: bool, values: dict, n=4, h=0.001):
    """A unit stepped n times with the given Real inputs set before every
    step (scaled by the step number), outputs read between steps or not;
    returns every output at the end."""
    u = FmuUnit(path, "u")
    try:
        u.set_values({k: v for k, v in values.items() if not isinstance(v, float)})
        u.do("enterInitializationMode")
        u.do("exitInitializationMode")
        out = u.block(u.names("output", "Real"))
        ins = {k: v for k, v in values.items() if isinstance(v, float)}
        blk = u.block(list(ins))
        for k in range(n):
            if reads:
                u.get(out)
            u.set(blk, np.array(list(ins.values())) * (k + 1))
            if reads:
                u.get(out)
            u.do("doStep", k * h, h)
        return u.get(out).copy()
    finally:
        u.close()


@pytest.mark.parametrize("kind", ["vehicle", "structure"])
def test_reading_outputs_does_not_change_the_trajectory(small_fmus, kind):
    """Outputs read between steps (before and after new inputs) leave the
    unit's trajectory as it is without the reads."""
    if kind == "vehicle":
        values = {"motion_ahead": 1, nm.motion(1, "z"): 1e-4, nm.motion(2, "z", 1): 1e-3,
                  nm.motion_ahead(1, "z"): 2e-4, nm.motion(3, "roll", 2): 0.1}
    else:
        values = {"lookahead": 1, nm.force(1, "Fz"): 1e3, nm.force(2, "Fz", 1): 1e5,
                  nm.force(3, "Fy"): 50.0}
    a = _step_unit(small_fmus[kind], True, values)
    b = _step_unit(small_fmus[kind], False, values)
    assert np.array_equal(a, b)


def test_vehicle_forces_after_a_step_use_its_extrapolated_inputs(small_fmus):
    """Read right after a step, before new inputs (start-of-step semantics),
    the forces carry the wheelset motion the step extrapolated to its end,
    the same forces as with that motion set explicitly."""
    h = 0.001
    q, qd, qdd = 2e-4, -3e-3, 0.5
    names = [nm.motion(2, "z", o) for o in range(3)]
    forces = [nm.force(k + 1, f, o) for k in range(4) for f in nm.FORCES for o in range(2)]

    def run(explicit):
        u = FmuUnit(small_fmus["vehicle"], "v")
        try:
            u.do("enterInitializationMode")
            u.do("exitInitializationMode")
            blk = u.block(names)
            u.set(blk, [q, qd, qdd])
            u.do("doStep", 0.0, h)
            if explicit:
                u.set(blk, [q + h * qd + 0.5 * h * h * qdd, qd + h * qdd, qdd])
            return u.get(u.block(forces)).copy()
        finally:
            u.close()

    held, explicit = run(False), run(True)
    assert np.allclose(held, explicit, rtol=1e-12, atol=1e-9)
    assert not np.allclose(held[::2], 0.0)


def test_vehicle_starts_in_equilibrium_on_the_inputs_at_exit(small_fmus):
    """The vehicle's initial state is the equilibrium on the wheelset motion
    present at fmi2ExitInitializationMode, whatever it was given before."""
    z = nm.motion(1, "z")
    out = [nm.force(k + 1, "Fz") for k in range(4)] + ["motor_bogie_vertical_acc"]

    def run(first):
        u = FmuUnit(small_fmus["vehicle"], "v")
        try:
            u.do("enterInitializationMode")
            blk = u.block([z])
            if first is not None:
                u.set(blk, [first])
                u.get(u.block(out))  # a static iteration read
            u.set(blk, [-1e-3])
            u.do("exitInitializationMode")
            return u.get(u.block(out)).copy()
        finally:
            u.close()

    assert np.allclose(run(5e-3), run(None), rtol=1e-12, atol=1e-12)


def test_closing_a_unit_removes_its_extraction_folder(small_fmus):
    import os

    u = FmuUnit(small_fmus["excitation"], "e")
    folder = u.dir
    assert os.path.isdir(folder)
    u.close()
    assert not os.path.exists(folder)
    u.close()  # twice is harmless


@pytest.mark.parametrize("lookahead", [0, 1])
def test_structure_predicts_the_motion_one_step_ahead(small_fmus, lookahead):
    """wheelset[k].*_ahead: with lookahead = 1 the motion a trial of the
    coming step reaches (the step itself reaches it when the inputs do not
    change), with 0 the Taylor extrapolation of the motion."""
    h = 0.001
    q = [nm.motion(k + 1, m, o) for k in range(4) for m in nm.MOTION for o in range(3)]
    ahead = [nm.motion_ahead(k + 1, m, o) for k in range(4) for m in nm.MOTION
             for o in range(2)]
    u = FmuUnit(small_fmus["structure"], "s")
    try:
        u.set_values({"lookahead": lookahead})
        u.do("enterInitializationMode")
        u.set(u.block([nm.force(1, "Fz"), nm.force(2, "Fz", 1)]), [2e3, 1e5])
        u.do("exitInitializationMode")
        now = u.get(u.block(q)).reshape(4, 4, 3).copy()
        pred = u.get(u.block(ahead)).reshape(4, 4, 2).copy()
        u.do("doStep", 0.0, h)
        after = u.get(u.block(q)).reshape(4, 4, 3).copy()
    finally:
        u.close()
    if lookahead:
        assert np.allclose(pred, after[..., :2], rtol=1e-12, atol=1e-15)
    else:
        taylor = np.stack([now[..., 0] + h * now[..., 1] + 0.5 * h * h * now[..., 2],
                           now[..., 1] + h * now[..., 2]], axis=-1)
        assert np.allclose(pred, taylor, rtol=1e-12, atol=1e-15)
    assert not np.allclose(pred[..., 0], now[..., 0])


@pytest.mark.parametrize("kind", ["vehicle", "structure", "excitation"])
def test_units_declare_the_protocol_parameters(small_fmus, kind):
    """Every parameter of fmus.protocol is in the unit's modelDescription
    with its type and unit, and everything a master sets at set-up is a
    parameter of the unit (one declaration serves units, master and SSP)."""
    from railquake.fmus import protocol
    from railquake.models.excitation import lane_table

    md = read_model_description(str(small_fmus[kind]))
    by_name = {v.name: v for v in md.modelVariables}
    typ = {"real": "Real", "int": "Integer", "str": "String"}
    for par in protocol.PARAMETERS[kind]:
        v = by_name[par.name]  # one lane: plain names
        assert (v.causality, v.type) == ("parameter", typ[par.kind]), par.name
        assert (v.unit if par.kind == "real" else None) == par.unit, par.name
    sc = from_dict(SMALL)
    for master in protocol.MASTERS:
        values = protocol.setup_values(sc.params, sc.text, master, [1], lane_table(1))
        for name in values[kind]:
            assert by_name[name].causality == "parameter", (master, name)
