"""Nothing lost, nothing false (issue 10): every defect found by trying the
tool as a new user, each now one line on stderr with the right exit code
(2 bad input, 130 interrupted, 1 otherwise), and a results file that a
failing run never damages."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master import executors
from railquake.master import run as run_mod
from railquake.master.cli import main
from railquake.master.results import OutputLock, partial_path
from railquake.master.scenario import load, to_toml
from railquake.models import excitation as ex
from railquake.models.monolithic import Monolithic
from railquake.models.recorder import Divergence
from railquake.models.system import System

ROOT = Path(__file__).resolve().parent.parent
SMALL = {("train", "n_trailers"): 0, ("bridge", "n_spans"): 2, ("pem", "n_irregularity"): 3,
         ("pem", "n_seismic"): 3, ("run", "lanes"): 8, ("mcm", "n_samples"): 6}


def small(extra=None) -> dict:
    p = load(ROOT / "scenarios" / "quick.toml").params
    for (sec, key), val in {**SMALL, **(extra or {})}.items():
        p[sec][key] = val
    return p


def write_small(path: Path, extra=None) -> Path:
    path.write_text(to_toml(small(extra)))
    return path


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def cli(capsys, *argv) -> tuple:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture
def precious(tmp_path) -> Path:
    """An existing results file a failing run must not touch."""
    out = tmp_path / "precious.h5"
    with h5py.File(out, "w") as f:
        f.attrs.update(complete=True, run_key="x" * 64)
    return out


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("text,key", [("[seismic]\ndbga = nan\n", "seismic.dbga"),
                                      ("[train]\nspeed_kmh = inf\n", "train.speed_kmh"),
                                      ("[solver]\nintegrator = \"wilson\"\ntheta = 1.0\n",
                                       "solver.theta"),
                                      ("[pem]\nsources = []\n", "pem.sources")])
def test_check_rejects_naming_the_key(tmp_path, capsys, text, key):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    rc, err = cli(capsys, "check", toml)
    assert rc == 2 and key in one_line(err)


def test_not_utf8_and_bom_are_named(tmp_path, capsys):
    latin = tmp_path / "latin.toml"
    latin.write_bytes("# Brücke\n[bridge]\nn_spans = 3\n".encode("latin-1"))
    rc, err = cli(capsys, "check", latin)
    assert rc == 2 and "not UTF-8" in one_line(err)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[bridge]\nn_spans = 3\n")
    rc, err = cli(capsys, "check", bom)
    assert rc == 2 and "byte-order mark (BOM)" in one_line(err)


def test_pem_without_any_source_on_is_refused(tmp_path, capsys, precious):
    toml = write_small(tmp_path / "s.toml", {("irregularity", "enabled"): False,
                                            ("seismic", "enabled"): False})
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--out", precious)
    assert rc == 2 and "no PEM source" in one_line(err)
    assert h5py.File(precious, "r").attrs["complete"]


def test_bad_workers_and_out_leave_the_existing_file(tmp_path, capsys, precious):
    toml = write_small(tmp_path / "s.toml")
    before = precious.read_bytes()
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--workers", -1,
                  "--out", precious)
    assert rc == 2 and "--workers" in one_line(err)
    assert precious.read_bytes() == before and not partial_path(precious).exists()
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--out", tmp_path)
    assert rc == 2 and "is a folder" in one_line(err)
    under_a_file = tmp_path / "s.toml" / "run.h5"  # its folder cannot be created
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--out", under_a_file)
    assert rc == 2 and "cannot create the folder" in one_line(err)


def test_workers_are_capped_at_the_cores():
    assert executors.worker_count(1000, 50) == (os.cpu_count() or 1)
    assert executors.worker_count(0, 1) == 1


def test_second_run_on_a_held_out_is_refused(tmp_path, capsys, precious):
    toml = write_small(tmp_path / "s.toml")
    before = precious.read_bytes()
    with OutputLock(precious):  # as a first run holding --out
        rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--out", precious)
    assert rc == 2 and f"pid {os.getpid()}" in one_line(err)
    assert precious.read_bytes() == before
    assert not precious.with_name(precious.name + ".lock").exists()


@pytest.mark.parametrize("content", [b"not hdf5 at all\n", None])
def test_resume_of_a_broken_file(tmp_path, capsys, precious, content):
    toml = write_small(tmp_path / "s.toml")
    out = tmp_path / "broken.h5"
    if content is None:  # a truncated HDF5 file
        out.write_bytes(precious.read_bytes()[:200])
    else:
        out.write_bytes(content)
    before = out.read_bytes()
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--resume", "--out", out)
    line = one_line(err)
    what = "damaged" if content is None else "not an HDF5 file"
    assert rc == 2 and what in line and "only a railquake results file" in line, err
    assert out.read_bytes() == before  # kept: not ours to replace


# ------------------------------------------------------------------ divergence
def test_a_diverging_engine_names_channel_and_time():
    """Wilson theta = 1.0 (below the stable 1.37, so only reachable past the
    scenario check) at dt = 0.02 s blows up; the engine stops at once."""
    p = small({("solver", "integrator"): "wilson", ("solver", "theta"): 1.0,
               ("solver", "dt"): 0.02, ("cosim", "step"): 0.02})
    with pytest.raises(Divergence) as e:
        Monolithic(System(p)).run_lanes(ex.LaneSet(1), np.ones(1))
    msg = str(e.value)
    assert "\n" not in msg and "_acc = " in msg and " at t = " in msg


def test_a_failed_run_is_one_line_and_damages_nothing(tmp_path, capsys, precious,
                                                      monkeypatch):
    toml = write_small(tmp_path / "s.toml")
    real = Monolithic.outputs
    calls = {"batches": 0}

    def run_away(self, t, *a, **k):  # the second batch blows up at t = 0.3 s
        y = real(self, t, *a, **k)
        return y * 1e30 if calls["batches"] >= 1 and t > 0.3 else y

    real_write = run_mod.ResultsFile.write

    def count(self, i, res):
        real_write(self, i, res)
        calls["batches"] += 1

    monkeypatch.setattr(Monolithic, "outputs", run_away)
    monkeypatch.setattr(run_mod.ResultsFile, "write", count)
    before = precious.read_bytes()
    rc, err = cli(capsys, "run", toml, "--engine", "monolithic", "--workers", 1, "--quiet",
                  "--out", precious)
    line = one_line(err)
    assert rc == 1 and "diverged" in line and "t = 0.30" in line and "--resume" in line
    assert precious.read_bytes() == before
    with h5py.File(partial_path(precious), "r") as f:
        assert not f.attrs["complete"] and f["raw/done"][:].sum() == 1


# ------------------------------------------------------------------ report
def test_report_refuses_diverged_and_in_progress_files(tmp_path, capsys):
    from test_report import make_results

    bad = make_results(tmp_path / "diverged.h5")
    with h5py.File(bad, "a") as f:
        f["channels/girder_mid_vertical_acc/sd"][3] = np.inf
    rc, err = cli(capsys, "report", bad)
    assert rc == 2 and "diverged" in one_line(err)
    busy = make_results(tmp_path / "busy.h5", complete=False)
    with OutputLock(busy):
        rc, err = cli(capsys, "report", busy)
    assert rc == 2 and "is writing this file" in one_line(err)


# ------------------------------------------------------------------ FMU cache
def test_a_corrupt_cached_fmu_is_rebuilt(tmp_path, monkeypatch):
    from pythonfmu import FmuBuilder

    from railquake.fmus import build

    def fake_build(script, dest, **_):  # stands in for pythonfmu (seconds saved)
        return _small_fmu(dest, "resources/model.py", "x = 1\n" * 1000)

    monkeypatch.setattr(FmuBuilder, "build_FMU", staticmethod(fake_build))
    logs = []
    fmu = build.build_unit("excitation", "", 1, tmp_path, log=logs.append)
    assert build.check_fmu(fmu) is None
    data = bytearray(fmu.read_bytes())
    data[60] ^= 0xFF  # one flipped byte inside the archive
    fmu.write_bytes(bytes(data))
    assert build.check_fmu(fmu) is not None
    again = build.build_unit("excitation", "", 1, tmp_path, log=logs.append)
    assert again == fmu and build.check_fmu(fmu) is None
    assert logs[-1].startswith("rebuilding")
    fmu.write_bytes(b"PK\x03\x04 truncated")
    assert "zip" in build.check_fmu(fmu)


def _small_fmu(dest, member: str, text: str) -> Path:
    """A zip standing in for the FMU pythonfmu would build into ``dest``."""
    Path(dest).mkdir(parents=True, exist_ok=True)
    fmu = Path(dest) / "unit.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr(member, text)
    return fmu


def test_two_builders_of_one_unit_build_it_once(tmp_path, monkeypatch):
    """Two runs (or test workers) that need the same unit at the same time:
    the second waits for the first's build and uses it, so the unit is built
    once and its recorded SHA-256 is the one of the file in the cache."""
    import threading

    from pythonfmu import FmuBuilder

    from railquake.fmus import build

    calls = []

    def slow_build(script, dest, **_):  # stands in for pythonfmu, slowly
        calls.append(threading.get_ident())
        time.sleep(0.5)
        return _small_fmu(dest, "resources/who.txt", str(threading.get_ident()))

    monkeypatch.setattr(FmuBuilder, "build_FMU", staticmethod(slow_build))
    paths = []
    workers = [threading.Thread(target=lambda: paths.append(
        build.build_unit("excitation", "", 1, tmp_path))) for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(calls) == 1 and len(paths) == 2 and paths[0] == paths[1]
    assert build.check_fmu(paths[0]) is None


def wait_for_first_batch(proc, out, timeout: float) -> None:
    """Poll the partial file of a `railquake run` child writing ``out`` until
    a batch of it is finished, the child ends, or ``timeout`` seconds pass."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        try:
            with h5py.File(partial_path(out), "r", locking=False) as f:
                if f["raw/done"][:].any():
                    return
        except (OSError, KeyError):
            pass


# ------------------------------------------------------------------ cosim
def test_cosim_coarse_step_and_ctrl_c_with_one_worker(tmp_path):
    """cosim.step = 0.01 s with output_every = 10 runs (the output instants
    follow the communication step); Ctrl-C with --workers 1 after the first
    batch: exit code 130, one line with the --resume hint; --resume ends it."""
    # two batches of 20 lanes (the mean and 36 pseudo-excitations): the second
    # runs while the first is seen, the resume ends it (five batches of 8 lanes
    # made the resume four batches long, nothing more checked)
    toml = write_small(tmp_path / "c.toml", {("cosim", "step"): 0.01,
                                            ("run", "output_every"): 10,
                                            ("run", "lanes"): 20})
    out = tmp_path / "c.h5"
    cmd = [sys.executable, "-m", "railquake.master", "run", str(toml), "--method", "pem",
           "--workers", "1", "--quiet", "--out", str(out)]
    # SIGINT as in a user's shell: a child inherits an ignored SIGINT (from a
    # pool worker's set-up earlier in the test process), and Python then
    # installs no KeyboardInterrupt handler
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    wait_for_first_batch(proc, out, 600)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "interrupted" in one_line(err) and "--resume" in err
    done = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with h5py.File(out, "r") as f:
        assert f.attrs["complete"] and np.isfinite(f["channels/girder_mid_vertical_acc/sd"]).all()
        t = f["time"][:]
        assert np.allclose(np.diff(t), 0.01)
