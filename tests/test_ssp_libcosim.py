"""The SSP package of master/ssp.py in an independent FMI master (libcosim,
through libcosimpy): the SSD is generated from the modelDescriptions, the
parameter bindings reach the units unchanged, the gravity run goes to the
end, and its report channels are compared with our master's gravity run of
the same scenario on one lane (docs/ssp.md).

libcosim's fixed-step algorithm is a Jacobi master that reads every output
right after fmi2DoStep, before it sets the new inputs.  Our master with
``cosim.ordering = "jacobi"`` runs the same algorithm on the same units, so
the two must agree: every report channel within 1 % of its peak (measured:
a few thousandths of a percent, from libcosim's shorter initialization).
Against our default Gauss-Seidel run (the issue's comparison) the
difference is that of the coupling schemes, held to the same 1 % (measured:
0.24 %).  Both tables are printed (``pytest -rP``) and recorded as test
properties.
"""
from __future__ import annotations

import copy
import ctypes
import hashlib
import zipfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from railquake.master.scenario import load, to_toml
from railquake.master.ssp import SSD_NAME, write_ssp

libcosimpy = pytest.importorskip("libcosimpy")
from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy._internal import get_last_error_message, libcosimc, wrap_function  # noqa: E402

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "quick.toml"
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
TOLERANCE = 0.01  # of the channel's peak
ZERO = 1e-6  # a channel whose peak is below ZERO x the largest peak of its unit is
#              zero by symmetry in a gravity run: compared against that floor


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scenario():
    return load(SCENARIO)


@pytest.fixture(scope="module")
def package(scenario, tmp_path_factory):
    return write_ssp(scenario, tmp_path_factory.mktemp("ssp") / "quick.ssp")


@pytest.fixture(scope="module")
def ssd(package):
    with zipfile.ZipFile(package) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read(SSD_NAME))
    return root, names


@pytest.fixture(scope="module")
def model_descriptions(package, tmp_path_factory):
    from fmpy import read_model_description

    tmp = tmp_path_factory.mktemp("fmus_of_ssp")
    with zipfile.ZipFile(package) as z:
        z.extractall(tmp)
    root = ET.parse(tmp / SSD_NAME).getroot()
    return {c.get("name"): read_model_description(str(tmp / c.get("source")))
            for c in root.iterfind(".//ssd:Component", NS)}


def _execution(package) -> CosimExecution:
    log_output_level(CosimLogLevel.WARNING)
    try:
        return CosimExecution.from_ssp_file(str(package))
    except AssertionError:
        raise AssertionError(f"libcosim cannot load {package}: "
                             f"{get_last_error_message()}") from None


def _variables(ex):
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    return idx, {k: {v.name.decode(): v for v in ex.slave_variables(i)}
                 for k, i in idx.items()}


def _report_channels(variables) -> dict:
    """The vehicle's and structure's outputs that are not wheelset[...]
    coupling variables."""
    return {k: [n for n, v in variables[k].items()
                if v.causality == CosimVariableCausality.OUTPUT.value
                and not n.startswith("wheelset[")]
            for k in ("vehicle", "structure")}


def _samples(observer, slave: int, ref: int, n: int):
    """All samples of a time series from step 0.  (libcosimpy's
    time_series_real_samples counts the samples by their non-zero step
    numbers, which drops one sample whenever step 0 is included; the C call
    returns the count itself.)"""
    get = wrap_function(lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
                        restype=ctypes.c_int64,
                        argtypes=[type(observer.ptr()), ctypes.c_int, ctypes.c_uint32,
                                  ctypes.c_int64, ctypes.c_size_t,
                                  ctypes.POINTER(ctypes.c_double),
                                  ctypes.POINTER(ctypes.c_int64),
                                  ctypes.POINTER(ctypes.c_int64)])
    vals, steps, times = (ctypes.c_double * n)(), (ctypes.c_int64 * n)(), (ctypes.c_int64 * n)()
    got = get(observer.ptr(), slave, ref, 0, n, vals, steps, times)
    assert got >= 0, get_last_error_message()
    return np.array(steps[:got]), np.array(times[:got]) * 1e-9, np.array(vals[:got])


@pytest.fixture(scope="module")
def libcosim_run(package, ssd):
    """The package run to its stop time in libcosim, with a time-series
    observer on the report channels only."""
    root, _ = ssd
    exp = root.find("ssd:DefaultExperiment", NS)
    stop = float(exp.get("stopTime"))
    step = float(exp.find(".//osp:FixedStepAlgorithm", NS).get("baseStepSize"))
    n = int(round(stop / step))
    ex = _execution(package)
    idx, variables = _variables(ex)
    channels = _report_channels(variables)
    ts = CosimObserver.create_time_series(buffer_size=n + 10)
    ex.add_observer(ts)
    for kind, names in channels.items():
        for name in names:
            assert ts.start_time_series(idx[kind], variables[kind][name].reference,
                                        CosimVariableType.REAL)
    assert ex.simulate_until(int(round(stop * 1e9))), get_last_error_message()
    out, steps, times = {}, None, None
    for kind, names in channels.items():
        for name in names:
            steps, times, out[name] = _samples(ts, idx[kind], variables[kind][name].reference,
                                               n + 5)
    del ex  # the execution before its observers
    return dict(steps=steps, time=times, values=out, channels=channels, n=n)


def _master_run(scenario, fmu_dir, shared, ordering=None):
    """Our master's gravity run of the scenario on one lane, every
    communication step kept.  tests/test_system_fmu.py compares with the same
    runs: each is run once per session (conftest.shared), keyed by the
    resolved scenario text it runs, the units built once (conftest.session_fmu_dir)."""
    from railquake.master.cosim import CosimEngine
    from railquake.models.excitation import LaneSet

    p = copy.deepcopy(scenario.params)
    p["run"]["lanes"] = 1
    if ordering:
        p["cosim"]["ordering"] = ordering
    key = "master-gravity-1-lane-" + hashlib.sha256(to_toml(p).encode()).hexdigest()[:16]
    return shared(key, lambda: CosimEngine(p, fmu_dir=fmu_dir).run_lanes(LaneSet(1), [1.0],
                                                                           out_every=1))


@pytest.fixture(scope="module")
def master_runs(scenario, session_fmu_dir, shared):
    cache = {}

    def get(ordering):
        if ordering not in cache:
            cache[ordering] = _master_run(scenario, session_fmu_dir, shared,
                                          None if ordering == "scenario" else ordering)
        return cache[ordering]
    return get


# ---------------------------------------------------------------------- the SSD
def _params(component) -> dict:
    out = {}
    for par in component.iterfind(".//ssv:Parameter", NS):
        (val,) = list(par)
        out[par.get("name")] = (val.tag.split("}")[1], val.get("value"))
    return out


def test_ssd_is_generated_from_the_model_descriptions(scenario, package, ssd,
                                                     model_descriptions):
    from fmpy.ssp.ssd import read_ssd

    read_ssd(str(package), validate=True)  # against the SSP 1.0 schemas fmpy ships
    root, files = ssd
    assert root.tag == f"{{{NS['ssd']}}}SystemStructureDescription"
    comps = {c.get("name"): c for c in root.iterfind("ssd:System/ssd:Elements/ssd:Component",
                                                     NS)}
    assert set(comps) == {"vehicle", "structure", "excitation"}
    assert {c.get("source") for c in comps.values()} <= files
    md = {k: {v.name: v for v in m.modelVariables} for k, m in model_descriptions.items()}

    # connections: output name == input name, nothing else, every coupling input fed
    conns = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
              c.get("endConnector")) for c in root.iterfind(".//ssd:Connection", NS)}
    expected = {(s, n, d, n) for d in md for n, v in md[d].items() if v.causality == "input"
                for s in md if s != d and n in md[s] and md[s][n].causality == "output"}
    assert conns == expected
    for kind in ("vehicle", "structure"):
        inputs = {n for n, v in md[kind].items() if v.causality == "input"}
        assert inputs == {c[3] for c in conns if c[2] == kind}, kind
    assert len(conns) < 1000  # libcosim's SSD loading grows with its square

    # connectors: every input and output, with the modelDescription's type and unit
    defined = {u.get("name") for u in root.iterfind("ssd:Units/ssc:Unit", NS)}
    for kind, comp in comps.items():
        conn = {c.get("name"): c for c in comp.iterfind("ssd:Connectors/ssd:Connector", NS)}
        assert set(conn) == {n for n, v in md[kind].items()
                             if v.causality in ("input", "output")}
        for name, c in conn.items():
            v = md[kind][name]
            assert c.get("kind") == v.causality
            (typ,) = list(c)
            assert typ.tag == f"{{{NS['ssc']}}}{v.type}"
            assert typ.get("unit") == v.unit
            assert v.unit is None or v.unit in defined

    # parameter bindings
    par = {k: _params(c) for k, c in comps.items()}
    for kind in comps:
        assert par[kind]["scenario"] == ("String", SCENARIO.read_text())
        assert all(md[kind][n].causality == "parameter" for n in par[kind])
    for kind in ("vehicle", "structure"):
        assert par[kind]["inputs_at_step_end"] == ("Integer", "0")
        assert par[kind]["gravity"] == ("Integer", "1")
    assert par["vehicle"]["motion_ahead"] == ("Integer", "1")
    assert par["structure"]["lookahead"] == ("Integer", "1")
    assert par["excitation"]["mode"] == ("Integer", "0")
    handed = {n for n, v in md["vehicle"].items() if v.causality == "calculatedParameter"
              and n in md["structure"] and md["structure"][n].causality == "parameter"}
    assert handed and handed <= set(par["structure"])
    x0 = {n for n, v in md["structure"].items() if n.endswith(".x0")}
    assert len(x0) == sum(1 for n in md["vehicle"] if n.endswith(".offset"))
    assert x0 <= set(par["excitation"])

    # default experiment
    exp = root.find("ssd:DefaultExperiment", NS)
    assert float(exp.get("startTime")) == 0.0
    alg = exp.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    assert float(alg.get("baseStepSize")) == scenario.params["cosim"]["step"]


def test_libcosim_loads_it_and_the_units_receive_the_bindings(package, ssd):
    """One step with a last-value observer: the structure holds exactly the
    vehicle's published calculated parameters, the excitation exactly the
    structure's axle[k].x0, every unit the scenario text; the stop time is
    the structure's calculated duration."""
    root, _ = ssd
    ex = _execution(package)
    idx, variables = _variables(ex)
    assert set(idx) == {"vehicle", "structure", "excitation"}
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    assert ex.step(1)

    def real(kind, names):
        return np.array(last.last_real_values(idx[kind],
                                              [variables[kind][n].reference for n in names]))

    def integer(kind, name):
        return last.last_integer_values(idx[kind], [variables[kind][name].reference])[0]

    calc = {k: [n for n, v in variables[k].items()
                if v.causality == CosimVariableCausality.CALCULATED_PARAMETER.value]
            for k in ("vehicle", "structure")}
    handed = [n for n in calc["vehicle"] if n in variables["structure"]]
    assert handed
    assert np.array_equal(real("vehicle", handed), real("structure", handed))
    x0 = [n for n in calc["structure"] if n.endswith(".x0")]
    assert x0 and np.array_equal(real("structure", x0), real("excitation", x0))
    text = SCENARIO.read_text()
    for kind in idx:
        got = last.last_string_values(idx[kind], [variables[kind]["scenario"].reference])[0]
        assert got.decode() == text, kind
    for kind in ("vehicle", "structure"):
        assert integer(kind, "inputs_at_step_end") == 0
        assert integer(kind, "gravity") == 1
    assert integer("vehicle", "motion_ahead") == 1
    assert integer("structure", "lookahead") == 1
    assert integer("excitation", "mode") == 0
    stop = float(root.find("ssd:DefaultExperiment", NS).get("stopTime"))
    assert real("structure", ["duration"])[0] == stop
    del ex  # the execution before its observer


def test_libcosim_runs_the_gravity_case_to_the_end(libcosim_run, master_runs):
    """Every communication point from 0 to the stop time, finite, the same
    instants and the same report channels as our master."""
    run, ref = libcosim_run, master_runs("scenario")
    assert np.array_equal(run["steps"], np.arange(run["n"] + 1))
    assert np.allclose(run["time"], ref.time, rtol=0, atol=1e-9)
    assert sorted(run["values"]) == sorted(ref.names)
    assert not set(run["channels"]["vehicle"]) & set(run["channels"]["structure"])
    for name, v in run["values"].items():
        assert np.isfinite(v).all(), name


def deviations(run, ref) -> dict:
    """Per channel: max |libcosim - ours| over the run, relative to the
    channel's peak; for a channel that is zero by symmetry, relative to the
    floor ZERO x the largest peak among the channels of its unit."""
    peak = {n: np.abs(ref.values[i, :, 0]).max() for i, n in enumerate(ref.names)}
    largest = {}
    for n, u in zip(ref.names, ref.units):
        largest[u] = max(largest.get(u, 0.0), peak[n])
    out = {}
    for i, (n, u) in enumerate(zip(ref.names, ref.units)):
        scale = max(peak[n], ZERO * largest[u])
        out[n] = np.abs(run["values"][n] - ref.values[i, :, 0]).max() / scale
    return out


def _table(dev) -> str:
    return "\n".join(f"  {n:40s} {d:8.4%}" for n, d in sorted(dev.items(), key=lambda kv: -kv[1]))


def _assert_within_tolerance(run, ref, label, key, record_property) -> None:
    """Print and record the deviations of another master's ``run`` from our
    master's ``ref`` (``label`` names both), and hold every channel to
    TOLERANCE of its peak."""
    dev = deviations(run, ref)
    print(f"{label}: max |difference| / peak\n" + _table(dev))
    for n, d in dev.items():
        record_property(f"{key}.{n}", f"{d:.6%}")
    bad = {n: f"{d:.2%}" for n, d in sorted(dev.items(), key=lambda kv: -kv[1])
           if d > TOLERANCE}
    assert not bad, f"{len(bad)} channels beyond {TOLERANCE:.0%}: {bad}"


def test_libcosim_agrees_with_our_jacobi_master(libcosim_run, master_runs, record_property):
    """Every report channel within 1 % of its peak over the run (zero-by-
    symmetry channels: within the floor) against our master running the
    algorithm libcosim runs (Jacobi, outputs read before new inputs, the same
    communication step): two FMI masters on the same units."""
    _assert_within_tolerance(libcosim_run, master_runs("jacobi"),
                             "libcosim vs our master, Jacobi", "jacobi",
                             record_property)


def test_libcosim_reproduces_our_default_gauss_seidel_run(libcosim_run, master_runs,
                                                          record_property):
    """The issue's comparison: libcosim against our master with the
    scenario's own ordering (Gauss-Seidel), every report channel within 1 %
    of its peak.  What differs is the coupling scheme (Jacobi with the
    structure's look-ahead against Gauss-Seidel; docs/ssp.md): measured at
    most 0.24 %, without the look-ahead 44 %."""
    _assert_within_tolerance(libcosim_run, master_runs("scenario"),
                             "libcosim vs our master, Gauss-Seidel",
                             "gauss_seidel", record_property)
