"""One batch of a run, as every executor runs it (master.executors).

A batch is a group of lanes advanced together by one engine call: the mean
value (gravity only), pairs of PEM lanes (real and imaginary part of one
pseudo-excitation) or MCM samples.  ``BatchJob`` is everything a batch needs
to run anywhere (this process, a pool worker, a Dask worker): the batch, the
scenario's parameters, the engine's name, the output interval, the analysis
window's start and what the file expects back.  ``run_batch`` runs one on
an engine and reduces the result to what the results file stores.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from railquake.models import excitation as ex
from railquake.models import random_vibration as rv
from railquake.models.monolithic import Monolithic
from railquake.models.recorder import Keep
from railquake.models.system import System

from .cosim import CosimEngine
from .scenario import to_toml


@dataclass
class Batch:
    kind: str  # "mean", "pem" or "mcm"
    mean: bool  # carries the mean-value lane (first lane)
    pem: list = field(default_factory=list)  # PemLane, in (re, im) pairs
    pairs: tuple = (0, 0)  # range of pair indices
    samples: tuple = (0, 0)  # range of sample indices

    @property
    def lanes(self) -> int:
        return int(self.mean) + len(self.pem) + (self.samples[1] - self.samples[0])


@dataclass(frozen=True, eq=False)
class BatchJob:
    """The arguments of one batch, as one object (master.run.Plan.jobs)."""
    index: int  # the batch's row in the results file
    batch: Batch
    engine: str  # "cosim" or "monolithic"
    params: dict  # the resolved scenario
    out_every: int  # solver steps per stored instant (run.output_every)
    t_from: float = 0.0  # start of the analysis window (s): extremes from there on
    n_t: int | None = None  # output instants the results file expects
    derived: np.ndarray | None = None  # (n_d, n_channels) derived channels (models.safety)
    basis: tuple = ()  # channels whose pseudo responses are kept (models.safety)
    basis_every: int = 1  # solver steps per kept instant of those (safety.output_every)
    n_basis_t: int | None = None  # their kept instants the results file expects

    @property
    def engine_key(self) -> tuple:
        """What identifies the engine a job runs on (one per scenario and kind)."""
        return self.engine, to_toml(self.params)


def make_engine(name: str, p: dict):
    """The engine of a scenario: the monolithic reference or the FMUs."""
    if name == "monolithic":
        return Monolithic(System(p))
    return CosimEngine(p)


def lanes_of(batch: Batch):
    """The lanes (models.excitation.LaneSet) and gravity flags of a batch:
    [mean lane][PEM lanes][samples]."""
    n_mcm = batch.samples[1] - batch.samples[0]
    lanes = ex.LaneSet(int(batch.mean), list(batch.pem), range(*batch.samples))
    gravity = np.concatenate([np.ones(int(batch.mean)), np.zeros(len(batch.pem)),
                              np.ones(n_mcm)])
    return lanes, gravity


def run_batch(engine, job: BatchJob, progress=None) -> dict:
    """Run one batch on an engine and reduce it to what the file stores;
    extremes from job.t_from (the analysis window) on; job.n_t: the number
    of output instants the plan expects; job.derived: linear combinations
    appended as channels (pseudo responses are combined before they are
    squared; their extremes over every step, as the channels'); job.basis:
    channels whose pseudo responses are kept every job.basis_every steps
    (safety probabilities)."""
    batch, t_from = job.batch, job.t_from
    lanes, gravity = lanes_of(batch)
    # extremes over every step only where they are stored: the mean-value
    # run and the Monte Carlo samples (pseudo responses need none)
    extremes = batch.mean or batch.samples[1] > batch.samples[0]
    # the criteria's channels every basis_every steps, where there are pseudo responses
    fine = len(job.basis) > 0 and bool(batch.pem)
    keep = Keep(job.derived, fine_rows=tuple(job.basis) if fine else (),
                fine_every=job.basis_every if fine else 0)
    r = engine.run_lanes(lanes, gravity, out_every=job.out_every, extremes=extremes,
                         t_from=t_from, progress=progress, keep=keep)
    for got, want, what in ((r.values.shape[1], job.n_t, "run.output_every"),
                            (r.fine.shape[1] if fine else None, job.n_basis_t,
                             "safety.output_every")):
        if want is not None and got is not None and got != want:
            raise RuntimeError(f"the engine returned {got} instants, the results file has "
                               f"{want} (duration, solver.dt, cosim.step and {what} "
                               "disagree)")
    out, col = {"wall": r.wall, "lanes": len(gravity)}, 0
    kept = r.fine if fine else None  # (n_basis, n_fine, lanes)
    if batch.mean:
        out.update(mean=r.values[:, :, 0], mean_max=r.max[:, 0], mean_min=r.min[:, 0])
        if kept is not None:
            out["basis_mean"] = kept[:, :, 0]
        col = 1
    if batch.pem:
        v = r.values[:, :, col:col + len(batch.pem)]
        out["pem"] = np.transpose(rv.variance_contributions(v[:, :, 0::2], v[:, :, 1::2]),
                                  (0, 2, 1))
        out["pairs"] = batch.pairs
        if kept is not None:  # the pseudo responses themselves (re, im of each pair)
            out["basis"] = np.transpose(kept[:, :, col:col + len(batch.pem)], (0, 2, 1))
        col += len(batch.pem)
    if batch.samples[1] > batch.samples[0]:
        out["mcm"] = np.transpose(r.values[:, :, col:], (0, 2, 1)).astype("f4")
        out["mcm_max"], out["mcm_min"] = r.max[:, col:], r.min[:, col:]
        out["samples"] = batch.samples
    return out


# ------------------------------------------------------------------ workers
_ENGINES: dict = {}  # per worker process (pool or Dask): engine_key -> engine


def run_job(job: BatchJob) -> dict:
    """The task a worker process runs: one batch on the worker's engine for
    the job's scenario, built on its first job and kept for the ones that
    follow (one scenario at a time per worker: memory)."""
    key = job.engine_key
    if key not in _ENGINES:
        _ENGINES.clear()
        _ENGINES[key] = make_engine(job.engine, job.params)
    return run_batch(_ENGINES[key], job)
