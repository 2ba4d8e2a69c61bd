"""`--dask`: the batches on a Dask cluster (a LocalCluster of 2 worker
processes) give the same file as the local run, an interrupted client
leaves a file that --resume completes on the cluster, and a killed worker
loses nothing."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from railquake.master import results as results_mod  # noqa: E402
from railquake.master.run import execute  # noqa: E402
from railquake.master.scenario import load  # noqa: E402

TINY = Path(__file__).resolve().parent / "data" / "tiny.toml"


def datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset)
                     and n != "raw/batch_seconds" else None)  # timings, not results
        out["@complete"] = bool(f.attrs["complete"])
    return out


def same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        if np.asarray(a[k]).dtype.kind == "f":
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=0, err_msg=k)
        else:
            assert np.array_equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "local.h5"
    execute(load(TINY), "all", "monolithic", out, workers=1, progress=False)
    return datasets(out)


def test_dask_run_equals_the_local_run(cluster, local, tmp_path):
    out = tmp_path / "dask.h5"
    execute(load(TINY), "all", "monolithic", out, progress=False,
            dask=cluster.scheduler_address)
    d = datasets(out)
    assert d["@complete"] and len(d["raw/done"]) >= 3  # several batches went out
    same(d, local)


def test_interrupted_client_resumes_on_the_cluster(cluster, local, tmp_path, monkeypatch):
    out = tmp_path / "cut.h5"
    real = results_mod.ResultsFile.write

    def write_once_then_stop(self, index, res):
        real(self, index, res)
        raise KeyboardInterrupt  # the client is stopped after its first batch

    monkeypatch.setattr(results_mod.ResultsFile, "write", write_once_then_stop)
    with pytest.raises(KeyboardInterrupt):
        execute(load(TINY), "all", "monolithic", out, progress=False,
                dask=cluster.scheduler_address)
    monkeypatch.setattr(results_mod.ResultsFile, "write", real)
    assert not out.exists()  # the run writes next to --out until it is complete
    with h5py.File(results_mod.partial_path(out), "r") as f:
        assert not f.attrs["complete"] and f["raw/done"][:].sum() == 1
    execute(load(TINY), "all", "monolithic", out, resume=True, progress=False,
            dask=cluster.scheduler_address)
    same(datasets(out), local)


def test_a_killed_worker_loses_nothing(cluster, local, tmp_path, monkeypatch):
    """A worker process killed while the run goes on: the scheduler reruns
    its batch elsewhere (the nanny restarts the worker) and the file equals
    the local run."""
    import os

    real = results_mod.ResultsFile.write
    killed = []

    def write_then_kill(self, index, res):
        real(self, index, res)
        if not killed:  # after the first batch: kill every worker busy with another
            with distributed.Client(cluster.scheduler_address, set_as_default=False) as c:
                busy = [w for w, tasks in c.processing().items() if tasks]
                c.run(os._exit, 1, workers=busy[:1], on_error="ignore")
                killed.extend(busy[:1])

    monkeypatch.setattr(results_mod.ResultsFile, "write", write_then_kill)
    out = tmp_path / "killed.h5"
    execute(load(TINY), "all", "monolithic", out, progress=False,
            dask=cluster.scheduler_address)
    assert killed, "no worker was busy when the first batch came back"
    same(datasets(out), local)


def test_run_dask_key_sends_the_batches_and_keeps_the_run_identity(cluster, local, tmp_path,
                                                                    monkeypatch):
    """``[run] dask`` in the scenario does what --dask does, and a run
    started on the local pool resumes on the cluster: where a run goes is
    not part of its identity (results.run_key)."""
    from railquake.master import executors

    text = TINY.read_text()
    here = tmp_path / "case.toml"
    here.write_text(text)
    there = tmp_path / "there" / "case.toml"  # same name: the results' scenario name
    there.parent.mkdir()
    there.write_text(text.replace("[run]\n", f'[run]\ndask = "{cluster.scheduler_address}"\n'))
    assert load(there).params["run"]["dask"] == cluster.scheduler_address
    assert results_mod.run_key(load(here).text, "all", "monolithic") == \
        results_mod.run_key(load(there).text, "all", "monolithic")

    out = tmp_path / "moved.h5"
    real = results_mod.ResultsFile.write

    def write_once_then_stop(self, index, res):
        real(self, index, res)
        raise KeyboardInterrupt

    monkeypatch.setattr(results_mod.ResultsFile, "write", write_once_then_stop)
    with pytest.raises(KeyboardInterrupt):
        execute(load(here), "all", "monolithic", out, workers=1, progress=False)
    monkeypatch.setattr(results_mod.ResultsFile, "write", real)

    def no_local_pool(*a, **k):
        raise AssertionError("[run] dask is set: the local pool must not run")

    monkeypatch.setattr(executors.InProcess, "map", no_local_pool)
    monkeypatch.setattr(executors.ProcessPool, "map", no_local_pool)
    execute(load(there), "all", "monolithic", out, resume=True, progress=False)
    same(datasets(out), local)


def test_a_bad_run_dask_address_is_one_line(tmp_path):
    from railquake.models.parameters import ParameterError, resolve

    with pytest.raises(ParameterError, match=r"run\.dask"):
        resolve({"run": {"dask": "localhost 8786"}})
