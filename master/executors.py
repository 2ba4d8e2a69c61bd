"""Where the batches of a run go: one interface, three implementations.

An executor runs ``BatchJob``s (master.batch) and yields each one's result
(what the results file stores) the moment it is finished, in whatever order
they finish; the caller (master.run.execute) writes it and moves the
progress bar, so an interrupted run keeps every batch already yielded.  One
executor may serve several runs (a sweep's cases: ``railquake sweep``
keeps its workers, or its Dask connection, from case to case).

* ``InProcess``: the batches one after the other in this process.  Ctrl-C
  only sets a flag, checked between the engine's steps: a
  KeyboardInterrupt raised inside an FMU call would reach the FMU as a
  failed step instead of stopping the run.
* ``ProcessPool``: a pool of spawned worker processes, one core each; a
  worker builds the engine of a job's scenario on its first job and keeps it
  (master.batch.run_job).  Ctrl-C reaches the parent only (the workers
  ignore SIGINT); on any failure the workers are terminated, not waited for.
* ``DaskCluster`` (master.dask_pool): the batches on a Dask scheduler.

Use an executor as a context manager: leaving it stops its workers (or
closes its connection).
"""
from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Iterator

from .batch import BatchJob, make_engine, run_batch, run_job
from .errors import Terminated


class Executor:
    """The interface: ``map`` the jobs of one run, ``close`` when done."""
    label = ""  # shown in the progress bar

    def map(self, jobs: list[BatchJob]) -> Iterator[tuple[BatchJob, dict]]:
        """(job, result) of every job, each as soon as it is finished."""
        raise NotImplementedError

    def close(self, failed: bool = False) -> None:
        """Free the workers; ``failed``: without waiting for them."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        self.close(failed=exc_type is not None)


class InProcess(Executor):
    """The batches in this process, one after the other (one engine per
    ``map``: the jobs of one run share it)."""

    def map(self, jobs):
        stop = []

        def on_signal(signum, _frame):
            stop.append(signum)

        def check(*_):
            if stop:  # at a step: never inside a unit's FMI call
                raise Terminated if stop[0] == signal.SIGTERM else KeyboardInterrupt

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            engine = None
            for job in jobs:
                check()
                if engine is None:
                    engine = make_engine(job.engine, job.params)
                yield job, run_batch(engine, job, progress=check)
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C


class ProcessPool(Executor):
    """``workers`` spawned processes (started at the first ``map``)."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = None
        self._before = set()  # child processes that are not the pool's

    def _start(self) -> ProcessPoolExecutor:
        if self._pool is None:
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core per worker
            os.environ.setdefault("OMP_NUM_THREADS", "1")
            self._before = set(multiprocessing.active_children())
            self._pool = ProcessPoolExecutor(self.workers,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_init_worker)
        return self._pool

    def map(self, jobs):
        pool = self._start()
        try:
            pending = {pool.submit(run_job, job): job for job in jobs}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    job = pending.pop(fut)
                    yield job, fut.result()
        except BaseException:  # Ctrl-C, a failed batch, or the caller stopped
            self.close(failed=True)
            raise

    def close(self, failed: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if failed:  # a worker in a long batch is not waited for
            for proc in set(multiprocessing.active_children()) - self._before:
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
        else:
            pool.shutdown()


def allowed_cores(requested: int) -> int:
    """The cores a run may use: the requested number (0: all), at most the
    machine's."""
    cores = os.cpu_count() or 1
    return max(1, min(requested or cores, cores))


def worker_count(requested: int, batches: int) -> int:
    """Processes: the cores a run may use, at most one per batch."""
    return max(1, min(allowed_cores(requested), batches))


def local(workers: int, batches: int) -> Executor:
    """This process for one worker, else a process pool (``workers``: 0 for
    all cores; ``batches``: the most any run will map)."""
    n = worker_count(workers, batches)
    return InProcess() if n == 1 else ProcessPool(n)
