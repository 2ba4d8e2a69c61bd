"""The adaptive irregularity grid (pem.grid = "adaptive", issue 24) and the
grid-error estimate of the validity note (models.validity.grid_error).

* Against closed forms: the variance of resonant responses to the German
  track spectrum (the gain of a response growing as w^2 below its
  resonance, and of the oscillator's absolute motion), integral of
  S(Omega) |H(v Omega)|^2 by scipy.integrate.quad, for the resonances the
  quick scenario's record lists at 300 km/h: 96 adaptive bins (the
  default) within 1 % for every resonance, where 96 log bins miss the
  bridge's narrow modes by more; the irregularity's own variance within
  0.5 %.
* The estimate of a sum's error (models.validity.grid_error) against the
  true error on a ripple like the bridge's response to a train's axles.
  The quick scenario's channels against a converged run:
  bench/irregularity_grid_study.py, docs/verification.md.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy import integrate

import railquake.models.excitation  # noqa: F401
from railquake.models import irregularity, validity

G = sys.modules["railquake.models.excitation.grids"]
SPEED = 300 / 3.6
LO, HI = 2 * np.pi * 0.004, 2 * np.pi * 1.0
# (Hz, zeta) of the quick scenario's resonance record (models.resonances):
# the bridge's modes, some of the cars' modes and the wheelset on the track
MODES = [(0.38, 0.165), (0.75, 0.347), (1.05, 0.312), (3.09, 0.067), (5.18, 0.039),
         (5.47, 0.048), (10.08, 0.159), (10.54, 0.030), (14.06, 0.028), (30.93, 0.059),
         (46.73, 0.124)]


def _h2(om, om_r, z, kind):
    x = om / om_r
    den = (1 - x**2) ** 2 + (2 * z * x) ** 2
    return (1 + (2 * z * x) ** 2) / den if kind == "absolute" else x**4 / den


def _errors(k, dk, modes, source="vertical"):
    S = lambda o: irregularity.psd(source, o)  # noqa: E731
    out = []
    for f, z in modes:
        om_r = 2 * np.pi * f / SPEED
        for kind in ("absolute", "growing"):
            fn = lambda o: S(o) * _h2(o, om_r, z, kind)  # noqa: E731
            exact, _ = integrate.quad(fn, LO, HI, points=[om_r], limit=500)
            out.append((fn(k) * dk).sum() / exact - 1)
    return np.abs(out).reshape(len(modes), 2)


def _peaks(modes):
    return [(2 * np.pi * f / SPEED, z) for f, z in modes]


@pytest.mark.parametrize("source", ["vertical", "alignment"])
def test_adaptive_track_bins_integrate_every_resonance(source):
    """96 bins (the default): within 1 % for every resonance and gain; the
    log grid of 96 misses the narrow ones by more."""
    S = lambda o: irregularity.psd(source, o)  # noqa: E731
    band = (2 * np.pi * 46.73 / SPEED, 0.3)
    k, dk = G.track_adaptive_bins(_peaks(MODES), band, LO, HI, 96, S)
    e = _errors(k, dk, MODES, source)
    print("adaptive 96, % per mode (absolute, growing):", np.round(100 * e, 2).tolist())
    assert e.max() < 0.01
    total, _ = integrate.quad(S, LO, HI, limit=500)
    assert (S(k) * dk).sum() == pytest.approx(total, rel=0.005)
    assert np.all(np.diff(k) > 0) and np.all(dk > 0) and LO < k[0] and k[-1] < HI
    assert dk.sum() == pytest.approx(HI - LO, rel=0.01)
    kl, dkl = G._bins(LO, HI, 96, "log")
    assert _errors(kl, dkl, MODES, source).max() > 0.02  # what the log grid misses
    # the band gets its share: 40 % of the bins within a factor 2 of 46.7 Hz
    near = (k > band[0] / 2) & (k < 2 * band[0])
    assert near.sum() >= 0.4 * 96


def test_track_resonances_are_the_record_mapped_by_the_speed():
    """Omega_r = 2 pi f / v, inside the band only."""
    rec = {"seismic": {"structure": [[[3.0, 0.05]], [[5.5, 0.04]]]},
           "cars": {"trailer": [[0.8, 0.3], [6.0, 1.4], [200.0, 0.1]]},
           "wheel_on_track": [46.0, 0.12]}
    p = {"irregularity": {"wavenumber_min": 0.004, "wavenumber_max": 1.0}}
    got = G.track_resonances(p, SPEED, rec)
    want = [(2 * np.pi * f / SPEED, z) for f, z in [(0.8, 0.3), (3.0, 0.05), (5.5, 0.04),
                                                   (46.0, 0.12)]]
    np.testing.assert_allclose(got, want)


def test_grid_error_is_zero_for_a_linear_integrand():
    u = (np.arange(16) + 0.5) / 16
    assert validity.grid_error(3.0 + 2.0 * u) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("a", [0.5, 1.0, 3.0, -4.0, 10.0])
def test_grid_error_falls_as_the_rules_error_on_a_resolved_integrand(a):
    """Where the midpoint rule's error falls as h^2 (exp(a s) on 0..1, its
    slope different at the two ends) the estimate |D| / 6 falls with it
    (its ratio to the true error changes by less than 20 % from 32 to 128
    bins) and is of its size (0.1 to 2 times it; not exact: the two rules
    of every other bin are offset by half their spacing, not midpoint rules
    of twice the spacing, models.validity)."""
    exact = (np.exp(a) - 1) / a
    ratios = []
    for n in (32, 64, 128):
        c = np.exp(a * (np.arange(n) + 0.5) / n) / n
        ratios.append(validity.grid_error(c) / abs(c.sum() - exact))
    print(a, np.round(ratios, 3))
    assert all(0.1 < r < 2.0 for r in ratios)
    assert max(ratios) / min(ratios) < 1.2


def test_grid_error_estimate_against_the_true_error():
    """The failure mode the estimate is for: the bridge's response to the
    wheel-rail forces of a train, ripple of the axles' interference
    |sum_a exp(i Omega x_a)|^2 (two cars' axles) on the broad band of the
    wheelset on the track, times the vertical spectrum.  On log grids of 16
    to 400 bins (reference: 400 001 log points) every grid more than 2 %
    off gets an estimate above the 2 % tolerance, and the converged ones
    (error below 0.1 %: 300 and 400 bins) one below it."""
    x = np.array([0.0, 2.5, 17.5, 20.0, 24.9, 27.4, 42.4, 44.9])
    om_r = 2 * np.pi * 46.7 / SPEED

    def fn(o):
        ripple = np.abs(np.exp(1j * np.multiply.outer(o, x)).sum(-1)) ** 2
        return irregularity.psd("vertical", o) * _h2(o, om_r, 0.3, "growing") * ripple

    t = np.geomspace(LO, HI, 400001)
    exact = np.trapezoid(fn(t), t)
    seen = {"off": 0, "converged": 0}
    for n in (16, 24, 32, 48, 64, 96, 128, 200, 300, 400):
        k, dk = G._bins(LO, HI, n, "log")
        c = fn(k) * dk
        true, est = abs(c.sum() / exact - 1), validity.grid_error(c) / c.sum()
        print(n, f"true {100 * true:.2f} %, estimated {100 * est:.2f} %")
        if true > 0.02:
            assert est > validity.GRID_TOLERANCE, (n, true, est)
            seen["off"] += 1
        if true < 0.001:
            assert est < validity.GRID_TOLERANCE, (n, true, est)
            seen["converged"] += 1
    assert seen["off"] >= 6 and seen["converged"] >= 2


def test_the_note_names_the_channel_and_the_size():
    p = {"pem": {"n_irregularity": 16, "grid": "log"}}
    stats = {"a": {"grid_error": 0.015}, "girder_mid_vertical_acc":
             {"grid_error": 0.21, "grid_error_source": "vertical"},
             "b": {"grid_error": 0.03, "grid_error_source": "alignment"}}
    notes = validity.irregularity_grid(p, stats)
    assert len(notes) == 1
    assert "girder_mid_vertical_acc by about 21 % (vertical bins)" in notes[0]
    assert "b by about 3 % (alignment bins)" in notes[0] and " a " not in notes[0]
    stats.update({c: {"grid_error": 0.05, "grid_error_source": "gauge"} for c in "cdef"})
    assert "and 3 more channels above 2 %" in validity.irregularity_grid(p, stats)[0]
    assert validity.irregularity_grid(p, {"a": {"grid_error": 0.019}}) == []


def test_the_measured_alternatives_place_valid_bins():
    """The rules bench/irregularity_grid_study.py compares (A19): Gauss-
    Legendre panels in the stretched variable integrate every resonance and
    the irregularity's variance like the midpoint rule (within 1 % at 96
    bins: both rules are exact where the integrand has the density's shape);
    the clipped band is even in Omega where its shape is above the clip."""
    S = lambda o: irregularity.psd("vertical", o)  # noqa: E731
    band = (2 * np.pi * 46.73 / SPEED, 0.3)
    total, _ = integrate.quad(S, LO, HI, limit=500)
    k, dk = G.track_adaptive_bins(_peaks(MODES), band, LO, HI, 96, S, rule="gauss4")
    assert np.all(np.diff(k) > 0) and LO < k[0] and k[-1] < HI
    assert (S(k) * dk).sum() == pytest.approx(total, rel=0.005)
    assert _errors(k, dk, MODES).max() < 0.01
    with pytest.raises(ValueError, match="panels"):
        G.track_adaptive_bins(_peaks(MODES), band, LO, HI, 30, S, rule="gauss4")
    k, dk = G.track_adaptive_bins([], band, LO, HI, 64, S, background=0.0, band_share=1.0,
                                  band_clip=0.1)
    e = S(k) * (k / band[0]) ** 4 * G._oscillator(k, *band)
    flat = e > 0.2 * e.max()
    assert flat.sum() > 10 and np.ptp(dk[flat]) < 0.02 * dk[flat].mean()


def test_grids_are_made_once_per_parameters_speed_and_options(monkeypatch):
    """grids() is made once per parameters, speed and the module's options
    in a process (the plan and every batch's excitation unit ask), read-only,
    equal to the grids made anew; other parameters, another speed or
    another option are grids of their own."""
    from railquake.master.scenario import load

    p = load("scenarios/quick.toml").params
    p["pem"]["grid"], p["seismic"]["enabled"] = "log", False
    made = []
    monkeypatch.setattr(G, "_GRIDS", {})
    monkeypatch.setattr(G, "_grids", lambda q, v, f=G._grids: made.append(v) or f(q, v))
    a = G.grids(p, SPEED)
    b = G.grids(p, SPEED)
    assert len(made) == 1 and a is not b and a.keys() == b.keys()
    fresh = G._grids(p, SPEED)
    for s in a:
        assert a[s].k is b[s].k and np.array_equal(a[s].k, fresh[s].k)
        assert np.array_equal(a[s].S, fresh[s].S) and np.array_equal(a[s].dk, fresh[s].dk)
        with pytest.raises(ValueError, match="read-only"):
            a[s].dk[0] = 1.0
    G.grids(p, 0.5 * SPEED)
    p["pem"]["n_irregularity"] += 1
    G.grids(p, SPEED)
    monkeypatch.setattr(G, "TRACK_RULE", "gauss4")
    G.grids(p, SPEED)
    assert len(made) == 4 + 1  # (and the fresh one above)
