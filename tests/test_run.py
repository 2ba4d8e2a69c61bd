"""`railquake run`: batches written as they finish, a killed run resumed equals
an uninterrupted one, a results file never mixes two runs, bad input."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master import results as results_mod
from railquake.master.results import OutputError, ResumeError, lock_holder, partial_path
from railquake.master.run import execute
from railquake.master.scenario import Scenario, to_toml
from test_trust import small, wait_for_first_batch

ROOT = Path(__file__).resolve().parent.parent


def scenario(extra=None) -> Scenario:
    """test_trust's small case in batches of 13 lanes: the mean and 36
    pseudo-excitations in 3 batches, the 6 samples in a fourth, so a run
    killed after two batches resumes a PEM and the MCM batch (a batch's
    fixed work is most of its time here: 8 lanes made 6 batches, no more
    kinds of them)."""
    p = small({("run", "lanes"): 13, **(extra or {})})
    return Scenario(None, to_toml(p), p)


def datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset)
                     and n != "raw/batch_seconds" else None)  # timings, not results
        out["@complete"] = f.attrs["complete"]
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "full.h5"
    execute(scenario(), "all", "monolithic", out, workers=1, progress=False)
    return out


def test_layout_and_completion(uninterrupted):
    with h5py.File(uninterrupted, "r") as f:
        assert f.attrs["complete"] and f.attrs["method"] == "all"
        assert f.attrs["engine"] == "monolithic" and f.attrs["version"]
        assert "[bridge]" in f.attrs["scenario"]
        n_t = len(f["time"])
        g = f["channels/girder_mid_vertical_acc"]
        assert g.attrs["units"] == "m/s^2"
        assert g.attrs["frame"] == "absolute"
        assert f["channels/girder_mid_vertical_disp"].attrs["frame"] == "relative"
        assert f.attrs["seismic_formulation"] in ("paper", "consistent")
        assert g["mean"].shape == g["sd"].shape == (n_t,)
        assert g["psd/total"].shape == (len(f["frequency_hz"]), n_t)
        for src in ("vertical", "alignment", "cross_level", "gauge", "seismic_y", "seismic_z"):
            assert g[f"psd/{src}"].shape == g["psd/total"].shape
        assert g.attrs["max_estimate"] > g.attrs["mean_max"]
        assert f["mcm/girder_mid_vertical_acc/max"].shape == (6,)
        assert f["mcm/girder_mid_vertical_acc/sd"].shape == (n_t,)


def test_killed_run_resumed_equals_uninterrupted(uninterrupted, tmp_path, monkeypatch):
    out = tmp_path / "killed.h5"
    real_write = results_mod.ResultsFile.write
    calls = {"n": 0}

    def write_then_die(self, index, res):
        real_write(self, index, res)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as Ctrl-C after two batches

    monkeypatch.setattr(results_mod.ResultsFile, "write", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        execute(scenario(), "all", "monolithic", out, workers=1, progress=False)
    monkeypatch.setattr(results_mod.ResultsFile, "write", real_write)
    assert not out.exists()  # --out appears only when the run is complete
    with h5py.File(partial_path(out), "r") as f:  # a valid file, marked incomplete
        assert not f.attrs["complete"]
        assert f["raw/done"][:].sum() == 2
    kept = partial_path(out).read_bytes()
    with pytest.raises(OutputError, match="keeps 2 of 4 finished batches.*--resume"):
        execute(scenario(), "all", "monolithic", out, workers=1, progress=False)  # forgot it
    assert partial_path(out).read_bytes() == kept and not out.exists()
    execute(scenario(), "all", "monolithic", out, workers=1, resume=True, progress=False)
    assert not partial_path(out).exists()
    a, b = datasets(uninterrupted), datasets(out)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_resume_refuses_another_scenario(uninterrupted, tmp_path):
    out = tmp_path / "other.h5"
    out.write_bytes(uninterrupted.read_bytes())
    with pytest.raises(ResumeError):
        execute(scenario({("seismic", "dbga"): 0.2}), "all", "monolithic", out,
                workers=1, resume=True, progress=False)


def test_rerun_without_resume_never_mixes(uninterrupted, tmp_path):
    out = tmp_path / "rerun.h5"
    out.write_bytes(uninterrupted.read_bytes())
    execute(scenario({("seismic", "dbga"): 0.3}), "pem", "monolithic", out, workers=1,
            progress=False)
    with h5py.File(out, "r") as f, h5py.File(uninterrupted, "r") as g:
        assert f.attrs["method"] == "pem" and "mcm" not in f
        assert f["raw/done"][:].all()
        # a fresh file: the earlier run's MCM data is gone, the SDs are new
        assert not np.allclose(f["channels/girder_mid_lateral_acc/sd"][:],
                               g["channels/girder_mid_lateral_acc/sd"][:])


def test_ctrl_c_through_the_cli_leaves_a_valid_file_and_resume_completes(tmp_path):
    """A real SIGINT to `railquake run` with a process pool: exit code 130, the
    file still opens with complete = false, --resume completes it."""
    toml = tmp_path / "small.toml"
    # 4 batches of 10 lanes (the mean and 36 pseudo-excitations) on 2 workers:
    # after the first one there is a round of batches left, far longer than the
    # poll below takes to see it (it was 8 batches: the resume's extra rounds
    # checked nothing more and took most of the test's time)
    toml.write_text(scenario({("run", "lanes"): 10}).text)
    out = tmp_path / "cli.h5"
    cmd = [sys.executable, "-m", "railquake.master", "run", str(toml), "--engine", "monolithic",
           "--method", "pem", "--workers", "2", "--out", str(out), "--quiet"]
    # SIGINT as in a user's shell: a child inherits an ignored SIGINT (from a
    # pool worker's set-up earlier in the test process), and Python then
    # installs no KeyboardInterrupt handler
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    wait_for_first_batch(proc, out, 300)
    assert proc.poll() is None, "the run ended before the first batch was seen"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "--resume" in err and len(err.strip().splitlines()) == 1, err
    with h5py.File(partial_path(out), "r") as f:
        assert not f.attrs["complete"]
    done = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with h5py.File(out, "r") as f:
        assert f.attrs["complete"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_stops_a_run_as_ctrl_c_does(tmp_path, workers):
    """SIGTERM (kill, a batch system's time limit) after the first batch, in
    this process (one worker: at a step, never inside a unit's call) and
    with a pool: exit code 143, one line with the --resume hint, the
    partial file valid with complete = false, no lock held."""
    toml = tmp_path / "small.toml"
    toml.write_text(scenario({("run", "lanes"): 10}).text)
    out = tmp_path / "term.h5"
    cmd = [sys.executable, "-m", "railquake.master", "run", str(toml), "--engine", "monolithic",
           "--method", "pem", "--workers", workers, "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    wait_for_first_batch(proc, out, 300)
    assert proc.poll() is None, "the run ended before the first batch was seen"
    proc.terminate()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    line = err.strip()
    assert len(line.splitlines()) == 1 and "terminated" in line and "--resume" in line, err
    with h5py.File(partial_path(out), "r") as f:
        assert not f.attrs["complete"]
    assert not out.exists() and lock_holder(out) is None


@pytest.mark.parametrize("text,key", [("[bridge]\nn_spanz = 3\n", "bridge.n_spanz"),
                                      ("[seismic]\ndbga = -1.0\n", "seismic.dbga"),
                                      ("[train]\nspeed_kmh = \"fast\"\n", "train.speed_kmh")])
def test_bad_scenario_exit_code_2_and_no_results_file(tmp_path, text, key):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    out = tmp_path / "bad.h5"
    r = subprocess.run([sys.executable, "-m", "railquake.master", "run", str(toml), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2
    assert key in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_resume_of_another_scenario_through_the_cli_is_exit_code_2(uninterrupted, tmp_path):
    toml = tmp_path / "other.toml"
    toml.write_text(scenario({("seismic", "dbga"): 0.25}).text)
    out = tmp_path / "other.h5"
    out.write_bytes(uninterrupted.read_bytes())
    r = subprocess.run([sys.executable, "-m", "railquake.master", "run", str(toml), "--engine",
                        "monolithic", "--method", "all", "--out", str(out), "--resume"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "different scenario" in r.stderr
    with h5py.File(out, "r") as f:  # untouched
        assert f.attrs["complete"]
    os.remove(out)
