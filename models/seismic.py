"""Clough-Penzien ground acceleration PSD and the uniform modulation g(t).

One-sided PSD over circular frequency w (rad/s), m^2/s^3::

    S(w) = S0 (wg^4 + 4 zg^2 wg^2 w^2) / ((wg^2 - w^2)^2 + 4 zg^2 wg^2 w^2)
              * w^4 / ((wf^2 - w^2)^2 + 4 zf^2 wf^2 w^2)

S0 is set so that ``peak_factor * sigma = DBGA * g`` with sigma^2 the
integral of S over 0 < w < infinity (docs/assumptions.md, A16); the vertical
component has the same shape scaled by ``vertical_ratio**2``.

Modulation (Jennings type): (t/t_b)^2 before t_b, 1 up to t_c, then
exp(-decay (t - t_c)) up to t_d, and 0 after the end of the earthquake t_d.
"""
from __future__ import annotations

import numpy as np
from scipy import integrate

from .parameters import G


def shape(w, s: dict) -> np.ndarray:
    """Clough-Penzien filter |H|^2 (S0 = 1)."""
    w2 = np.asarray(w, dtype=float) ** 2
    wg2, zg, wf2, zf = s["omega_g"] ** 2, s["zeta_g"], s["omega_f"] ** 2, s["zeta_f"]
    kt = (wg2**2 + 4 * zg**2 * wg2 * w2) / ((wg2 - w2) ** 2 + 4 * zg**2 * wg2 * w2)
    hp = w2**2 / ((wf2 - w2) ** 2 + 4 * zf**2 * wf2 * w2)
    return kt * hp


def intensity(s: dict) -> float:
    """S0 (m^2/s^3) of the lateral component from the design acceleration."""
    area, _ = integrate.quad(lambda w: shape(w, s), 0.0, np.inf, limit=400)
    sigma = s["dbga"] * G / s["peak_factor"]
    return sigma**2 / area


def psd(component: str, w, s: dict) -> np.ndarray:
    """One-sided PSD of the lateral ('y') or vertical ('z') ground acceleration."""
    scale = 1.0 if component == "y" else s["vertical_ratio"] ** 2
    return scale * intensity(s) * shape(w, s)


def modulation(t, s: dict) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    tb, tc, td = s["t_b"], s["t_c"], s["t_d"]
    g = np.where(t < tb, (np.clip(t, 0, None) / tb) ** 2 if tb > 0 else 1.0, 1.0)
    g = np.where(t > tc, np.exp(-s["decay"] * (t - tc)), g)
    return np.where((t < 0) | (t > td), 0.0, g)


def modulation_rate(t, s: dict) -> np.ndarray:
    """dg/dt (for the rate of the ground acceleration)."""
    t = np.asarray(t, dtype=float)
    tb, tc, td = s["t_b"], s["t_c"], s["t_d"]
    r = np.where(t < tb, 2 * np.clip(t, 0, None) / tb**2 if tb > 0 else 0.0, 0.0)
    r = np.where(t > tc, -s["decay"] * np.exp(-s["decay"] * (t - tc)), r)
    return np.where((t < 0) | (t > td), 0.0, r)


def delays(p: dict) -> np.ndarray | None:
    """Arrival time of the ground motion at every support (abutment 0, the
    piers, the last abutment), s, relative to support 0: tau_k = x_k / c with
    x_k = k * span (wave passage along the bridge, docs/assumptions.md A26);
    None under uniform ground motion (seismic.apparent_velocity = inf)."""
    c = p["seismic"]["apparent_velocity"]
    if not np.isfinite(c):
        return None
    br = p["bridge"]
    return np.arange(br["n_spans"] + 1) * br["span"] / c


def n_supports(p: dict) -> int | None:
    """Number of independently moving supports (None: uniform ground motion)."""
    tau = delays(p)
    return None if tau is None else len(tau)
