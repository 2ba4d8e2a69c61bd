"""The monolithic reference engine: the whole train as the port of the
coupled solver (models.coupled_solver), integrated in one process."""
from __future__ import annotations

import time as _time

import numpy as np

from .coupled_solver import CoupledSolver
from .excitation import LaneSet
from .recorder import Keep, Recorder, RunResult


class Monolithic(CoupledSolver):
    """The monolithic reference over a whole System (train + structure)."""

    def __init__(self, system, dt: float | None = None):
        super().__init__(system, system.train.port, system.train.car_types, dt)

    def run_lanes(self, lanes: LaneSet, gravity, out_every: int = 1, progress=None,
                  extremes: bool = True, t_from: float = 0.0,
                  keep: Keep | None = None) -> RunResult:
        """The engine interface: ``lanes`` a models.excitation.LaneSet,
        ``gravity`` (lanes,) 0/1; ``extremes``: track max/min over every step
        (else over the kept ones) from ``t_from`` (s) on; ``keep``: derived
        channels and a fine record as well (models.recorder.Keep)."""
        exc = lanes.excitation(self.sys.p, self.speed)
        return self.run(exc, gravity, out_every, progress=progress, extremes=extremes,
                        t_from=t_from, keep=keep)

    def run(self, excitation, gravity, out_every: int = 1, t_end: float | None = None,
            progress=None, extremes: bool = True, t_from: float = 0.0,
            keep: Keep | None = None) -> RunResult:
        """Integrate a batch: ``excitation`` (callable, see models.excitation)
        and ``gravity`` (lanes,) 0/1.  Lanes with gravity start from the
        static state; the others (pseudo-excitations) from rest."""
        t0 = _time.perf_counter()
        gravity = np.asarray(gravity, dtype=float)
        T = self.sys.duration if t_end is None else t_end
        n_steps = int(round(T / self.scheme.dt))
        st = self.begin(excitation, gravity)
        rec = Recorder(out_every, extremes, t_from, self.channels,
                       "reduce solver.dt or use solver.integrator = \"newmark\"", keep)
        rec.add(0, 0.0, self.outputs(0.0, st.X, st.V, st.A, st.ops, st.values, gravity))
        for n in range(n_steps):
            st = self.advance(st, excitation, gravity)
            if rec.wants(n + 1):
                rec.add(n + 1, st.t, self.outputs(st.t, st.X, st.V, st.A, st.ops,
                                                  st.values, gravity, rows=st.rows))
            if progress is not None:
                progress(n + 1, n_steps)
        return rec.result(self.channels, _time.perf_counter() - t0, n_steps)
