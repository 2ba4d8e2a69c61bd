"""The Gaussian-sampling estimate of a running-safety probability over a
window longer than the PEM bins resolve (models.safety.sub_bins,
spread_basis).  A sum of lines df apart repeats itself after 1 / df, so the
sample paths of the pseudo responses see the same crests again and their
maximum is too low, though their variance is right; spread over lines at
most 1 / T apart (T the window), each bin keeps its variance at every
instant and the estimate is that of a finely binned process.  Checked on a
flat 43-47 Hz band (the wheel-on-track band) over 7.7 s (the paper case's
window), against the same band on 161 bins, which need no spreading."""
from __future__ import annotations

import numpy as np

from railquake.models import safety
from railquake.models.safety import Barrier, Criterion

T, DT, F_LO, F_HI = 7.7, 1e-3, 43.0, 47.0
TIME = np.arange(0.0, T, DT)
CRIT = Criterion("x_exceeds", 3.8, "-", "test", (Barrier("x", 3.8, None),))


def band(n: int) -> tuple:
    """Unit-variance flat band on n midpoint bins: (basis (2 n, n_t), dw)."""
    dw = 2 * np.pi * (F_HI - F_LO) / n
    w = 2 * np.pi * F_LO + (np.arange(n) + 0.5) * dw
    B = np.empty((2 * n, len(TIME)))
    B[0::2] = np.cos(np.outer(w, TIME)) / np.sqrt(n)
    B[1::2] = np.sin(np.outer(w, TIME)) / np.sqrt(n)
    return B, np.full(n, dw)


def test_sub_bins_space_the_lines_at_most_one_over_the_window():
    dw = 2 * np.pi * np.array([0.01, 0.13, 0.8, 2.27])
    k = safety.sub_bins(dw, T)
    assert list(k) == [1, 2, 7, 18]
    assert np.all(dw / (2 * np.pi) / k <= 1 / T + 1e-12)
    assert list(safety.sub_bins(dw, 0.0)) == [1, 1, 1, 1]


def test_spreading_keeps_the_variance_at_every_instant():
    B, dw = band(5)
    k = safety.sub_bins(dw, T)
    S = safety.spread_basis(B, dw, TIME, k, TIME[0])
    assert S.shape == (2 * 5 * 7, len(TIME))
    assert np.allclose((S.astype(float) ** 2).sum(axis=0), (B ** 2).sum(axis=0), rtol=1e-5)


def test_a_coarse_band_spread_over_the_window_gives_the_fine_bands_estimate():
    """5 bins of 0.8 Hz (1.25 s to repeat) over 7.7 s: as lines the estimate
    is a fifth of the fine one's; spread, within 3 sampling errors of it."""
    B, dw = band(161)
    assert list(safety.sub_bins(dw, T)) == [1] * 161
    fine, se_f = safety.p_exceed_gauss({"x": (np.zeros(len(TIME)), B)}, CRIT, draws=2000,
                                       time=TIME, dw=dw)
    B, dw = band(5)
    lines, _ = safety.p_exceed_gauss({"x": (np.zeros(len(TIME)), B)}, CRIT, draws=2000)
    spread, se_s = safety.p_exceed_gauss({"x": (np.zeros(len(TIME)), B)}, CRIT, draws=2000,
                                         time=TIME, dw=dw)
    assert 0.03 < fine < 0.1, fine
    assert lines < 0.5 * fine, (lines, fine)
    assert abs(spread - fine) < 3 * np.hypot(se_f, se_s), (spread, fine)


def test_a_barrier_out_of_reach_at_every_instant_is_not_sampled():
    B, _ = band(5)  # unit SD at every instant
    mean = np.zeros(len(TIME))
    assert safety._out_of_reach(mean, B, Barrier("x", 8.5, -8.5))
    assert not safety._out_of_reach(mean, B, Barrier("x", 8.5, -7.5))
    assert not safety._out_of_reach(mean + np.where(TIME > 7.0, 1.0, 0.0), B,
                                    Barrier("x", 8.5, None))
    far = Criterion("far", 9.0, "-", "test", (Barrier("x", 9.0, -9.0),))
    assert safety.p_exceed_gauss({"x": (mean, B)}, far, draws=100) == (0.0, safety.share_error(
        0.0, 100))
