"""Running safety (models/safety.py): the estimate the summary leads with (the
Gaussian sampling of the PEM pseudo responses) against the share of
independent Monte Carlo samples (mcm.sampler = "spectral", drawn from the
PSDs on their own harmonics) that exceed the limit, on a case where each
probability lies between 0.05 and 0.95: the derailment coefficient (limit
lowered from 0.8 to 0.3: Q - mu P is ruled by the vertical force's spread, so
its probability moves little with mu), the wheel-load reduction (0.6) and the carbody
vertical acceleration (limit lowered from 1.3 to 0.25 m/s^2); the first-passage
approximations labelled against it; the file layout of /safety; the crossing
rates against their closed forms."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master.run import execute
from railquake.master.scenario import Scenario, load, to_toml
from railquake.master.summary import safety_lines, safety_rows
from railquake.models import safety

ROOT = Path(__file__).resolve().parent.parent
N_MCM = 200
# the quick scenario cut to one motor car on 2 spans, irregularities alone, its
# converged irregularity grid (96 adaptive bins: with 16 log bins the wheel-load
# decrement's variance is low enough to move its probability from 0.88 to 0.74),
# quick's output step (5 ms: the pseudo responses of the criteria are kept at
# every step by default, safety.output_every = 0, as MCM's extremes are)
CASE = {("train", "n_trailers"): 0, ("bridge", "n_spans"): 2, ("pem", "n_seismic"): 16,
        ("run", "lanes"): 200, ("mcm", "n_samples"): N_MCM,
        ("safety", "carbody_vertical_acc"): 0.25, ("safety", "derailment_coefficient"): 0.3,
        ("seismic", "enabled"): False}
CHECKED = ("motor_derailment_coefficient", "motor_wheel_load_reduction",
           "motor_carbody_vertical_acc")


@pytest.fixture(scope="module")
def pem_mcm(tmp_path_factory):
    p = load(ROOT / "scenarios" / "quick.toml").params
    for (sec, key), val in CASE.items():
        p[sec][key] = val
    out = tmp_path_factory.mktemp("safety") / "safety.h5"
    execute(Scenario(None, to_toml(p), p), "all", "monolithic", out, workers=2,
            progress=False)
    return out


@pytest.mark.slow
def test_safety_layout(pem_mcm):
    with h5py.File(pem_mcm, "r") as f:
        s = f["safety"]
        assert s.attrs["first_passage"] == "vanmarcke"
        for name in ("motor_derailment_coefficient", "motor_wheel_load_reduction",
                     "motor_lateral_wheelset_force", "motor_carbody_vertical_acc",
                     "motor_carbody_lateral_acc"):
            a = s[name].attrs
            assert a["source"] and a["unit"] and 0.0 <= a["p_exceed"] <= 1.0
            assert a["p_exceed"] == a["p_exceed_vanmarcke"]
            assert 0.0 <= a["p_exceed_poisson"] <= 1.0
            assert a["n_samples"] == N_MCM and 0.0 <= a["p_exceed_mcm"] <= 1.0
            assert a["p_exceed_mcm_se"] == pytest.approx(
                safety.share_error(a["p_exceed_mcm"], N_MCM))
        # Prud'homme: 10 kN + P0 / 3 with the motor car's 16 t axle load
        assert s["motor_lateral_wheelset_force"].attrs["limit"] == pytest.approx(
            10e3 + 1.6e4 * 9.81 / 3)
        assert s["motor_carbody_vertical_acc"].attrs["limit"] == 0.25


@pytest.mark.slow
def test_the_estimate_within_mcm_sampling_error(pem_mcm):
    """The Gaussian sampling of the pseudo responses within 3 sampling errors
    (its own and the MCM share's, binomial) of the share of independent
    samples that exceed, for the three criteria, each between 0.05 and 0.95.
    Measured (these 200 samples): carbody 0.387 +- 0.008 against 0.385 +-
    0.034, wheel-load 0.883 +- 0.005 against 0.895 +- 0.022, derailment 0.179
    +- 0.006 against 0.130 +- 0.024 (2.0 errors: the random-phase samples are
    slightly lighter-tailed than Gaussian, docs/verification.md); Vanmarcke
    0.527, 0.840, 0.179."""
    with h5py.File(pem_mcm, "r") as f:
        for name in CHECKED:
            a = f[f"safety/{name}"].attrs
            p_mcm, se_mcm = a["p_exceed_mcm"], a["p_exceed_mcm_se"]
            p_g, se_g = a["p_exceed_gauss"], a["p_exceed_gauss_se"]
            assert 0.05 <= p_mcm <= 0.95, (name, p_mcm)
            assert abs(p_g - p_mcm) < 3 * np.hypot(se_mcm, se_g), (name, p_g, p_mcm)


@pytest.mark.slow
def test_the_summary_leads_with_the_estimate_and_labels_the_approximations(pem_mcm):
    lines = safety_lines(pem_mcm)
    assert "Estimate: Gaussian sampling" in lines[0] and "approximations" in lines[0]
    with h5py.File(pem_mcm, "r") as f:
        rows = {r["criterion"]: r for r in safety_rows(f)}
    for name in CHECKED:
        r = rows[name]
        line = next(x for x in lines if x.strip().startswith(name))
        assert line.index("estimate") < line.index("MCM") < line.index("Vanmarcke")
        for model, (p, label) in r["first_passage"].items():
            assert label == safety.kind(p, r["estimate"], r["estimate_se"])
            assert f"{model.capitalize()} {p:.3f} ({label})" in line


def test_what_an_approximation_is_against_the_estimate():
    assert safety.kind(0.50, 0.40, 0.01) == "approximation, conservative"
    assert safety.kind(0.30, 0.40, 0.01) == "approximation, not conservative"
    assert safety.kind(0.41, 0.40, 0.01) == "approximation, agrees here"
    assert safety.kind(0.405, 0.40, 0.001) == "approximation, agrees here"  # 0.01 floor
    assert safety.kind(0.5, None, None) == "approximation"
    assert safety.share_error(0.5, 100) == pytest.approx(0.05)
    assert safety.share_error(0.0, 100) > 0  # never claims no error


def test_gaussian_sampling_of_a_single_harmonic():
    """X = xi cos(wt) + eta sin(wt) over a full period has max = the Rayleigh
    amplitude: P(max > b) = exp(-b^2 / 2) exactly."""
    t = np.linspace(0.0, 1.0, 2001)
    B = np.vstack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)])
    crit = safety.Criterion("x", 1.5, "-", "", (safety.Barrier("x", 1.5, None),))
    p, se = safety.p_exceed_gauss({"x": (np.zeros_like(t), B)}, crit, draws=20000)
    assert abs(p - np.exp(-1.5**2 / 2)) < 3 * se


def test_gaussian_sampling_does_not_depend_on_the_blas_threads():
    """The run's statistics sample the criteria with as many BLAS threads
    as it had workers (master.results.ResultsFile.finalize): the summed
    products differ by round-off only, so at most a draw on the barrier
    itself may change side."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 2.0, 1500)
    w = rng.uniform(5.0, 60.0, 300)
    amp = rng.uniform(0.02, 0.1, 300)[:, None]
    B = np.empty((600, len(t)))
    B[0::2], B[1::2] = amp * np.cos(np.outer(w, t)), amp * np.sin(np.outer(w, t))
    crit = safety.Criterion("x", 3.2, "-", "", (safety.Barrier("x", 3.2, -3.2),))
    p = []
    for threads in (1, 2):
        with threadpool_limits(threads):
            p.append(safety.p_exceed_gauss({"x": (np.zeros_like(t), B)}, crit, draws=4000)[0])
    assert 0.05 < p[0] < 0.95 and abs(p[1] - p[0]) <= 2 / 4000, p


def test_crossing_rates_closed_form():
    """Rice's rate nu0 exp(-r^2 / 2) for Poisson; Vanmarcke's factor
    (1 - exp(-sqrt(2 pi) q^1.2 r)) / (1 - exp(-r^2 / 2)) tends to 1 for a
    broad band (q = 1) at a high barrier and is small for a narrow band."""
    r, nu0 = np.array([3.0]), np.array([2.0])
    assert safety.hazard(r, None, nu0, np.array([1.0]), "poisson")[0] == \
        pytest.approx(2.0 * np.exp(-4.5))
    two = safety.hazard(r, r, nu0, np.array([1.0]), "poisson")[0]
    assert two == pytest.approx(4.0 * np.exp(-4.5))
    broad = safety.hazard(np.array([6.0]), None, nu0, np.array([1.0]), "vanmarcke")[0]
    assert broad == pytest.approx(2.0 * np.exp(-18.0), rel=1e-6)
    narrow = safety.hazard(r, None, nu0, np.array([0.01]), "vanmarcke")[0]
    factor = (1 - np.exp(-np.sqrt(2 * np.pi) * 0.01**1.2 * 3.0)) / (1 - np.exp(-4.5))
    assert narrow == pytest.approx(2.0 * np.exp(-4.5) * factor) and factor < 0.05


def test_first_passage_of_a_stationary_process_matches_poisson():
    """A stationary broad-band process over T with a high barrier:
    P = 1 - Phi(r) exp(-nu0 T exp(-r^2 / 2))."""
    t = np.linspace(0.0, 10.0, 201)
    w = np.array([10.0, 20.0, 30.0])
    c = np.repeat(np.array([[1.0], [1.0], [1.0]]), len(t), axis=1) / 3.0
    b = safety.Barrier("x", 3.5, None)
    p = safety.first_passage(t, np.zeros_like(t), w, c, b, "poisson")
    nu0 = np.sqrt((w**2).mean()) / (2 * np.pi)
    from scipy.special import ndtr
    assert p == pytest.approx(1 - ndtr(3.5) * np.exp(-nu0 * 10.0 * np.exp(-3.5**2 / 2)))


@pytest.mark.slow
def test_validity_flags(pem_mcm):
    """The case's own Eq. 30 maximum of the wheel-load decrement passes 1:
    the file, the summary and the report say the wheel would lift."""
    from railquake.master.summary import validity_lines

    with h5py.File(pem_mcm, "r") as f:
        top = f["channels/motor_wheel_load_decrement"].attrs["max_estimate"]
        notes = [str(n) for n in f.attrs["validity"]]
        assert (top >= 1.0) == (not f.attrs["valid"])
        assert top >= 1.0 and any("wheel lift" in n for n in notes)
    assert "NOT VALID" in validity_lines(pem_mcm)[0]


def test_time_step_flags():
    from railquake.models import validity
    from railquake.models.parameters import defaults

    p = defaults()
    assert validity.resolution(p, "monolithic") == []  # 83 Hz at 1 ms: 12 steps
    p["train"]["speed_kmh"] = 500.0  # 139 Hz: 7.2 steps per period
    assert "solver.dt" in validity.resolution(p, "monolithic")[0]
    p = defaults()
    p["cosim"]["step"] = 0.01
    notes = validity.resolution(p, "cosim")
    assert notes and all("cosim.step" in n for n in notes)
    assert validity.unloading({"motor_wheel_load_decrement": {"max_estimate": 0.99}}) == []
    assert validity.unloading({"motor_wheel_load_decrement": {"mcm_max": 1.02}})
