"""The coupled system as one FMU (master/system_fmu.py, docs/ssp.md): built
by ``railquake build-fmus --system``, valid for fmpy, run by fmpy's
``simulate_fmu`` as any host runs a single FMU, and compared with our
master's gravity run of the same scenario on one lane with the measure of
tests/test_ssp_libcosim.py (max |difference| over the run / the channel's
peak, zero-by-symmetry channels against a floor), every report channel
within 1 %; libcosim loads and steps it.

The container inside is a Jacobi master with no exchange between
fmi2ExitInitializationMode and the first step; what it reaches against our
two orderings is printed (``pytest -rP``) and recorded as test properties.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from railquake.master import ssp, system_fmu as sf
from railquake.master.cli import main
from railquake.master.scenario import load

from test_ssp_libcosim import _assert_within_tolerance, _master_run  # noqa: E402

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "quick.toml"


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scenario():
    return load(SCENARIO)


def _build(tmp_path_factory, lanes: int) -> Path:
    out = tmp_path_factory.mktemp(f"system{lanes}")
    argv = ["build-fmus", "--scenario", str(SCENARIO), "--system", "--out", str(out)]
    assert main(argv + (["--lanes", str(lanes)] if lanes > 1 else [])) == 0
    return sf.system_fmu_path(out, "quick")


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """The one-lane system FMU of the quick scenario, built with the CLI."""
    return _build(tmp_path_factory, 1)


@pytest.fixture(scope="module")
def system2(tmp_path_factory):
    return _build(tmp_path_factory, 2)


@pytest.fixture(scope="module")
def md(system):
    from fmpy import read_model_description

    return read_model_description(str(system), validate=True)


@pytest.fixture(scope="module")
def units(scenario):
    from railquake.fmus.build import build_all

    paths = build_all(scenario.text, 1, sf.FMU_DIR, scenario.params["train"]["vehicle_model"])
    return {k: ssp.Unit(k, paths[k]) for k in sf.COMPONENTS}


@pytest.fixture(scope="module")
def fmpy_run(system, md, scenario):
    """simulate_fmu to the stop time of the FMU, one output per
    communication step (the instants our master records)."""
    from fmpy import simulate_fmu

    step = float(md.defaultExperiment.stepSize)
    n = int(round(float(md.defaultExperiment.stopTime) / step))
    res = simulate_fmu(str(system), stop_time=n * step, output_interval=step)
    return res, n


@pytest.fixture(scope="module")
def master_runs(scenario, session_fmu_dir, shared):
    """Our master's runs, the same as tests/test_ssp_libcosim.py's (once per session)."""
    cache = {}

    def get(ordering):
        if ordering not in cache:
            cache[ordering] = _master_run(scenario, session_fmu_dir, shared, ordering)
        return cache[ordering]
    return get


# ---------------------------------------------------------------------- the FMU
def test_bad_input_is_a_one_line_error(tmp_path, capsys):
    """--system without --scenario, or no lane: exit code 2, one line."""
    assert main(["build-fmus", "--system", "--out", str(tmp_path)]) == 2
    assert main(["build-fmus", "--scenario", str(SCENARIO), "--system", "--lanes", "0",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("railquake: error:") for e in err)
    assert "--scenario" in err[0] and "--lanes" in err[1]
    assert not list(tmp_path.iterdir())


def test_fmpy_validation(system, md):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(system)) == []
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    names = zipfile.ZipFile(system).namelist()
    assert "Container.zip" not in names
    assert "binaries/linux64/container_fmu.so" in names


def test_every_report_channel_is_an_output_with_its_unit(md, master_runs):
    """The outputs are our master's report channels, no more (the coupling
    variables stay inside), each with the unit of its channel."""
    ref = master_runs("jacobi")
    out = {v.name: v for v in md.modelVariables if v.causality == "output"}
    assert sorted(out) == sorted(ref.names)
    for name, unit in zip(ref.names, ref.units):
        want = None if unit in ("-", "") else unit.replace("^", "")
        assert out[name].unit == want, name
    defined = {u.name for u in md.unitDefinitions}
    assert {v.unit for v in out.values() if v.unit} <= defined


def test_the_parameters_a_host_may_change(md, units, scenario):
    """Declared: the scalar parameters of PARAMETERS, the lane description
    (gravity and the excitation's lane keys) and the calculated duration;
    none of the scalars changes what our master hands over at
    initialization, so the values baked in stay right when a host changes
    them."""
    par = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    lane_keys = ("gravity", "mode", "source", "frequency_index", "part", "sample")
    assert sorted(par) == sorted(sf.PARAMETERS + lane_keys)
    calc = [v.name for v in md.modelVariables if v.causality == "calculatedParameter"]
    assert calc == ["duration"]
    assert float(par["speed_kmh"].start) == scenario.params["train"]["speed_kmh"]
    assert par["gravity"].start == "1" and par["mode"].start == "0"

    values, _ = sf.start_values(scenario, units, 1)
    base = ssp.handover_values(units, values)
    changed = {"speed_kmh": 250.0, "dbga": 0.3, "grade": "high", "seed": 7}
    assert set(changed) == set(sf.PARAMETERS)
    for name, new in changed.items():
        v = {k: dict(vals, **({name: new} if name in units[k].vars else {}))
             for k, vals in values.items()}
        got = ssp.handover_values(units, v)
        assert got[0] == base[0] and got[1] == base[1], name


def test_the_handed_over_values_are_baked_in(system, units, scenario):
    """container.json sets, at instantiation, what our master hands over:
    the vehicle's calculated parameters on the structure, the structure's
    axle positions on the excitation, and the set-up values of a Jacobi
    master (look-ahead on)."""
    cfg = json.loads(zipfile.ZipFile(system).read("resources/container.json"))
    names = [c["name"] for c in cfg["components"]]
    assert names == list(sf.COMPONENTS)
    vr_name = {k: {v.valueReference: v.name for v in units[k].md.modelVariables}
               for k in names}
    start = {}
    for var in cfg["variables"]:
        if "start" in var:
            for comp, vr in var["mappings"]:
                k = names[comp]
                if vr in vr_name[k]:
                    start[(k, vr_name[k][vr])] = var["start"][0]
    values, _ = sf.start_values(scenario, units, 1)
    veh, st, _ = ssp.handover_values(units, values)
    assert veh and all(float(start[("structure", n)]) == x for n, x in veh.items())
    assert st and all(float(start[("excitation", n)]) == x for n, x in st.items())
    assert start[("structure", "lookahead")] == "1"
    assert start[("vehicle", "motion_ahead")] == "1"
    assert start[("structure", "inputs_at_step_end")] == "0"


# ---------------------------------------------------------------------- the run
def _as_run(res, n):
    return {"values": {k: res[k][:n + 1] for k in res.dtype.names if k != "time"}}


def test_fmpy_runs_it_to_the_end(fmpy_run, master_runs):
    res, n = fmpy_run
    ref = master_runs("jacobi")
    assert len(res) == n + 1 == len(ref.time)
    assert np.allclose(res["time"], ref.time, rtol=0, atol=1e-9)
    for name in ref.names:
        assert np.isfinite(res[name]).all(), name


@pytest.mark.parametrize("ordering", ["jacobi", "gauss-seidel"])
def test_it_reproduces_our_master(fmpy_run, master_runs, ordering, record_property):
    """Every report channel within 1 % of its peak over the gravity run,
    against our master in both orderings (measured: at most 0.90 % against
    Jacobi, 0.85 % against Gauss-Seidel, trailer_bogie_pitch_acc in the
    second step: the structure's first step takes the vehicle's static
    forces, without damping, where our master hands over the running ones;
    docs/ssp.md)."""
    res, n = fmpy_run
    _assert_within_tolerance(_as_run(res, n), master_runs(ordering),
                             f"system FMU in fmpy vs our master, {ordering}", ordering,
                             record_property)


def test_libcosim_loads_and_steps_it(system, md, fmpy_run):
    """libcosim takes the FMU as one slave and steps it; its values at
    every communication point are fmpy's (two hosts, the same FMU)."""
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    res, _ = fmpy_run
    step = float(md.defaultExperiment.stepSize)
    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=int(round(step * 1e9)))
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(system), instance_name="system"))
    assert idx >= 0
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert set(outputs) <= set(refs)
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    done = 0
    for k in (1, 10):
        assert ex.step(k - done)
        done = k
        got = np.array(last.last_real_values(idx, [refs[n] for n in outputs]))
        want = np.array([res[n][k] for n in outputs])
        assert np.isfinite(got).all()
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max()), k
    del ex  # the execution before its observer


# ---------------------------------------------------------------------- lanes
def test_lanes(system2, fmpy_run):
    """--lanes 2: every channel and lane parameter per lane; the gravity
    lane reproduces the one-lane FMU (to round-off: the lanes are computed
    together), a lane without gravity and without excitation stays exactly
    at rest (no static state leaks into it)."""
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(system2)) == []
    md2 = read_model_description(str(system2))
    res1, _ = fmpy_run
    one = [n for n in res1.dtype.names if n != "time"]
    outs = {v.name for v in md2.modelVariables if v.causality == "output"}
    assert outs == {f"{n}[{l}]" for n in one for l in (0, 1)}
    par = {v.name for v in md2.modelVariables if v.causality == "parameter"}
    assert {"gravity[0]", "gravity[1]", "mode[1]", "sample[1]"} <= par
    step = float(md2.defaultExperiment.stepSize)
    n = 40
    res = simulate_fmu(str(system2), stop_time=n * step, output_interval=step,
                       start_values={"gravity[1]": 0})
    unit = {v.name: v.unit for v in md2.modelVariables}
    largest = {}
    for name in one:
        u = unit[f"{name}[0]"]
        largest[u] = max(largest.get(u, 0.0), np.abs(res1[name]).max())
    for name in one:  # round-off of another lane layout: 1e-9 of the unit's peak
        scale = largest[unit[f"{name}[0]"]]
        assert np.abs(res[f"{name}[0]"] - res1[name][:n + 1]).max() <= 1e-9 * scale, name
        assert not np.any(res[f"{name}[1]"]), name


def test_structure_publishes_its_prediction_in_initialization_mode(units):
    """With lookahead = 1 the structure's wheelset[k].*_ahead read in
    initialization mode are the prediction it publishes at t = 0 after
    fmi2ExitInitializationMode (a trial of the first step from the static
    state under the forces received), not a Taylor extrapolation: a master
    that exchanges nothing between initialization and the first step (the
    container) gives the vehicle what our master gives it."""
    from railquake.fmus import interface as nm
    from railquake.master.fmu_unit import FmuUnit

    st = units["structure"]
    ahead = [n for n in st.names("output") if n.endswith("_ahead")]
    forces = [n for n in st.names("input") if n.startswith("wheelset[")]
    u = FmuUnit(st.path, "s")
    try:
        u.set_values({"lookahead": 1})
        u.do("enterInitializationMode")
        u.get(u.block([nm.motion(1, "z")]))  # the static state without forces
        f = u.block(forces)
        u.set(f, np.linspace(1e3, 2e3, len(forces)))
        in_init = u.get(u.block(ahead)).copy()
        u.do("exitInitializationMode")
        after = u.get(u.block(ahead)).copy()
    finally:
        u.close()
    assert np.array_equal(in_init, after)
    assert np.abs(after).max() > 0
