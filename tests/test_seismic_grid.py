"""The adaptive seismic grid (pem.seismic_grid = "adaptive", issue 12).

* Against closed forms: the variance of a base-excited oscillator's
  absolute and relative acceleration under the Clough-Penzien spectrum,
  integral of |H|^2 S by scipy.integrate.quad, for the resonances the quick
  case's modal model lists (lateral and vertical ground motion): 32
  adaptive bins within 3 % for every mode and frame, 48 within 2 %, where 32
  linear bins are off by more than 10 % (100 % at the 3.09 Hz lateral mode).
* Against the converged linear grid on a small bridge (2 spans, one car,
  ground motion only, monolithic): the peak PEM SD of every report channel
  with 32 and with 48 adaptive bins within the issue's 2 % of 200 linear
  ones (the quick scenario's figures, by bench/seismic_grid_study.py, are
  in docs/verification.md).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

import railquake.models.excitation as ex
from railquake.models import seismic
from railquake.models.parameters import defaults

G = sys.modules["railquake.models.excitation.grids"]
# (Hz, zeta) of models.modes.seismic_resonances for the quick scenario
LATERAL = [(0.38, 0.165), (0.42, 0.121), (0.91, 0.329), (1.05, 0.312), (3.09, 0.067),
           (5.18, 0.039), (10.08, 0.159), (10.54, 0.030), (14.06, 0.028), (15.41, 0.187)]
VERTICAL = [(0.75, 0.347), (0.84, 0.231), (5.47, 0.048), (5.53, 0.047), (30.93, 0.059)]


def _h2(w, wn, z, frame):
    r = w / wn
    den = (1 - r**2) ** 2 + (2 * z * r) ** 2
    return (1 + (2 * z * r) ** 2) / den if frame == "absolute" else r**4 / den


_EXACT: dict = {}  # the quad references, once per (mode, frame, spectrum) in a process


def _exact(fn, wn, f, z, frame, s) -> float:
    """int_0^{2 pi f_max} |H|^2 S by adaptive quadrature, the pole a break
    point.  The same reference serves every grid a test compares with it
    (32 and 48 adaptive bins, 32 linear): computed once, not once per grid."""
    key = (f, z, frame, repr(sorted(s.items())))
    if key not in _EXACT:
        _EXACT[key] = integrate.quad(fn, 0, 2 * np.pi * s["f_max"], points=[wn], limit=500)[0]
    return _EXACT[key]


def _errors(k, dk, s, modes):
    out = []
    for f, z in modes:
        wn = 2 * np.pi * f
        for frame in ("absolute", "relative"):
            fn = lambda w: seismic.psd("y", w, s) * _h2(w, wn, z, frame)  # noqa: E731
            out.append((fn(k) * dk).sum() / _exact(fn, wn, f, z, frame, s) - 1)
    return np.abs(out).reshape(len(modes), 2)  # (mode, absolute / relative)


@pytest.mark.parametrize("modes", [LATERAL, VERTICAL], ids=["lateral", "vertical"])
def test_adaptive_bins_integrate_every_resonance(modes):
    s = defaults()["seismic"]
    hi = 2 * np.pi * s["f_max"]
    ground = lambda w: seismic.shape(w, s)  # noqa: E731
    total, _ = integrate.quad(lambda w: seismic.psd("y", w, s), 0, hi, limit=500)
    for n, tol in ((32, 0.03), (48, 0.02)):
        k, dk = G.adaptive_bins(modes, hi, n, ground)
        e = _errors(k, dk, s, modes)
        print(f"adaptive {n}, % per mode (absolute, relative):", np.round(100 * e, 2).tolist())
        # measured: 32 bins 2.84 % (the 0.38 Hz car sway, absolute), 48 bins 1.64 %
        assert e.max() < tol
        # the ground's own variance: measured 0.07 %
        assert (seismic.psd("y", k, s) * dk).sum() == pytest.approx(total, rel=0.002)
        assert np.all(np.diff(k) > 0) and np.all(dk > 0) and k[-1] < hi
    kl, dkl = G._bins(0.0, hi, 32, "linear")
    assert _errors(kl, dkl, s, modes).max() > 0.10  # what the linear grid misses


def test_adaptive_bins_resolve_a_resonance_however_narrow():
    """A 1e-3-damped mode: the table follows its angle, so the bins still
    integrate its response (the quad reference with the pole as a break point)."""
    s = defaults()["seismic"]
    hi = 2 * np.pi * s["f_max"]
    modes = [(4.0, 1e-3)]
    k, dk = G.adaptive_bins(modes, hi, 32, lambda w: seismic.shape(w, s))
    assert _errors(k, dk, s, modes).max() < 0.01  # measured 0.17 %
    kl, dkl = G._bins(0.0, hi, 32, "linear")
    assert _errors(kl, dkl, s, modes).max() > 0.5  # the linear grid misses it (99 %)


def test_linear_grid_is_the_default_and_adaptive_needs_no_option_elsewhere():
    p = defaults()
    assert p["pem"]["seismic_grid"] == "linear"
    p["pem"]["sources"] = ("seismic_y", "seismic_z")  # the track's adaptive default reads
    # the paper case's resonance record (a build of its modal reduction on a fresh machine)
    g = ex.grids(p, 300 / 3.6)["seismic_y"]
    assert np.allclose(np.diff(g.k), g.dk[0]) and g.k[0] == pytest.approx(g.dk[0] / 2)


@pytest.fixture(scope="module")
def small():
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_seismic import params

    from railquake.models.system import System

    p = params()
    p["train"]["speed_kmh"] = 300.0
    p["pem"]["sources"] = ("seismic_y", "seismic_z")
    return p, System(p)


def _peak_sd(p, system):
    from railquake.models.monolithic import Monolithic

    speed = system.axles.speed
    plan, _ = ex.pem_plan(p, speed)
    res = Monolithic(system).run(ex.pem_excitation(plan, p, speed), np.zeros(len(plan)),
                                 out_every=5, extremes=False)
    return dict(zip(res.names, np.sqrt((res.values ** 2).sum(axis=2)).max(axis=1)))


def _grid(p, kind, n):
    return {**p, "pem": {**p["pem"], "n_seismic": n, "seismic_grid": kind}}


def test_adaptive_32_and_48_against_linear_200_on_a_small_bridge(small):
    p, system = small
    ref = _peak_sd(_grid(p, "linear", 200), system)
    worst = {}
    for n in (32, 48):
        ada = _peak_sd(_grid(p, "adaptive", n), system)
        err = {c: abs(ada[c] / ref[c] - 1) for c in ref if ref[c] > 1e-9}
        worst[n] = max(err.items(), key=lambda item: item[1])
        print(f"adaptive {n} vs linear 200:", {c: f"{100 * e:.2f}%" for c, e in err.items()})
    # issue 12: within 2 % (measured 1.4 % and 0.8 %, docs/verification.md)
    assert all(e < 0.02 for _, e in worst.values()), worst
    lin = _peak_sd(_grid(p, "linear", 32), system)
    assert max(abs(lin[c] / ref[c] - 1) for c in ref if ref[c] > 1e-9) > 0.10  # it can fail


def test_validity_flags_a_linear_grid_coarser_than_a_structure_mode():
    """models.validity.seismic_grid on the quick scenario, whose narrowest
    structure mode the ground excites is 5.18 Hz with zeta 0.0386 (0.3996 Hz
    half-power bandwidth): 100 bins of 0.4 Hz are flagged, 101 are not, the
    adaptive grid is not checked; the paper's combined form is checked on its
    common grid.  The 9 % of the note: a Lorentzian of
    half-width b summed over bins of width 2 b, its centre between two bins
    (Poisson summation: pi sinh(a) / (cosh(a) - cos(c)), a = 2 pi b / width)."""
    from railquake.master.scenario import load
    from railquake.models import validity

    p = load(Path(__file__).resolve().parent.parent / "scenarios" / "quick.toml").params
    for n, kind, flagged in ((16, "linear", True), (100, "linear", True),
                             (101, "linear", False), (16, "adaptive", False)):
        p["pem"].update(n_seismic=n, seismic_grid=kind)
        notes = validity.seismic_grid(p)
        assert bool(notes) == flagged, (n, kind, notes)
        assert not notes or ("pem.n_seismic >= 101" in notes[0] and "5.18 Hz" in notes[0])
    # the combined form's common grid: 16 bins over 0.33-83.3 Hz
    p["pem"].update(combine="paper", n_irregularity=16)
    notes = validity.seismic_grid(p)
    assert notes and "pem.n_irregularity = 16 gives 5.188 Hz bins" in notes[0]
    assert 'pem.combine = "independent"' in notes[0]
    b = 1.0
    j = np.arange(-200000, 200000)
    for offset, sign in ((0.0, 1), (0.5, -1)):  # a bin on the centre / the centre between two
        total = (2 * b / ((2 * b * (j + offset)) ** 2 + b**2)).sum()
        assert total / np.pi - 1 == pytest.approx(sign * (0.090 if sign > 0 else 0.083), abs=5e-4)
