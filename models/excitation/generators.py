"""Excitation generators: callables ``(t, x_axles, speed) -> Values`` for a
batch of lanes (no excitation, one harmonic per lane, random samples)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import seismic
from ..parameters import SOURCES
from ..parameters import TRACK_SOURCES as TRACK
from .fade_in import faded
from .values import Values, zeros


class Zero:
    """No excitation (the mean-value run); n_supports: ground accelerations
    per support (wave passage), else one per lane."""

    def __init__(self, lanes: int = 1, n_supports: int | None = None):
        self.lanes, self.n_supports = lanes, n_supports

    def __call__(self, t: float, x_axles: np.ndarray, speed: float) -> Values:
        return zeros(len(x_axles), self.lanes, self.n_supports)


def _arrival(t: float, delays) -> np.ndarray | float:
    """The time of the ground motion at every support, (n_supports, 1): the
    whole nonstationary process, envelope included, arrives delayed by tau_k
    (zero before it arrives, as g(t < 0) = 0); t itself when uniform."""
    return t if delays is None else (t - np.asarray(delays, float))[:, None]


def _n_supports(delays) -> int | None:
    return None if delays is None else len(delays)


@dataclass
class Harmonic:
    """Each lane carries one harmonic per process: amplitude A, wavenumber or
    frequency k, phase phi (all (n_processes, lanes)); A = 0 disables it."""

    A: np.ndarray
    k: np.ndarray
    phi: np.ndarray
    p_seismic: dict = field(default_factory=dict)
    fade_in: float = 0.0
    delays: np.ndarray | None = None  # arrival at every support (wave passage), s

    @property
    def lanes(self) -> int:
        return self.A.shape[1]

    def __call__(self, t: float, x_axles: np.ndarray, speed: float) -> Values:
        out = zeros(len(x_axles), self.lanes, _n_supports(self.delays))
        for i, s in enumerate(SOURCES):
            A = self.A[i]
            if not A.any():
                continue
            if s in TRACK:
                ph = self.k[i][None, :] * x_axles[:, None] + self.phi[i][None, :]
                c, sn = np.cos(ph), np.sin(ph)
                kv = self.k[i] * speed
                out.r[s], out.dr[s], out.ddr[s] = faded(
                    t, self.fade_in, A * c, -A * kv * sn, -A * kv**2 * c)
            else:
                # delayed at support k: g(t - tau_k) A cos(w (t - tau_k) + phi), the
                # pseudo-excitation times the phase factor exp(-i w tau_k)
                ts = _arrival(t, self.delays)
                g = seismic.modulation(ts, self.p_seismic)
                gd = seismic.modulation_rate(ts, self.p_seismic)
                ph = self.k[i] * ts + self.phi[i]
                out.ag[s] = g * A * np.cos(ph)
                out.dag[s] = A * (gd * np.cos(ph) - g * self.k[i] * np.sin(ph))
        return out


@dataclass
class Sampled:
    """Each lane is a sample: every process is a sum over its whole grid with
    the lane's random phases; Z[s] = sqrt(2 S d) exp(i phi), (n_k, lanes)."""

    k: dict
    Z: dict
    p_seismic: dict
    fade_in: float = 0.0
    delays: np.ndarray | None = None  # arrival at every support (wave passage), s

    @property
    def lanes(self) -> int:
        return next(iter(self.Z.values())).shape[1]

    def __call__(self, t: float, x_axles: np.ndarray, speed: float) -> Values:
        out = zeros(len(x_axles), self.lanes, _n_supports(self.delays))
        for s, Z in self.Z.items():
            k = self.k[s]
            if s in TRACK:
                E = np.exp(1j * x_axles[:, None] * k[None, :])
                kv = (1j * k * speed)[:, None]
                out.r[s], out.dr[s], out.ddr[s] = faded(
                    t, self.fade_in, (E @ Z).real, (E @ (kv * Z)).real,
                    (E @ (kv**2 * Z)).real)
            else:
                # the sample shifted at support k: a(t - tau_k)
                ts = _arrival(t, self.delays)
                g = seismic.modulation(ts, self.p_seismic)
                gd = seismic.modulation_rate(ts, self.p_seismic)
                e = np.exp(1j * np.multiply.outer(ts, k))
                if self.delays is not None:
                    e = e[:, 0]  # (n_supports, n_k)
                out.ag[s] = g * (e @ Z).real
                out.dag[s] = gd * (e @ Z).real + g * (e @ (1j * k[:, None] * Z)).real
        return out
