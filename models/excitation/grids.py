"""Frequency grids of the six processes and their one-sided PSDs (the PSD
convention is stated in the package docstring)."""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .. import irregularity, resonances, seismic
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
    return adaptive_bins(resonances.seismic(p, GROUND.index(source)), hi, pem["n_seismic"],
                         lambda w: seismic.shape(w, sm))


def adaptive_bins(peaks, hi: float, n: int, ground, background: float = BACKGROUND,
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
    res = [(2 * np.pi * f, max(z, 1e-4)) for f, z in peaks]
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


def _table(res, hi: float, lo: float = 0.0, log: bool = False):
    """Points over lo .. hi: even (in log w if ``log``), plus even in the
    angle arctan((w - w_r) / b_r) of every resonance (b_r its half-power
    half-width), so the table resolves a resonance however narrow."""
    pts = [np.geomspace(lo, hi, TABLE) if log else np.linspace(lo, hi, TABLE)]
    for wr, z in res:
        b = z * wr
        theta = np.linspace(np.arctan((lo - wr) / b), np.arctan((hi - wr) / b), TABLE_RES)
        pts.append(wr + b * np.tan(theta))
    return np.unique(np.clip(np.concatenate(pts), lo, hi))


def _unit(q, w):
    """q scaled to integrate to 1 over the table w."""
    return q / _trapezoid(q, w)[-1]


def _trapezoid(y, x):
    """Cumulative trapezoid integral of y over x, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])


TRACK_BACKGROUND = 0.4  # share of the adaptive track bins spread evenly in log Omega
TRACK_BAND = 0.4  # share given to the band of the wheelset on the track
BAND_ZETA = 0.3  # least damping ratio of that band's shape (its width)
# the alternatives bench/irregularity_grid_study.py measures (--rule, --band-clip),
# read when the bins are placed; not scenario keys (docs/assumptions.md A19)
TRACK_RULE = "midpoint"  # or "gauss<p>": Gauss-Legendre panels of p nodes
TRACK_BAND_CLIP = None  # or c: the band even in Omega where its shape is above c of its peak


def track_bins(source: str, p: dict, speed: float):
    """Centres and widths (rad/m) of the ``pem.n_irregularity`` bins of a
    track source over 2 pi wavenumber_min .. 2 pi wavenumber_max: log or
    linear spacing (``pem.grid``), or adaptive (track_adaptive_bins with the
    resonances of track_resonances and the band of the wheelset on the
    track, mapped to Omega by the speed)."""
    ir, pem = p["irregularity"], p["pem"]
    lo, hi = 2 * np.pi * ir["wavenumber_min"], 2 * np.pi * ir["wavenumber_max"]
    if pem["grid"] != "adaptive":
        return _bins(lo, hi, pem["n_irregularity"], pem["grid"])
    rec = resonances.record(p)
    f, z = rec["wheel_on_track"]
    band = (2 * np.pi * f / speed, max(z, BAND_ZETA))
    return track_adaptive_bins(track_resonances(p, speed, rec), band, lo, hi,
                               pem["n_irregularity"], lambda o: source_psd(source, o, p),
                               rule=TRACK_RULE, band_clip=TRACK_BAND_CLIP)


def track_resonances(p: dict, speed: float, rec: dict | None = None) -> list:
    """(Omega rad/m, zeta) of the resonances the track irregularities excite,
    mapped to wavenumber by the speed (Omega = 2 pi f / v), inside the
    band: the bridge's global modes (the structure modes the ground excites),
    the cars' modes on rigid track with zeta <= 0.5 and the wheelset's
    vertical resonance on the track (models.resonances; ``rec``: that
    record); resonances closer than 1 % in frequency count once."""
    rec = rec or resonances.record(p)
    ir = p["irregularity"]
    lo, hi = 2 * np.pi * ir["wavenumber_min"], 2 * np.pi * ir["wavenumber_max"]
    modes = resonances.structure(p, rec) + [tuple(rec["wheel_on_track"])]
    modes += [tuple(m) for car in rec["cars"].values() for m in car if m[1] <= 0.5]
    out = []
    for f, z in sorted(modes):
        om = 2 * np.pi * f / speed
        if lo < om < hi and not (out and om < 1.01 * out[-1][0]):
            out.append((om, z))
    return out


def track_adaptive_bins(peaks, band, lo: float, hi: float, n: int, psd,
                        background: float = TRACK_BACKGROUND, band_share: float = TRACK_BAND,
                        rule: str = "midpoint", band_clip: float | None = None):
    """n bins over lo .. hi (rad/m) placed by the resonances ``peaks``
    (Omega_r rad/m, zeta), the band of the wheelset on the track ``band``
    (Omega_b, zeta_b) and the irregularity spectrum ``psd(Omega)`` (any
    scale), in the variable u = ln Omega.

    The bins are equal shares of the density (per unit u)

        rho(u) = background / (ln hi - ln lo) + band_share q_b / |q_b|
                 + (1 - background - band_share) / N sum_r q_r(u) / |q_r|,
        q_r = Omega S(Omega) x^4 D_r(x),  x = Omega / Omega_r,

    D_r = 1 / ((1 - x^2)^2 + (2 zeta_r x)^2) as in adaptive_bins: x^4 D_r is
    the gain of a resonant response that grows as w^2 below the resonance
    (an acceleration, a force) and Omega S the input's variance per unit u,
    so q_r is the shape of that response's variance density, and every
    resonance gets an equal share of the resonant part.  q_b is the same
    shape for the wheelset on the track with the damping ratio zeta_b: the
    wheel-rail forces and what they excite in the bridge (its accelerations
    take them through the structure's dense modes above 25 Hz, whose
    response ripples with the axles' interference), given a share of its
    own because that band carries most of the bridge's variance and needs
    many bins.  The background is the log grid (even in u): responses that
    follow the spectrum (quasi-static, long waves) and what the list
    misses.  As in adaptive_bins the bins are even in the stretched
    variable F(u) (midpoint rule: centre u_j = F^-1((j + 1/2) / n), weight
    1 / (n rho(u_j)) in u, so dOmega_j = Omega_j / (n rho(u_j))).  The
    choices are in docs/assumptions.md (A19).

    Measured alternatives (not better, A19): ``rule = "gauss<p>"`` puts
    Gauss-Legendre panels of p nodes in the stretched variable (n // p
    panels, the weights the panel's); ``band_clip = c`` makes the band's
    density even in Omega where its shape per unit Omega is above c of its
    peak (and proportional to it below)."""
    res = [(om, max(z, 1e-4)) for om, z in peaks if lo < om < hi]
    if n < 2:
        return _bins(lo, hi, n, "log")
    inside = lo < band[0] < hi
    om = _table(res + ([band] if inside else []), hi, lo, log=True)
    u = np.log(om)
    S = psd(om)
    shape = lambda r, z: _unit(om * S * (om / r) ** 4 * _oscillator(om, r, z), u)  # noqa: E731
    rest = 1.0 - background
    rho = background * _unit(np.ones_like(u), u)
    if inside and band_clip:
        e = S * (om / band[0]) ** 4 * _oscillator(om, *band)  # per unit Omega
        rho = rho + band_share * _unit(np.minimum(e / e.max(), band_clip) * om, u)
        rest -= band_share
    elif inside:
        rho = rho + band_share * shape(*band)
        rest -= band_share
    if res:
        rho = rho + rest / len(res) * sum(shape(r, z) for r, z in res)
    else:
        rho = rho + rest * _unit(np.ones_like(u), u)
    cdf = _trapezoid(rho, u)
    x, wx = _nodes(n, rule)
    uc = np.interp(x * cdf[-1], cdf, u)
    k = np.exp(uc)
    return k, k * cdf[-1] * wx / np.interp(uc, u, rho)


def _nodes(n: int, rule: str):
    """Nodes and weights of a rule over 0 .. 1: the midpoint rule, or
    Gauss-Legendre panels (``gauss<p>``: n // p panels of p nodes)."""
    if rule == "midpoint":
        return (np.arange(n) + 0.5) / n, np.full(n, 1.0 / n)
    p = int(rule.removeprefix("gauss"))
    if p < 1 or n % p:
        raise ValueError(f"rule {rule}: n = {n} is not a whole number of panels")
    x, w = np.polynomial.legendre.leggauss(p)
    m = n // p
    return ((np.arange(m)[:, None] + (x + 1) / 2) / m).ravel(), np.tile(w / (2 * m), m)


def structure_resonances(p: dict) -> list:
    """(f Hz, zeta) of the structure modes lateral or vertical ground motion
    excites (models.modes.seismic_resonances without the cars; from the
    resonance record, models.resonances)."""
    return resonances.structure(p)


def source_psd(source: str, k, p: dict) -> np.ndarray:
    if source in TRACK:
        return irregularity.psd(source, k, p["irregularity"]["grade"])
    return seismic.psd(source[-1], k, p["seismic"])


def enabled_sources(p: dict) -> tuple:
    on = [s for s in p["pem"]["sources"]
          if (s in TRACK and p["irregularity"]["enabled"])
          or (s in GROUND and p["seismic"]["enabled"])]
    return tuple(on)


_GRIDS: dict = {}  # (parameters as JSON, speed, options) -> the grids of grids(), read-only
_KEPT = 8  # scenarios and speeds kept (a sweep's cases in one process)


def grids(p: dict, speed: float) -> dict:
    """Independent-source grids: track in Omega (adaptive, log or linear), ground in w.

    Made once per parameters and speed in a process: the master's plan
    and every batch's excitation unit ask for them, and the adaptive track
    grids take 0.1-0.2 s a source.  Their arrays are read-only."""
    # with the module's own options, which a study may change between calls
    options = (TABLE, TABLE_RES, TRACK_BACKGROUND, TRACK_BAND, BAND_ZETA, TRACK_RULE,
               TRACK_BAND_CLIP)
    try:
        key = (json.dumps(p, sort_keys=True), float(speed), options)
    except (TypeError, ValueError):  # parameters that are not plain data: made anew
        return _grids(p, speed)
    if key not in _GRIDS:
        if len(_GRIDS) >= _KEPT:
            _GRIDS.pop(next(iter(_GRIDS)))
        made = _grids(p, speed)
        for g in made.values():
            for a in (g.k, g.dk, g.S, g.w):
                a.flags.writeable = False
        _GRIDS[key] = made
    return dict(_GRIDS[key])


def _grids(p: dict, speed: float) -> dict:
    out = {}
    for s in enabled_sources(p):
        if s in TRACK:
            k, dk = track_bins(s, p, speed)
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
