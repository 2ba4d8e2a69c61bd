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

    takes_out = True  # writes into a given Values (LaneExcitation's out)

    def __init__(self, lanes: int = 1, n_supports: int | None = None):
        self.lanes, self.n_supports = lanes, n_supports

    def __call__(self, t: float, x_axles: np.ndarray, speed: float,
                 out: Values | None = None) -> Values:
        return zeros(len(x_axles), self.lanes, self.n_supports) if out is None \
            else _zeroed(out)


def _arrival(t: float, delays) -> np.ndarray | float:
    """The time of the ground motion at every support, (n_supports, 1): the
    whole nonstationary process, envelope included, arrives delayed by tau_k
    (zero before it arrives, as g(t < 0) = 0); t itself when uniform."""
    return t if delays is None else (t - np.asarray(delays, float))[:, None]


def _n_supports(delays) -> int | None:
    return None if delays is None else len(delays)


def _zeroed(out: Values) -> Values:
    """``out`` (a generator's ``out`` argument: Values of the shapes zeros
    gives) set to zero in place."""
    for d in (out.r, out.dr, out.ddr, out.ag, out.dag):
        for a in d.values():
            a.fill(0.0)
    return out


def _blank(out: Values | None, n_axles: int, lanes: int, delays) -> Values:
    """A generator's Values to fill: ``out`` zeroed in place, else new
    zeros of the shapes zeros gives."""
    return _zeroed(out) if out is not None else zeros(n_axles, lanes, _n_supports(delays))


def _put(d: dict, s: str, v, on=None, into: bool = False) -> None:
    """d[s] = v: at the lanes ``on`` only (None: all), into the array d[s]
    (``into``: a generator's ``out``) or as v itself."""
    if on is not None:
        d[s][..., on] = v
    elif into:
        d[s][...] = v
    else:
        d[s] = v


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
    _on: list | None = field(default=None, init=False, repr=False, compare=False)
    takes_out = True  # writes into a given Values (LaneExcitation's out)

    @property
    def lanes(self) -> int:
        return self.A.shape[1]

    def __call__(self, t: float, x_axles: np.ndarray, speed: float,
                 out: Values | None = None) -> Values:
        """The Values at t; ``out``: Values (the shapes zeros gives) to write
        them into, returned."""
        into = out is not None
        out = _blank(out, len(x_axles), self.lanes, self.delays)
        for i, s, on in self._sources():
            # only the lanes that carry process i (a pseudo-excitation lane
            # carries one): the others are 0 (A = 0), as zeros gave them
            A, k, phi = self.A[i], self.k[i], self.phi[i]
            if on is not None:
                A, k, phi = A[on], k[on], phi[on]
            if s in TRACK:
                ph = k[None, :] * x_axles[:, None] + phi[None, :]
                c, sn = np.cos(ph), np.sin(ph)
                kv = k * speed
                vals = faded(t, self.fade_in, A * c, -A * kv * sn, -A * kv**2 * c)
                dst = (out.r, out.dr, out.ddr)
            else:
                # delayed at support k: g(t - tau_k) A cos(w (t - tau_k) + phi), the
                # pseudo-excitation times the phase factor exp(-i w tau_k)
                ts = _arrival(t, self.delays)
                g = seismic.modulation(ts, self.p_seismic)
                gd = seismic.modulation_rate(ts, self.p_seismic)
                ph = k * ts + phi
                vals = (g * A * np.cos(ph), A * (gd * np.cos(ph) - g * k * np.sin(ph)))
                dst = (out.ag, out.dag)
            for d, v in zip(dst, vals):
                _put(d, s, v, on, into)
        return out

    def _sources(self):
        """(i, source, lanes) of the processes some lane carries: lanes None
        for all of them, else the indices of those with A != 0 (made once;
        A is not changed after construction)."""
        if self._on is None:
            self._on = []
            for i, s in enumerate(SOURCES):
                nz = np.flatnonzero(self.A[i])
                if len(nz):
                    self._on.append((i, s, None if len(nz) == self.lanes else nz))
        return self._on


@dataclass
class Sampled:
    """Each lane is a sample: every process is a sum over its whole grid with
    the lane's random phases; Z[s] = sqrt(2 S d) exp(i phi), (n_k, lanes)."""

    k: dict
    Z: dict
    p_seismic: dict
    fade_in: float = 0.0
    delays: np.ndarray | None = None  # arrival at every support (wave passage), s
    takes_out = True  # writes into a given Values (LaneExcitation's out)

    @property
    def lanes(self) -> int:
        return next(iter(self.Z.values())).shape[1]

    def __call__(self, t: float, x_axles: np.ndarray, speed: float,
                 out: Values | None = None) -> Values:
        """The Values at t; ``out``: Values (the shapes zeros gives) to write
        them into, returned."""
        into = out is not None
        out = _blank(out, len(x_axles), self.lanes, self.delays)
        for s, Z in self.Z.items():
            k = self.k[s]
            if s in TRACK:
                E = np.exp(1j * x_axles[:, None] * k[None, :])
                kv = (1j * k * speed)[:, None]
                vals = faded(t, self.fade_in, (E @ Z).real, (E @ (kv * Z)).real,
                             (E @ (kv**2 * Z)).real)
                for d, v in zip((out.r, out.dr, out.ddr), vals):
                    _put(d, s, v, into=into)
            else:
                # the sample shifted at support k: a(t - tau_k)
                ts = _arrival(t, self.delays)
                g = seismic.modulation(ts, self.p_seismic)
                gd = seismic.modulation_rate(ts, self.p_seismic)
                e = np.exp(1j * np.multiply.outer(ts, k))
                if self.delays is not None:
                    e = e[:, 0]  # (n_supports, n_k)
                _put(out.ag, s, g * (e @ Z).real, into=into)
                _put(out.dag, s, gd * (e @ Z).real + g * (e @ (1j * k[:, None] * Z)).real,
                     into=into)
        return out
