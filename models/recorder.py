"""What an engine run returns: the kept channel histories of a batch of lanes
and their running extremes (used by the monolithic and co-simulation
engines alike)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RunResult:
    """Channel histories of a batch of lanes."""

    time: np.ndarray  # (n_out,) output instants, s
    names: list
    units: list
    values: np.ndarray  # (n_channels, n_out, lanes), every ``out_every`` steps
    max: np.ndarray  # (n_channels, lanes) over every step
    min: np.ndarray
    wall: float
    steps: int
    fine_time: np.ndarray | None = None  # (n_fine,) instants of the fine record, s
    fine: np.ndarray | None = None  # (n_rows, n_fine, lanes) f4: the fine record


# A response beyond these is a run that blew up, not a train on a bridge
# (100 times the largest credible value: 1000 g, 10 m, 100 MN).
RUNAWAY = {"m/s^2": 1e4, "rad/s^2": 1e4, "m": 10.0, "rad": 10.0, "N": 1e8, "-": 1e3}


@dataclass(frozen=True)
class Keep:
    """What a run keeps beyond its channels' outputs and extremes: channels
    derived as linear combinations of them (appended after them, with
    extremes over the same outputs: a combination's extreme is not one of
    its parts'), and a fine record of some channels (derived ones counted
    after the engine's) every ``fine_every``-th output from the window's
    start on, in single precision: the pseudo responses of the running-safety
    criteria, whose crests the Gaussian sampling must see as often as MCM's
    extremes do (models.safety)."""

    derived: np.ndarray | None = None  # (n_derived, n_channels)
    fine_rows: tuple = ()
    fine_every: int = 0  # in solver steps at the engine interface, outputs in a Recorder


class Divergence(FloatingPointError):
    """A non-finite or runaway response; the message names channel and time."""


class Recorder:
    """Keeps every ``out_every``-th output and the running extremes of all
    from ``t_from`` on (the analysis window, models.analysis) (with
    ``extremes=False`` only the kept outputs are needed, and their extremes
    are those of the kept instants: pseudo-excitation lanes have no use for
    extremes, and the engines skip the outputs in between).  The extremes
    are over the outputs the engine hands over: every solver step of the
    monolithic engine, every communication step of the co-simulation.
    ``keep`` (Keep, its fine_every in outputs): derived channels and a fine
    record as well."""

    def __init__(self, out_every: int, extremes: bool = True, t_from: float = 0.0,
                 channels=None, hint: str = "reduce solver.dt", keep: Keep | None = None):
        self.every = out_every
        self.extremes = extremes
        self.t_from = t_from - 1e-9
        self.times, self.outs = [], []
        keep = keep or Keep()
        self.derived = None if keep.derived is None or not len(keep.derived) else keep.derived
        self.fine_rows, self.fine_every = np.asarray(keep.fine_rows, int), keep.fine_every
        self.fine_times, self.fine_outs = [], []
        self.max = self.min = None
        self.channels, self.hint = channels, hint
        self.limit = None if channels is None else \
            np.array([RUNAWAY.get(c.unit, np.inf) for c in channels])[:, None]

    def wants(self, n: int) -> bool:
        """Whether the output after step n is needed."""
        return self.extremes or n % self.every == 0 or \
            (self.fine_every > 0 and n % self.fine_every == 0)

    def add(self, n: int, t: float, y: np.ndarray) -> None:
        if not self.wants(n):
            return
        self.check(t, y)
        if self.derived is not None:
            y = np.concatenate([y, self.derived @ y])
        if t < self.t_from:
            pass
        elif self.max is None:
            self.max, self.min = y.copy(), y.copy()
        else:
            np.maximum(self.max, y, out=self.max)
            np.minimum(self.min, y, out=self.min)
        if n % self.every == 0:
            self.times.append(t)
            self.outs.append(y)
        if self.fine_every and n % self.fine_every == 0 and t >= self.t_from:
            self.fine_times.append(t)
            self.fine_outs.append(y[self.fine_rows].astype(np.float32))

    def check(self, t: float, y: np.ndarray) -> None:
        """Stop a run whose outputs are non-finite or beyond RUNAWAY."""
        bad = ~np.isfinite(y)
        if self.limit is not None:
            bad |= np.abs(y) > self.limit
        if not bad.any():
            return
        c, lane = np.unravel_index(int(np.argmax(bad)), bad.shape)
        name, unit = (self.channels[c].name, self.channels[c].unit) if self.channels \
            else (f"channel {c}", "")
        raise Divergence(f"the response diverged: {name} = {y[c, lane]:.3g} {unit} at "
                         f"t = {t:.4f} s (lane {lane}); {self.hint}")

    def result(self, channels, wall: float, steps: int) -> RunResult:
        fine = np.stack(self.fine_outs, axis=1) if self.fine_outs else None
        n_d = 0 if self.derived is None else len(self.derived)
        # the derived channels' names and units are the caller's (master.run.Plan)
        return RunResult(np.array(self.times),
                         [c.name for c in channels] + [f"derived_{i}" for i in range(n_d)],
                         [c.unit for c in channels] + [""] * n_d, np.stack(self.outs, axis=1),
                         self.max, self.min, wall, steps,
                         np.array(self.fine_times) if self.fine_every else None, fine)
