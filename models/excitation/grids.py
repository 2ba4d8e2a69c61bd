"""Frequency grids of the six processes and their one-sided PSDs (the PSD
convention is stated in the package docstring)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import irregularity, seismic
from ..parameters import TRACK_SOURCES as TRACK
from ..parameters import GROUND_SOURCES as GROUND


@dataclass
class Grid:
    """Frequencies of one source: k (rad/m for track, rad/s for ground), bin
    widths dk, one-sided PSD values S(k), and the time frequency w (rad/s)."""

    source: str
    k: np.ndarray
    dk: np.ndarray
    S: np.ndarray
    w: np.ndarray

    @property
    def variance(self) -> np.ndarray:
        return self.S * self.dk


def _bins(lo: float, hi: float, n: int, spacing: str):
    if spacing == "log":
        edges = np.geomspace(lo, hi, n + 1)
        centres = np.sqrt(edges[1:] * edges[:-1])
    else:
        edges = np.linspace(lo, hi, n + 1)
        centres = 0.5 * (edges[1:] + edges[:-1])
    return centres, np.diff(edges)


BACKGROUND = 0.5  # share of the adaptive seismic bins not given to the resonances
EVEN = 0.5  # share of that background spread evenly (the rest follows the ground PSD)
TABLE = 20001  # points of the tabulated bin distribution, evenly over the band
TABLE_RES = 2001  # and in the angle of each resonance (resolves any half-width)


def seismic_bins(source: str, p: dict):
    """Centres and widths (rad/s) of the ``pem.n_seismic`` bins of a ground
    source over 0 .. f_max: evenly spaced (``pem.seismic_grid = "linear"``)
    or adaptive."""
    sm, pem = p["seismic"], p["pem"]
    hi = 2 * np.pi * sm["f_max"]
    if pem["seismic_grid"] == "linear":
        return _bins(0.0, hi, pem["n_seismic"], "linear")
    return adaptive_bins(_resonances(p, GROUND.index(source)), hi, pem["n_seismic"],
                         lambda w: seismic.shape(w, sm))


def adaptive_bins(resonances, hi: float, n: int, ground, background: float = BACKGROUND,
                  even: float = EVEN):
    """n bins over 0 .. hi (rad/s) placed by the resonances (f Hz, zeta) and
    the ground spectrum ``ground(w)`` (any scale).

    The bins are equal shares of the density

        rho(w) = (1 - background) / N sum_r S(w) D_r(w) / |S D_r|
                 + background ((1 - even) S(w) / |S| + even / hi),

    |.| the integral over the band, S the ground PSD and D_r(w) = 1 / ((1 -
    x^2)^2 + (2 zeta_r x)^2), x = w / w_r: S D_r is the shape of the
    variance density of mode r's response to the ground (the base-excited
    oscillator, half-power width 2 zeta_r w_r), so every resonance gets an
    equal share of half the bins, placed where its response is.  The other
    half is the background: one half of it follows the ground spectrum
    (the quasi-static response and what the modal list misses inside the
    ground's band), the other half is even (responses whose gain grows with
    frequency: the relative frame, the upper end of the band where S is
    small).  In the stretched variable u = F(w) (F the distribution of rho)
    the bins are even; bin j has its centre at u = (j + 1/2) / n and the
    width 1 / (n rho(w_j)) there, so sum_j S(w_j) |H(w_j)|^2 width_j is the
    midpoint rule in u, exact for an integrand proportional to rho (the
    linear grid is the case rho = 1 / hi).  Widths are the weights of the
    bins' variances S width, as on the linear grid.  Without resonances:
    the linear grid."""
    res = [(2 * np.pi * f, max(z, 1e-4)) for f, z in resonances]
    if not res or n < 2:
        return _bins(0.0, hi, n, "linear")
    w = _table(res, hi)
    S = ground(w)
    rho = (background * (even * _unit(np.ones_like(w), w) + (1 - even) * _unit(S, w))
           + (1 - background) / len(res) * sum(_unit(S * _oscillator(w, wr, z), w)
                                                for wr, z in res))
    cdf = _trapezoid(rho, w)
    k = np.interp((np.arange(n) + 0.5) / n * cdf[-1], cdf, w)
    return k, cdf[-1] / (n * np.interp(k, w, rho))


def _oscillator(w, wr: float, zeta: float):
    """D_r of adaptive_bins: |H|^2 of a base-excited oscillator's relative
    displacement, times wr^4."""
    x = w / wr
    return 1.0 / ((1 - x**2) ** 2 + (2 * zeta * x) ** 2)


def _table(res, hi: float):
    """Points over 0 .. hi: even, plus even in the angle arctan((w - w_r) /
    b_r) of every resonance (b_r its half-power half-width), so the table
    resolves a resonance however narrow."""
    pts = [np.linspace(0.0, hi, TABLE)]
    for wr, z in res:
        b = z * wr
        theta = np.linspace(np.arctan(-wr / b), np.arctan((hi - wr) / b), TABLE_RES)
        pts.append(wr + b * np.tan(theta))
    return np.unique(np.clip(np.concatenate(pts), 0.0, hi))


def _unit(q, w):
    """q scaled to integrate to 1 over the table w."""
    return q / _trapezoid(q, w)[-1]


def _trapezoid(y, x):
    """Cumulative trapezoid integral of y over x, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])


_RESONANCES: dict = {}


def _resonances(p: dict, component: int, cars: bool = True) -> list:
    """models.modes.seismic_resonances of the scenario's system (``cars``:
    with the cars' modes, else the structure's only), computed once per
    process and scenario (building the system costs seconds; the modal
    model comes from its disk cache)."""
    import json

    from ..modes import seismic_resonances
    from ..system import System

    key = json.dumps({k: v for k, v in p.items() if k not in ("pem", "mcm", "run", "cosim")},
                     sort_keys=True, default=str)
    if key not in _RESONANCES:
        system = System(p)
        _RESONANCES[key] = {c: [seismic_resonances(system, i, cars=c) for i in (0, 1)]
                            for c in (True, False)}
    return _RESONANCES[key][cars][component]


def structure_resonances(p: dict) -> list:
    """(f Hz, zeta) of the structure modes lateral or vertical ground motion
    excites (models.modes.seismic_resonances without the cars)."""
    return sorted(set(_resonances(p, 0, cars=False) + _resonances(p, 1, cars=False)))


def source_psd(source: str, k, p: dict) -> np.ndarray:
    if source in TRACK:
        return irregularity.psd(source, k, p["irregularity"]["grade"])
    return seismic.psd(source[-1], k, p["seismic"])


def enabled_sources(p: dict) -> tuple:
    on = [s for s in p["pem"]["sources"]
          if (s in TRACK and p["irregularity"]["enabled"])
          or (s in GROUND and p["seismic"]["enabled"])]
    return tuple(on)


def grids(p: dict, speed: float) -> dict:
    """Independent-source grids: track in Omega (log or linear), ground in w."""
    ir, pem = p["irregularity"], p["pem"]
    out = {}
    for s in enabled_sources(p):
        if s in TRACK:
            k, dk = _bins(2 * np.pi * ir["wavenumber_min"], 2 * np.pi * ir["wavenumber_max"],
                          pem["n_irregularity"], pem["grid"])
            out[s] = Grid(s, k, dk, source_psd(s, k, p), k * speed)
        else:
            k, dk = seismic_bins(s, p)
            out[s] = Grid(s, k, dk, source_psd(s, k, p), k)
    return out


def common_time_grid(p: dict, speed: float) -> tuple:
    """The paper's combined form (Eq. 28): one time-frequency grid shared by all
    sources; each source is zero outside its own frequency range."""
    ir, sm, pem = p["irregularity"], p["seismic"], p["pem"]
    lo = 2 * np.pi * ir["wavenumber_min"] * speed if ir["enabled"] else 0.0
    hi = max(2 * np.pi * ir["wavenumber_max"] * speed if ir["enabled"] else 0.0,
             2 * np.pi * sm["f_max"] if sm["enabled"] else 0.0)
    w, dw = _bins(lo, hi, pem["n_irregularity"], "linear")
    return w, dw
