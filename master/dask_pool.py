"""Batches on a Dask cluster: ``railquake run|sweep ... --dask ADDRESS``.

The client (this process) plans the batches and owns the results file, as
with the local process pool: ``DaskCluster``, an executor of
master.executors, submits every pending batch to the scheduler at
``ADDRESS`` and yields each result the moment it arrives, so an interrupted
client leaves a file that ``--resume`` completes, and a worker that dies has
its batch rerun elsewhere by the scheduler.  Each worker builds an engine
once per scenario and engine kind and keeps it for the batches that follow
(master.batch.run_job); the FMUs and the structure's modal reduction are
built into the worker's own cache (``RAILQUAKE_CACHE``, a shared folder if
the workers share a file system) on first use.

Trust: a Dask scheduler runs whatever its clients send (pickled functions).
Use TLS (``distributed.security.Security``) on anything beyond a private
network; docs/distributed.md.  Without ``--dask`` the local process pool
stays the default, and ``distributed`` is an optional dependency
(``pip install railquake[dask]``).
"""
from __future__ import annotations

from .batch import run_job
from .executors import Executor


def connect(address, security=None):
    """A distributed.Client on a scheduler address (or a Cluster object)."""
    try:
        # optional dependency (railquake[dask]): imported only when asked for
        from distributed import Client
    except ImportError:
        raise RuntimeError("--dask needs the 'distributed' package: pip install "
                           "'railquake[dask]'") from None
    return Client(address, security=security, set_as_default=False)


class DaskCluster(Executor):
    """The batches on the Dask scheduler at ``address`` (connected at the
    first ``map``, closed with the executor)."""
    label = " (dask)"

    def __init__(self, address, security=None):
        self.address, self.security = address, security
        self._client = None

    def map(self, jobs):
        # optional dependency, as in connect
        from distributed import as_completed

        if self._client is None:
            self._client = connect(self.address, self.security)
        client, futures = self._client, {}
        try:
            # a batch whose worker dies is rerun by the scheduler (its
            # allowed-failures); one that raises (a divergence) is not retried
            futures = {client.submit(run_job, job, pure=False): job for job in jobs}
            with client.as_current():  # as_completed looks for the current client
                for fut in as_completed(list(futures)):
                    yield futures[fut], fut.result()
        finally:
            client.cancel([f for f in futures if not f.done()])

    def close(self, failed: bool = False) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()
