"""Running safety from PEM: the probability that a limit is exceeded at least
once during the crossing (docs/results.md, ``/safety``; limits: ``[safety]``,
A23).

Criteria, for each reported car (models.channels: the 2nd wheelset's left
wheel, the carbody):

* ``derailment_coefficient``: Q/P > mu on either side.  The ratio is not
  linear, but ``Q - mu P > 0`` and ``-Q - mu P > 0`` are (Q the lateral,
  P the vertical wheel force), so PEM gives their statistics exactly: they
  are two derived channels, computed from the pseudo responses before
  squaring (``derived_channels``).
* ``wheel_load_reduction``: (P0 - P) / P0 above the limit.
* ``lateral_wheelset_force``: |H| above alpha (10 kN + P0 / 3), Prud'homme,
  P0 the static axle load.
* ``carbody_vertical_acc``, ``carbody_lateral_acc``: |a| above the limit.

Which estimate to act on: the response of the linear model to Gaussian
excitations is a Gaussian process whose covariance PEM gives exactly through
its pseudo responses, so drawing sample paths from them (p_exceed_gauss) is
right for it up to its own sampling error, stated; it is the estimate the
summary and the report lead with.  The first-passage formulas below are
approximations (a crossing model over a smooth hazard): the report labels
each as agreeing, conservative or not against that estimate, file by file.
MCM (the share of samples that exceed) is the independent check
(bench/pem_mcm_study.py --safety, docs/verification.md).

First passage of a Gaussian process X(t) (mean m, SD sigma and spectral
moments lambda_k = sum_j w_j^k c_j(t) of the PEM bins) over a barrier b in
the analysis window [t0, t1], with r = |b - m| / sigma, the mean
up-crossing rate nu0 = sqrt(lambda_2 / lambda_0) / 2 pi and Vanmarcke's
bandwidth q = sqrt(1 - lambda_1^2 / (lambda_0 lambda_2)):

    P = 1 - A exp(-int h dt)
    Poisson:   h = nu0 exp(-r^2 / 2)                    (per barrier, summed)
    Vanmarcke: h = nu0 exp(-r^2 / 2) (1 - exp(-c q^1.2 r)) / (1 - exp(-r^2 / 2))

with c = sqrt(2 pi) for one barrier and sqrt(pi / 2) (and the rates of both
sides, r the nearer one) for a two-sided limit (Vanmarcke 1975, J. Appl.
Mech. 42, 215-220, with the local, slowly varying parameters); A is the
probability that X(t0) starts on the safe side, Phi(r_up) + Phi(r_lo) - 1.
The two derived channels of the derailment criterion are taken as
independent: P = 1 - prod (1 - P_i) (conservative).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .parameters import G

SOURCES = {
    "derailment_coefficient": "TB 10621-2014 (Chinese code for high-speed railway design); "
                              "EN 14363:2016 (Y/Q)lim = 0.8",
    "wheel_load_reduction": "TB 10621-2014; GB 5599-85 (allowable 0.6)",
    "lateral_wheelset_force": "Prud'homme (1970); EN 14363:2016 and TB 10621-2014 "
                              "(10 + P0/3) kN, P0 the static axle load",
    "carbody_vertical_acc": "TB 10621-2014 (0.13 g)",
    "carbody_lateral_acc": "TB 10621-2014 (0.10 g)",
}


@dataclass(frozen=True)
class Barrier:
    channel: str
    upper: float | None  # exceeded when X > upper
    lower: float | None  # exceeded when X < lower


@dataclass(frozen=True)
class Criterion:
    name: str  # /safety/<name>
    limit: float
    unit: str
    source: str
    barriers: tuple


def _cars(names: list) -> list:
    return [c for c in ("motor", "trailer") if f"{c}_carbody_vertical_acc" in names
            or f"{c}_wheel_load_decrement" in names]


def derived_channels(names: list, p: dict) -> list:
    """(name, unit, {channel: coefficient}) of the linear combinations the
    criteria need: Q - mu P and -Q - mu P per car with both forces."""
    mu = p["safety"]["derailment_coefficient"]
    out = []
    for car in _cars(names):
        q, v = f"{car}_wheel_rail_lateral_force", f"{car}_wheel_rail_vertical_force"
        if q in names and v in names:
            out.append((f"{car}_derailment_q_minus_mu_p", "N", {q: 1.0, v: -mu}))
            out.append((f"{car}_derailment_minus_q_minus_mu_p", "N", {q: -1.0, v: -mu}))
    return out


def criteria(names: list, p: dict, axle_load_kg: dict) -> list:
    """The criteria whose channels ``names`` has (derived ones included);
    axle_load_kg: car label -> static axle load as a mass (kg)."""
    s = p["safety"]
    out = []
    for car in _cars(names):
        d = (f"{car}_derailment_q_minus_mu_p", f"{car}_derailment_minus_q_minus_mu_p")
        if all(n in names for n in d):
            out.append(Criterion(f"{car}_derailment_coefficient", s["derailment_coefficient"],
                                 "-", SOURCES["derailment_coefficient"],
                                 tuple(Barrier(n, 0.0, None) for n in d)))
        ch = f"{car}_wheel_load_decrement"
        if ch in names:
            out.append(Criterion(f"{car}_wheel_load_reduction", s["wheel_load_reduction"], "-",
                                 SOURCES["wheel_load_reduction"],
                                 (Barrier(ch, s["wheel_load_reduction"], None),)))
        ch = f"{car}_wheelset_lateral_force"
        if ch in names and car in axle_load_kg:
            lim = s["lateral_force_alpha"] * (10e3 + axle_load_kg[car] * G / 3.0)
            out.append(Criterion(f"{car}_lateral_wheelset_force", lim, "N",
                                 SOURCES["lateral_wheelset_force"],
                                 (Barrier(ch, lim, -lim),)))
        for kind in ("vertical", "lateral"):
            ch = f"{car}_carbody_{kind}_acc"
            key = f"carbody_{kind}_acc"
            if ch in names:
                out.append(Criterion(f"{car}_{key}", s[key], "m/s^2", SOURCES[key],
                                     (Barrier(ch, s[key], -s[key]),)))
    return out


# ------------------------------------------------------------------ PEM
def hazard(r_up, r_lo, nu0, q, model: str) -> np.ndarray:
    """Rate h(t) (1/s) of first exceedances of barriers r_up SDs above and
    r_lo SDs below the mean (either may be None: one-sided)."""
    rs = [np.maximum(r, 1e-6) for r in (r_up, r_lo) if r is not None]
    h = nu0 * sum(np.exp(-0.5 * r * r) for r in rs)
    if model == "poisson":
        return h
    if model != "vanmarcke":
        raise ValueError(f"safety.first_passage = {model!r} is not vanmarcke or poisson")
    r = rs[0] if len(rs) == 1 else np.minimum(rs[0], rs[1])
    # envelope crossings per barrier crossing: sqrt(2 pi) q r (one barrier),
    # sqrt(pi / 2) q r (two); q^1.2 is Vanmarcke's empirical q_e
    c = np.sqrt(2 * np.pi) if len(rs) == 1 else np.sqrt(np.pi / 2)
    return h * -np.expm1(-c * q**1.2 * r) / -np.expm1(-0.5 * r * r)


FIRST_PASSAGE = ("vanmarcke", "poisson")


def share_error(p: float, n: int) -> float:
    """Sampling error of a share p of n independent trials (binomial; at
    least that of one trial in 2 n where p is 0 or 1)."""
    return float(np.sqrt(max(p * (1 - p), 0.25 / n) / n))


def kind(p: float | None, estimate: float | None, se: float | None) -> str:
    """What a first-passage probability p is against the Gaussian sampling
    estimate (with its sampling error se): "agrees" within 2 se (or 0.01),
    else "conservative" (above) or "not conservative" (below)."""
    if p is None or estimate is None or se is None:
        return "approximation"
    tol = max(2 * se, 0.01)
    if abs(p - estimate) <= tol:
        return "approximation, agrees here"
    return "approximation, " + ("conservative" if p > estimate else "not conservative")


def spectral_moments(w: np.ndarray, contrib: np.ndarray) -> tuple:
    """lambda_0, 1, 2 (n_t,) of contributions (n_bins, n_t) at w (rad/s)."""
    return contrib.sum(axis=0), w @ contrib, (w * w) @ contrib


def mean_frequency(w: np.ndarray, contrib: np.ndarray) -> float:
    """The mean frequency nu0 = sqrt(lambda_2 / lambda_0) / 2 pi (Hz) of a
    channel over the window: the spectral moments of its PEM bins
    (spectral_moments, w the bins' frequencies in rad/s, contrib their
    contributions (n_bins, n_t) at the window's instants), summed over the
    instants, so those of large variance weigh most; 0 without variance.
    From the bins' frequencies, not from the pseudo responses' time
    derivative: that would be differenced over the stored instants, the
    very step whose effect this measures (and aliased above its Nyquist
    frequency)."""
    l0, _, l2 = spectral_moments(w, contrib)
    s0, s2 = float(np.sum(l0)), float(np.sum(l2))
    return float(np.sqrt(s2 / s0) / (2 * np.pi)) if s0 > 0 else 0.0


def sampled_peak_loss(nu0_hz: float, dt: float) -> float:
    """Relative loss of a crest seen only at instants dt apart, at worst: a
    sinusoid of frequency nu0 has an instant within dt / 2 of its crest,
    where it is down to cos(pi nu0 dt) of it, so 1 - cos(pi nu0 dt); 1 from
    the Nyquist frequency on (nu0 dt >= 1/2: the crest may not be seen at
    all).  A closed form for a sinusoid, the worst phase; the largest of
    many crests of a narrow-band process loses less (docs/results.md)."""
    x = np.pi * nu0_hz * dt
    return float(1.0 - np.cos(x)) if x < np.pi / 2 else 1.0


def first_passage(time: np.ndarray, mean: np.ndarray, w: np.ndarray, contrib: np.ndarray,
                  barrier: Barrier, model: str) -> float:
    """Probability that X leaves the safe side of the barrier at least once
    over ``time`` (the instants of the analysis window)."""
    l0, l1, l2 = spectral_moments(w, contrib)
    sd = np.sqrt(l0)
    if not np.any(sd > 0):
        return float(any((barrier.upper is not None and np.any(mean > barrier.upper),
                          barrier.lower is not None and np.any(mean < barrier.lower))))
    tiny = 1e-300
    nu0 = np.sqrt(l2 / np.maximum(l0, tiny)) / (2 * np.pi)
    q = np.sqrt(np.clip(1.0 - l1**2 / np.maximum(l0 * l2, tiny), 0.0, 1.0))
    s = np.maximum(sd, tiny)
    r_up = None if barrier.upper is None else (barrier.upper - mean) / s
    r_lo = None if barrier.lower is None else (mean - barrier.lower) / s
    start = sum(ndtr(r[0]) for r in (r_up, r_lo) if r is not None) - \
        (1.0 if r_up is not None and r_lo is not None else 0.0)
    h = hazard(r_up, r_lo, nu0, q, model)
    return float(1.0 - max(start, 0.0) * np.exp(-np.trapezoid(h, time)))


def p_exceed(time, channel_data: dict, crit: Criterion, model: str) -> float:
    """PEM probability of a criterion; channel_data: channel -> (mean (n_t,),
    w (n_bins,), contributions (n_bins, n_t)), all on the window's instants."""
    survive = 1.0
    for b in crit.barriers:
        mean, w, c = channel_data[b.channel]
        survive *= 1.0 - first_passage(time, mean, w, c, b, model)
    return 1.0 - survive


def sub_bins(dw: np.ndarray, window_s: float) -> np.ndarray:
    """How many lines each PEM bin of width dw (rad/s) is spread over so that
    the lines are at most 1 / window_s apart (Hz): K = ceil(df T), at least 1."""
    return np.maximum(1, np.ceil(np.asarray(dw) / (2 * np.pi) * window_s - 1e-9)).astype(int)


def spread_basis(B: np.ndarray, dw: np.ndarray, t: np.ndarray, k: np.ndarray,
                 t0: float) -> np.ndarray:
    """The pseudo responses B (2 n_pairs, n_t; re/im interleaved) at the
    instants t with pair j spread over k_j lines at even spacing dw_j / k_j
    across its bin, each 1 / k_j of its variance: the bin's pseudo response
    shifted in frequency, y_j(t) exp(i d (t - t0)) / sqrt(k_j) (the transfer
    function taken constant across the bin, as the midpoint sum of the
    variance takes it).  Returns (2 sum k, n_t) in single precision."""
    parent = np.repeat(np.arange(len(k)), k)
    first = np.repeat(np.cumsum(k) - k, k)
    kk = k[parent].astype(float)
    d = (np.arange(len(parent)) - first + 0.5 - kk / 2) * np.asarray(dw)[parent] / kk
    y = (B[0::2][parent] + 1j * B[1::2][parent]).astype(np.complex64)
    y *= (np.exp(1j * np.outer(d, t - t0)) / np.sqrt(kk)[:, None]).astype(np.complex64)
    out = np.empty((2 * len(parent), len(t)), np.float32)
    out[0::2], out[1::2] = y.real, y.imag
    return out


REACH_SD = 8.0  # a barrier this many SDs away at every instant is not reached


def _out_of_reach(mean: np.ndarray, B: np.ndarray, b: Barrier) -> bool:
    """Whether barrier b is more than REACH_SD standard deviations from the
    mean at every instant, on each side it has: then no draw reaches it
    (each instant's chance is below 1e-15, so below 1e-7 for all draws and
    instants of a paper-size window together) and the sampling is skipped."""
    sd = np.sqrt(np.einsum("ij,ij->j", B, B, dtype=np.float64))
    far = True
    if b.upper is not None:
        far &= bool(np.all(b.upper - mean > REACH_SD * sd))
    if b.lower is not None:
        far &= bool(np.all(mean - b.lower > REACH_SD * sd))
    return far


def p_exceed_gauss(basis: dict, crit: Criterion, draws: int = 4000,
                   seed: int = 20150511, time: np.ndarray | None = None,
                   dw: np.ndarray | None = None, chunk: int = 1024) -> tuple:
    """The same probability without a crossing model: the pseudo responses
    are a basis of the Gaussian response, X(t) = MV(t) + sum_j (xi_j Re_j(t)
    + eta_j Im_j(t)) with xi, eta independent N(0, 1) (its covariance is
    sum_j Re_j Re_j' + Im_j Im_j', PEM's), so drawing xi, eta gives sample
    paths of the Gaussian process at the instants the responses were kept
    (safety.output_every: by default as often as MCM's extremes, so that a
    crest between two of them is missed by neither).  basis: channel ->
    (mean (n_t,), pseudo responses (2 n_pairs, n_t), re/im interleaved).

    With ``time`` (n_t,) and the bins' widths ``dw`` (n_pairs,) rad/s, each
    bin is a band, not a line: a sum of lines df apart repeats itself after
    1 / df, so over a window longer than that the paths see the same crests
    again and their maximum is too low (a 43-47 Hz band on 5 bins over
    7.7 s: 0.009 for 0.057), though the variance is right.  Each bin is then
    spread over sub_bins lines (spread_basis), the variance unchanged.
    Returns (probability, its sampling error)."""
    rng = np.random.default_rng(seed)
    spread = time is not None and dw is not None and len(time) > 1
    first = basis[crit.barriers[0].channel][1]
    k = sub_bins(dw, float(time[-1] - time[0])) if spread else \
        np.ones(first.shape[0] // 2, int)
    z = rng.standard_normal((2 * int(k.sum()), draws)).astype(np.float32)
    hit = np.zeros(draws, bool)
    for b in crit.barriers:
        mean, B = basis[b.channel]
        if _out_of_reach(mean, B, b):
            continue
        pend = np.flatnonzero(~hit)  # a draw that has crossed is done: the rest only
        for a in range(0, B.shape[1], chunk):
            if not len(pend):
                break
            part = B[:, a:a + chunk]
            part = spread_basis(part, dw, time[a:a + chunk], k, time[0]) if spread else \
                np.asarray(part, np.float32)
            x = mean[a:a + chunk, None] + part.T @ z[:, pend]  # (instants, pending draws)
            crossed = np.zeros(len(pend), bool)
            if b.upper is not None:
                crossed |= x.max(axis=0) > b.upper
            if b.lower is not None:
                crossed |= x.min(axis=0) < b.lower
            hit[pend[crossed]] = True
            pend = pend[~crossed]
    p = float(hit.mean())
    return p, share_error(p, draws)


# ------------------------------------------------------------------ MCM
def mcm_exceeded(extremes: dict, crit: Criterion) -> np.ndarray:
    """Per MCM sample, whether it exceeds the criterion's limit in the
    window; extremes: channel -> (max (n_s,), min (n_s,))."""
    hit = None
    for b in crit.barriers:
        mx, mn = extremes[b.channel]
        h = np.zeros(len(mx), bool)
        if b.upper is not None:
            h |= mx > b.upper
        if b.lower is not None:
            h |= mn < b.lower
        hit = h if hit is None else hit | h
    return hit
