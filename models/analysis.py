"""What a results file stores per channel, computed from the raw per-batch
data: the analysis window, the PEM statistics (PSDs, variances, SD, Eq. 30
extremes, dominant frequencies) and the MCM reductions (sample mean and SD,
window extremes, VR1).  ``master.results`` only writes what this returns.

The analysis window (docs/results.md, "The analysis window"): a run starts with a
transient that is not the random response.  The pseudo-excitation lanes and
the MCM samples start at rest while the track irregularities fade in over
``irregularity.fade_in`` (A21); the cars then need about one decay time of
their carbody modes to settle into the forced response (trailer bounce:
1 / (zeta omega) = 0.44 s).  Every statistic is therefore taken over

    t_start = irregularity.fade_in + run.run_in  <=  t  <=  end of the run

(A22: run_in = 0.5 s; measured on the irregularity-only quick case, the
largest SD of every vehicle channel is then within 1 % of its largest SD in
the second half of the run, against up to 2x from t = 0; docs/verification.md).
The time series (MV, SD, PSD maps, MCM SD) are stored over the whole run;
``/time`` carries the window's bounds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import random_vibration as rv
from .parameters import ParameterError

WINDOW_RULE = ("statistics from t_start = irregularity.fade_in + run.run_in to the end "
               "of the run: the fade-in of the irregularities plus a run-in for the cars "
               "to settle (pseudo-excitation lanes and MCM samples start at rest)")
VR1_SIZES = (10, 50, 100, 300, 500, 1000, 1500)


class WindowError(ParameterError):
    """The analysis window is empty (a scenario error, exit code 2)."""


@dataclass(frozen=True)
class Window:
    start: float  # s, first instant of the statistics
    end: float  # s, the end of the run

    @property
    def length(self) -> float:
        return self.end - self.start

    def mask(self, time: np.ndarray) -> np.ndarray:
        """Instants of ``time`` inside the window (bounds with 1e-9 s slack)."""
        return (time >= self.start - 1e-9) & (time <= self.end + 1e-9)


def analysis_window(p: dict, duration: float, time: np.ndarray | None = None) -> Window:
    """The window of a run of ``duration`` s with parameters p; ``time``, the
    stored instants, must leave at least two inside it."""
    start = p["irregularity"]["fade_in"] + p["run"]["run_in"]
    w = Window(float(start), float(duration))
    if start >= duration or (time is not None and np.count_nonzero(w.mask(time)) < 2):
        raise WindowError(
            f"run.run_in: the analysis window opens at irregularity.fade_in + run.run_in "
            f"= {start:g} s, too late for a run of {duration:.3g} s; lower run.run_in or "
            "lengthen the run (train.front_gap, bridge.n_spans)")
    return w


# ------------------------------------------------------------------ PEM
def pem_channel(mean: np.ndarray, sources: dict, freq_hz: np.ndarray, time: np.ndarray,
                window: Window, kappa: float, mean_max: float, mean_min: float) -> dict:
    """Statistics of one channel from its PEM variance contributions.

    sources: label -> (w rad/s (n,), dw rad/s (n,), contributions (n, n_t));
    mean: MV(t) (n_t,); mean_max/min: the MV extremes inside the window over
    every recorded step.  Returns {"psd": {label: S(f, t)}, "var": {label:
    var(t)}, "total": S(f, t), "sd": SD(t), "attrs": {...}}; the attributes
    (Eq. 30, DVF) are taken inside the window."""
    psd, var, total = {}, {}, np.zeros((len(freq_hz), len(time)))
    for label, (w, dw, c) in sources.items():
        psd[label] = rv.to_common_grid(w, dw, c, freq_hz)
        var[label] = c.sum(axis=0)
        total += psd[label]
    sd = np.sqrt(sum(var.values()))
    m = window.mask(time)
    w_all = np.concatenate([w for w, _, _ in sources.values()])
    c_all = np.concatenate([c for _, _, c in sources.values()])
    ext = rv.extremes(mean[m], sd[m], c_all[:, m], w_all, window.length, kappa,
                      mean_max=mean_max, mean_min=mean_min)
    ext["t_sd_max"] = float(time[m][ext.pop("i_sd_max")])  # s
    ext["dominant_hz"] = rv.dominant_frequencies(freq_hz, total[:, m])
    return {"psd": psd, "var": var, "total": total, "sd": sd, "attrs": ext}


# ------------------------------------------------------------------ MCM
def mcm_channel(series: np.ndarray, mx: np.ndarray, mn: np.ndarray, time: np.ndarray,
                window: Window) -> dict:
    """Reductions of one channel's samples: series (n_s, n_t); mx, mn (n_s,)
    the extremes of each sample inside the window over every recorded step.
    Sample mean and SD over the whole run; VR1 (Eq. 31) of the signed peak
    R^E (of max and min the one of larger size) against the sample size;
    the largest sample SD inside the window."""
    n = len(series)
    sd = series.std(axis=0, ddof=1) if n > 1 else np.zeros(series.shape[1])
    peak = np.where(np.abs(mx) >= np.abs(mn), mx, mn)
    sizes = sorted({s for s in VR1_SIZES if s <= n} | {n})
    vr = rv.vr1(peak, sizes)
    return {"max": mx, "min": mn, "mean": series.mean(axis=0), "sd": sd,
            "vr1_sizes": np.array(list(vr), dtype="i8"),
            "vr1_percent": np.array(list(vr.values()), dtype="f8"),
            "sd_max": float(sd[window.mask(time)].max())}
