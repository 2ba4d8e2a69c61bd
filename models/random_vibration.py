"""Random-vibration statistics: PEM aggregation, extreme values (Eq. 30),
dominant frequencies and the MCM variation ratio VR1 (Eq. 31).

PEM (paper Eqs. 27-29, docs/architecture.md, PEM): a pseudo response is the pair
(real lane, imaginary lane) of one source s and frequency bin j; its
variance contribution is ``c_sj(t) = Re^2 + Im^2`` and its one-sided PSD
``S_s(w_j, t) = c_sj(t) / dw_j``.  Sources are independent, so
``sigma^2(t) = sum_s sum_j c_sj(t)``.

Extreme values (Eq. 30, kappa = 3 in the paper) with the Davenport (1964)
peak factor of a Gaussian process over a duration T (the analysis window,
models.analysis; the caller passes the window's part of every series):

    E(eta)   = sqrt(2 ln(nu T)) + 0.5772 / sqrt(2 ln(nu T))
    sigma_eta = pi / sqrt(6) / sqrt(2 ln(nu T))
    nu = (1 / 2 pi) sqrt(lambda_2 / lambda_0)   (mean up-crossing rate, 1/s)

``lambda_k = sum_j w_j^k c_j`` are the spectral moments of the response at
the instant t* of its largest SD; ``sigma_bar = max_t sigma(t)``;
``max = max_t MV(t) + (E(eta) + kappa sigma_eta) sigma_bar`` and
``min = min_t MV(t) - (E(eta) + kappa sigma_eta) sigma_bar``.
"""
from __future__ import annotations

import numpy as np

EULER_GAMMA = 0.5772156649


def variance_contributions(re: np.ndarray, im: np.ndarray) -> np.ndarray:
    """c = Re^2 + Im^2 of pseudo responses (any matching shapes)."""
    return re * re + im * im


def davenport(nu_T: float) -> tuple:
    """E(eta) and sigma_eta of the largest peak factor over nu*T up-crossings."""
    x = np.sqrt(2.0 * np.log(max(nu_T, np.e)))
    return x + EULER_GAMMA / x, np.pi / np.sqrt(6.0) / x


def extremes(mean: np.ndarray, sd: np.ndarray, contrib: np.ndarray, w: np.ndarray,
             duration: float, kappa: float = 3.0, mean_max: float | None = None,
             mean_min: float | None = None) -> dict:
    """Eq. 30 for one channel.

    mean, sd: (n_t,); contrib: (n_freq, n_t) variance contributions at the
    circular frequencies w (rad/s, (n_freq,)); duration: T (s); mean_max,
    mean_min: the MV extremes over every step when known (default: those of
    ``mean``, the stored instants).
    """
    k = int(np.argmax(sd))
    lam0 = contrib[:, k].sum()
    lam2 = (w**2 * contrib[:, k]).sum()
    nu = np.sqrt(lam2 / lam0) / (2 * np.pi) if lam0 > 0 else 0.0
    e_eta, s_eta = davenport(nu * duration)
    factor = e_eta + kappa * s_eta
    sbar = float(sd[k])
    top = mean.max() if mean_max is None else mean_max
    bottom = mean.min() if mean_min is None else mean_min
    return {"max_estimate": float(top + factor * sbar),
            "min_estimate": float(bottom - factor * sbar),
            "peak_factor": float(factor), "upcrossing_rate": float(nu),
            "sd_max": sbar, "i_sd_max": k}


def dominant_frequencies(freq_hz: np.ndarray, psd: np.ndarray, count: int = 3,
                         rel: float = 0.1) -> list:
    """Local maxima of the time-maximum PSD, strongest first, each at least
    ``rel`` of the global maximum; psd (n_freq, n_t) on the grid freq_hz."""
    s = psd.max(axis=1) if psd.ndim == 2 else psd
    if not np.any(s > 0):
        return []
    # the common grid may hold a frequency twice, to round-off (two sources'
    # bins on it): one point each, or a slope through it would make a peak of
    # whichever copy round-off made larger
    freq_hz = np.asarray(freq_hz, float)
    at = np.concatenate([[0], np.cumsum(np.diff(freq_hz) > 1e-9 * np.abs(freq_hz[1:]))])
    s = np.bincount(at, s) / np.bincount(at)
    freq_hz = np.bincount(at, freq_hz) / np.bincount(at)
    pk = [i for i in range(len(s))
          if s[i] > 0 and (i == 0 or s[i] >= s[i - 1]) and (i == len(s) - 1 or s[i] > s[i + 1])
          and s[i] >= rel * s.max()]
    pk.sort(key=lambda i: -s[i])
    return [float(freq_hz[i]) for i in pk[:count]]


def to_common_grid(w: np.ndarray, dw: np.ndarray, contrib: np.ndarray,
                   f_common: np.ndarray) -> np.ndarray:
    """One-sided PSD per rad/s (the paper's S(w)) on the common grid f_common
    (Hz) from variance contributions on source bins (w, dw in rad/s): the
    density c/dw is interpolated linearly, zero outside the source's range.
    contrib (n_src, n_t) -> (n_common, n_t)."""
    dens = contrib / dw[:, None]
    f = w / (2 * np.pi)
    out = np.empty((len(f_common), contrib.shape[1]))
    for t in range(contrib.shape[1]):
        out[:, t] = np.interp(f_common, f, dens[:, t], left=0.0, right=0.0)
    return out


def vr1(extreme_abs: np.ndarray, sizes) -> dict:
    """Variation ratio VR1 (Eq. 31, %) of per-sample extreme magnitudes over
    the first i samples, for every i in sizes."""
    out = {}
    for i in sizes:
        e = np.abs(extreme_abs[:i])
        if len(e) and e.min() > 0:
            out[int(i)] = float((e.max() - e.min()) / e.min() * 100.0)
    return out
