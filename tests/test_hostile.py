"""Hostile input, second round (issue 25): every command, given a damaged
file, an unusable --out or a closed stdout, answers with one line on stderr
and the exit code of master.errors (2 bad input, 1 failure, 130
interrupted, 0 for a reader that went away), never a traceback, and leaves
what is at its --out as it was.  Tiny cases only: nothing here runs a
simulation longer than a few steps."""
from __future__ import annotations

import contextlib
import io
import os
import re
import socket
import stat
import subprocess
import sys
import threading
import time
import tomllib
import zipfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import pytest
import tomli_w

from railquake.master import errors, run
from railquake.master.cli import main
from railquake.master.outpath import InputError
from railquake.master.preflight import validate
from railquake.master.report import ReportError
from railquake.master.results import OutputError, OutputLock, ResumeError
from railquake.master.scenario import load
from railquake.models.parameters import DEFAULTS, ParameterError, resolve
from test_report import make_results
from test_trust import cli, one_line

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "quick.toml"


@pytest.fixture
def results(tmp_path) -> Path:
    """A small complete results file (the final layout, no run needed)."""
    return make_results(tmp_path / "ok.h5") or tmp_path / "ok.h5"


# ------------------------------------------------------------------ --out
def _made(p: Path, make) -> Path:
    make(p)
    return p


def _file(tmp):
    return _made(tmp / "notes.txt", lambda p: p.write_text("mine\n"))


def _folder(tmp):
    return _made(tmp / "folder", Path.mkdir)


def _under_a_file(tmp):
    return _file(tmp) / "x.h5"


BAD_OUT = {"fifo": lambda tmp: _made(tmp / "fifo", os.mkfifo),
           "devnull_link": lambda tmp: _made(tmp / "null", lambda p: p.symlink_to("/dev/null")),
           "dangling": lambda tmp: _made(tmp / "dangling",
                                         lambda p: p.symlink_to(tmp / "nowhere")),
           "under_a_file": _under_a_file, "empty": lambda tmp: ""}


def _argv(command: str, results: Path) -> list:
    return {"run": ["run", QUICK, "--engine", "monolithic", "--method", "mean"],
            "ssd": ["ssd", QUICK],
            "report": ["report", results],
            "compare": ["compare", results, results, "--no-plots"],
            "sweep": ["sweep", QUICK, "--set", "train.speed_kmh=200,300"],
            "build-fmus": ["build-fmus"],
            "build-fmus --system": ["build-fmus", "--system", "--scenario", QUICK]}[command]


FILE_COMMANDS = ("run", "ssd")
FOLDER_COMMANDS = ("report", "compare", "sweep", "build-fmus", "build-fmus --system")


def _snapshot(p: Path):
    if p == Path("") or not os.path.lexists(p):
        return None
    st = os.lstat(p)
    link = os.readlink(p) if stat.S_ISLNK(st.st_mode) else None
    data = p.read_bytes() if stat.S_ISREG(st.st_mode) else None
    return stat.S_IFMT(st.st_mode), link, data, sorted(os.listdir(p)) if p.is_dir() else None


@pytest.mark.parametrize("kind", [*BAD_OUT, "wrong_kind"])
@pytest.mark.parametrize("command", FILE_COMMANDS + FOLDER_COMMANDS)
def test_unusable_out_is_one_line_exit_2_and_untouched(tmp_path, capsys, results, command,
                                                       kind):
    """A FIFO, a symlink to a device or to nothing, a path under a file, an
    empty --out, and a folder where a file is written (or a file where a
    folder is): one line naming --out, exit 2, the thing at the path as it
    was, and nothing built or run."""
    if kind == "wrong_kind":
        out = _folder(tmp_path) if command in FILE_COMMANDS else _file(tmp_path)
    else:
        out = BAD_OUT[kind](tmp_path)
    before = _snapshot(Path(out)), _snapshot(Path(out).parent) if out else None
    rc, err = cli(capsys, *_argv(command, results), f"--out={out}")
    assert rc == 2 and "--out" in one_line(err), err
    assert (_snapshot(Path(out)), _snapshot(Path(out).parent) if out else None) == before


@pytest.mark.parametrize("out", [".", "/"])
@pytest.mark.parametrize("command", FILE_COMMANDS)
def test_a_folder_without_a_name_as_out_is_one_line(tmp_path, capsys, monkeypatch, results,
                                                    command, out):
    """--out . or / where a file is written: a folder, one line, exit 2 (it
    was exit 1 with Python's words for a path without a name)."""
    monkeypatch.chdir(tmp_path)
    before = sorted(os.listdir(tmp_path))
    rc, err = cli(capsys, *_argv(command, results), f"--out={out}")
    assert rc == 2 and "--out" in one_line(err) and "is a folder" in one_line(err), err
    assert sorted(os.listdir(tmp_path)) == before


def _foreign_hdf5(tmp):
    import h5py

    with h5py.File(tmp / "mine.h5", "w") as f:
        f["data"] = [1.0, 2.0]
    return tmp / "mine.h5"


def _foreign_zip(tmp):
    with zipfile.ZipFile(tmp / "mine.ssp", "w") as z:
        z.writestr("notes.txt", "mine")
    return tmp / "mine.ssp"


def _scenario_copy(tmp):
    return _made(tmp / "q.toml", lambda p: p.write_bytes(QUICK.read_bytes()))


@pytest.mark.parametrize("make", [_scenario_copy, _file, _foreign_hdf5, _foreign_zip])
@pytest.mark.parametrize("command", FILE_COMMANDS)
def test_a_file_the_command_did_not_write_is_not_replaced(tmp_path, capsys, command, make):
    """run and ssd replace only a file of their own kind: the scenario given
    as --out by mistake, a user's text, HDF5 or zip file is one line naming
    --out, exit 2, and kept byte for byte (it was replaced before)."""
    out = make(tmp_path)
    before = out.read_bytes()
    argv = _argv(command, tmp_path / "unused.h5")
    if make is _scenario_copy:
        argv = [argv[0], out, *argv[2:]]  # the scenario is the --out itself
    rc, err = cli(capsys, *argv, f"--out={out}")
    line = one_line(err)
    assert rc == 2 and "--out" in line and "only" in line and str(out) in line, err
    assert out.read_bytes() == before


@pytest.mark.parametrize("command, name", [("report", "summary.md"), ("compare", "compare.md"),
                                           ("compare", "compare.csv")])
def test_a_users_file_in_an_out_folder_is_not_replaced(tmp_path, capsys, results, command,
                                                       name):
    """A folder command does not write over a file of the user's with the
    generic name of one of its own (one line naming --out and the file,
    exit 2, kept); into a folder of its own it writes again."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / name).write_text("my notes\n")
    rc, err = cli(capsys, *_argv(command, results), f"--out={folder}")
    assert rc == 2 and "--out" in one_line(err) and name in one_line(err), err
    assert (folder / name).read_text() == "my notes\n"
    ours = tmp_path / "ours"
    for _ in range(2):
        rc, err = cli(capsys, *_argv(command, results), f"--out={ours}")
        assert rc == 0, err


def test_build_fmus_keeps_a_users_file_of_an_fmu_or_ssp_name(tmp_path, capsys):
    """build-fmus writes over <Unit>.fmu, <scenario>.ssp and the system FMU
    only if they are zip archives (what it wrote before); a user's file of
    such a name is one line naming it, exit 2, and kept."""
    from railquake.master.build_fmus import _not_a_users

    mine = tmp_path / "quick_system.fmu"
    mine.write_text("mine\n")
    rc, err = cli(capsys, "build-fmus", "--system", "--scenario", QUICK, f"--out={tmp_path}")
    assert rc == 2 and "quick_system.fmu" in one_line(err), err
    assert mine.read_text() == "mine\n"
    (tmp_path / "TrainVehicle.fmu").write_text("mine\n")
    with pytest.raises(InputError, match="TrainVehicle.fmu"):
        _not_a_users(tmp_path, ["TrainVehicle.fmu"], "quick.ssp")
    (tmp_path / "quick.ssp").write_text("mine\n")
    with pytest.raises(InputError, match="quick.ssp"):
        _not_a_users(tmp_path, [], "quick.ssp")
    for name in ("TrainVehicle.fmu", "quick.ssp"):  # ours (zip archives): replaced
        (tmp_path / name).unlink()
        with zipfile.ZipFile(tmp_path / name, "w") as z:
            z.writestr("SystemStructure.ssd" if name.endswith(".ssp") else "modelDescription.xml",
                       "<x/>")
    _not_a_users(tmp_path, ["TrainVehicle.fmu"], "quick.ssp")


def test_a_disk_without_room_is_refused_before_any_work(tmp_path, capsys, monkeypatch,
                                                         results):
    """A file system with less room than the results need: one line naming
    --out and both sizes, exit 2, before any batch; the file there kept and
    no partial file left (a disk that fills mid-run fails at its end, after
    the work, and HDF5 does not recover from a failed write)."""
    import shutil as shutil_mod

    from railquake.master import results as results_mod

    out = tmp_path / "r.h5"
    out.write_bytes(results.read_bytes())
    free = shutil_mod.disk_usage(tmp_path)._replace(free=10 * 2**20)
    monkeypatch.setattr(results_mod.shutil, "disk_usage", lambda _p: free)
    monkeypatch.setattr(run, "prepare_engine", lambda *a, **k: pytest.fail("work started"))
    rc, err = cli(capsys, "run", QUICK, "--engine", "monolithic", "--method", "pem",
                  f"--out={out}")
    line = one_line(err)
    assert rc == 2 and "--out" in line and "10 MB free" in line and "need about" in line, err
    assert out.read_bytes() == results.read_bytes()
    assert not (tmp_path / "r.h5.partial").exists()


def test_a_failed_close_is_retried_and_the_process_ends_without_freeing_it(monkeypatch):
    """A results file whose close fails (its flush on a full disk) is closed
    again and remembered; the command's process then ends at once with its
    exit code (HDF5 crashed freeing that file's objects at the exit: a
    segmentation fault after the one line, measured on a full tmpfs)."""
    from railquake.master import cli as cli_mod
    from railquake.master import results as results_mod

    monkeypatch.setattr(results_mod, "_UNCLEAN", [])
    calls = []

    class Failing:
        def close(self):
            calls.append(1)
            if len(calls) == 1:
                raise OSError(28, "No space left on device")

    rf = results_mod.ResultsFile.__new__(results_mod.ResultsFile)
    rf.f, rf.path = Failing(), Path("r.h5.partial")
    rf.close_failed()
    assert calls == [1, 1] and results_mod.left_unclean()

    class Ended(Exception):
        pass

    def ended(code):
        raise Ended(code)

    monkeypatch.setattr(cli_mod, "main", lambda: 1)
    monkeypatch.setattr(cli_mod.os, "_exit", ended)
    with pytest.raises(Ended) as e:
        cli_mod.entry()
    assert e.value.args == (1,)
    monkeypatch.setattr(results_mod, "_UNCLEAN", [])
    with pytest.raises(SystemExit) as e:  # a clean process ends as usual
        cli_mod.entry()
    assert e.value.code == 1


def test_a_results_file_or_ssp_archive_is_replaceable(tmp_path, results):
    """What run and ssd write, they may replace (a rerun into one file)."""
    from railquake.master import results as results_mod
    from railquake.master.ssp import not_ssp

    results_mod.check_out(results)  # no error
    assert results_mod.not_results(results) is None
    with zipfile.ZipFile(tmp_path / "s.ssp", "w") as z:
        z.writestr("SystemStructure.ssd", "<ssd/>")
    assert not_ssp(tmp_path / "s.ssp") is None
    assert not_ssp(_foreign_zip(tmp_path)) is not None


def test_a_stale_lock_or_partial_that_is_not_a_file_is_refused(tmp_path, capsys):
    """The partial file written next to --out must be a file too: a FIFO
    there would block the run (h5py opening it) instead of failing."""
    out = tmp_path / "r.h5"
    os.mkfifo(tmp_path / "r.h5.partial")
    rc, err = cli(capsys, "run", QUICK, "--engine", "monolithic", "--out", out)
    assert rc == 2 and "r.h5.partial" in one_line(err)
    assert stat.S_ISFIFO(os.lstat(tmp_path / "r.h5.partial").st_mode)


# ------------------------------------------------------------------ damaged files
def _garbage(path: Path) -> Path:
    path.write_bytes(b"\x00\xff garbage \x89PNG" * 50)
    return path


def _truncated(src: Path, dest: Path) -> Path:
    data = src.read_bytes()
    dest.write_bytes(data[: len(data) // 3])
    return dest


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_damaged_results_file_is_named_as_damaged(tmp_path, capsys, results, damage):
    """report, compare and run --resume say what is true of a damaged file
    (a truncated HDF5 file is damaged, not in use: its error message says
    "superblock", which has "lock" in it), one line, exit 2, and --resume
    does not suggest --resume again."""
    bad = _garbage(tmp_path / "bad.h5") if damage == "garbage" else \
        _truncated(results, tmp_path / "bad.h5")
    word = "not an HDF5 file" if damage == "garbage" else "damaged"
    for argv in (["report", bad], ["compare", results, bad, "--no-plots"],
                 ["run", QUICK, "--engine", "monolithic", "--resume", "--out", bad]):
        rc, err = cli(capsys, *argv)
        line = one_line(err)
        assert rc == 2 and word in line and str(bad) in line, (argv, err)
        assert "in use" not in line and "writing" not in line
        if argv[0] == "run":  # not replaced, and no --resume suggested
            assert "remove the file first" in line and "continue with" not in line
    assert bad.exists()


def test_stale_lock_is_not_in_use_and_a_live_one_is(tmp_path, capsys):
    """An unfinished file with a lock file that no process holds (a killed
    run) is unfinished; with a live holder it is in use, naming its pid."""
    part = make_results(tmp_path / "r.h5.partial", complete=False) or tmp_path / "r.h5.partial"
    (tmp_path / "r.h5.lock").write_text("999999")  # left by a SIGKILLed run
    rc, err = cli(capsys, "report", part)
    assert rc == 2 and "unfinished" in one_line(err)
    with OutputLock(tmp_path / "r.h5"):
        rc, err = cli(capsys, "report", part)
    assert rc == 2 and f"pid {os.getpid()}" in one_line(err) and "in use" in err


@pytest.mark.parametrize("command", ["check", "run", "modes", "ssd", "sweep",
                                     "build-fmus --scenario"])
@pytest.mark.parametrize("damage", ["garbage", "truncated", "missing"])
def test_damaged_scenario_every_command(tmp_path, capsys, command, damage):
    """A scenario that is not TOML, cut in the middle of a table, or
    absent: every command that reads one answers in one line, exit 2."""
    toml = tmp_path / "s.toml"
    if damage == "garbage":
        _garbage(toml)
    elif damage == "truncated":
        toml.write_text("[train]\nspeed_kmh = 300.0\n[bridge\nn_sp")
    argv = {"check": ["check", toml], "run": ["run", toml, "--out", tmp_path / "o.h5"],
            "modes": ["modes", toml], "ssd": ["ssd", toml, "--out", tmp_path / "o.ssp"],
            "sweep": ["sweep", toml, "--set", "train.speed_kmh=200,300", "--out",
                      tmp_path / "sw"],
            "build-fmus --scenario": ["build-fmus", "--scenario", toml, "--out",
                                      tmp_path / "fm"]}[command]
    rc, err = cli(capsys, *argv)
    assert rc == 2 and str(toml) in one_line(err), err


@pytest.mark.parametrize("argv", [["sweep", QUICK, "--set", "train.speed_kmh=200:300:nan"],
                                  ["sweep", QUICK, "--set", "train.speed_kmh=inf:300:10"],
                                  ["build-fmus", "--lanes", "0"],
                                  ["build-fmus", "--system", "--lanes", "0"],
                                  ["run", QUICK, "--workers", "-1"],
                                  ["run", QUICK, "--workers", "many"],
                                  ["frobnicate"]])
def test_bad_options_one_line_exit_2(capsys, tmp_path, argv):
    rc, err = cli(capsys, *argv, *(["--out", tmp_path / "o"] if argv[0] != "frobnicate"
                                   else []))
    assert rc == 2, err
    one_line(err)


# ------------------------------------------------------------------ --dask
def _http_server():
    """A local server that answers every connection the way an HTTP server
    does (a Dask dashboard, a proxy): not Dask's protocol."""
    srv = socket.create_server(("127.0.0.1", 0))

    def serve():
        with contextlib.suppress(OSError):
            while True:
                c, _ = srv.accept()
                with c:
                    c.sendall(b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n")
    threading.Thread(target=serve, daemon=True).start()
    return srv


def _refusing_port() -> int:
    with socket.create_server(("127.0.0.1", 0)) as s:
        return s.getsockname()[1]  # closed: nothing listens there now


@pytest.mark.parametrize("where", ["http", "refused"])
def test_a_dask_address_where_no_scheduler_answers_is_one_line_at_once(tmp_path, capsys,
                                                                       where):
    """A well-formed --dask address where nothing, or something other than a
    Dask scheduler, answers: one line naming the address, exit 1, well
    before distributed's own connect timeout (30 s), no file written."""
    srv = _http_server() if where == "http" else None
    port = srv.getsockname()[1] if srv else _refusing_port()
    address = f"tcp://127.0.0.1:{port}"
    t0 = time.monotonic()
    try:
        rc, err = cli(capsys, "run", ROOT / "tests" / "data" / "tiny.toml", "--method", "mean",
                      "--engine", "monolithic", "--quiet", "--dask", address,
                      "--out", tmp_path / "d.h5")
    finally:
        if srv:
            srv.close()
    assert rc == 1 and address in one_line(err) and "Dask" in err, err
    assert time.monotonic() - t0 < 25 and not os.listdir(tmp_path)


# ------------------------------------------------------------------ closed stdout
def _closed_stdout(argv, cwd) -> subprocess.CompletedProcess:
    """The command with its stdout a pipe nobody reads (``| head -0``)."""
    r, w = os.pipe()
    os.close(r)
    try:
        return subprocess.run([sys.executable, "-m", "railquake.master", *map(str, argv)],
                              stdout=w, stderr=subprocess.PIPE, text=True, cwd=cwd,
                              timeout=300)
    finally:
        os.close(w)


def test_closed_stdout_is_not_a_failure(tmp_path, results):
    """`railquake ... | head -1`: the reader went away; the work is done
    anyway, exit 0, nothing on stderr (no BrokenPipeError).  Every command
    that writes to stdout: check, compare, report, run, sweep, modes, ssd,
    build-fmus (and --system)."""
    tiny = ROOT / "tests" / "data" / "tiny.toml"
    for argv in (["check", QUICK], ["compare", results, results, "--no-plots", "--out",
                                    tmp_path / "cmp"],
                 ["report", results, "--out", tmp_path / "rep"],
                 ["run", tiny, "--method", "mean", "--engine", "monolithic", "--quiet",
                  "--out", tmp_path / "run.h5"],
                 ["sweep", tiny, "--method", "mean", "--engine", "monolithic", "--quiet",
                  "--set", "train.speed_kmh=250,300", "--out", tmp_path / "sw"],
                 ["modes", tiny], ["ssd", tiny, "--out", tmp_path / "tiny.ssp"],
                 ["build-fmus", "--scenario", tiny, "--out", tmp_path / "fmus"],
                 ["build-fmus", "--system", "--scenario", tiny, "--out", tmp_path / "sys"]):
        p = _closed_stdout(argv, tmp_path)
        assert p.returncode == 0 and p.stderr == "", (argv, p.stderr)
    assert (tmp_path / "cmp" / "compare.csv").exists()
    assert (tmp_path / "rep" / "summary.md").exists() and (tmp_path / "run.h5").exists()
    assert len(list((tmp_path / "sw").glob("*.h5"))) == 2
    assert (tmp_path / "tiny.ssp").exists() and len(list((tmp_path / "fmus").glob("*.fmu"))) == 3
    assert len(list((tmp_path / "sys").glob("*.fmu"))) == 1


def test_exit_code_table():
    """The one table (master.errors): each class of error to its code."""
    for e in (ParameterError("k"), InputError("x"), OutputError("o"), ResumeError("r"),
              ReportError("f")):
        assert errors.exit_code(e) == errors.BAD_INPUT
    assert errors.exit_code(KeyboardInterrupt()) == errors.INTERRUPTED
    assert errors.exit_code(errors.Terminated()) == errors.TERMINATED == 143
    assert errors.message(OSError(28, "Can't write\n(HDF5's lines)")) == \
        "no space left on the device (the file system is full)"
    for e in (RuntimeError("x"), FloatingPointError("d"), OSError(5, "EIO"), KeyError("k")):
        assert errors.exit_code(e) == errors.FAILURE
    assert errors.message(KeyError("k")) == "KeyError: 'k'"
    assert errors.message(RuntimeError("a\nb")) == "a"


# ------------------------------------------------------------------ check == run
SAME_BAD = {
    "output_every": ("[run]\noutput_every = 100000\n", [], "run.output_every"),
    "safety_output_every": ("[cosim]\nstep = 0.002\n[run]\noutput_every = 10\n"
                            "[safety]\noutput_every = 3\n", [], "safety.output_every"),
    "safety_output_every_negative": ("[safety]\noutput_every = -1\n", [],
                                     "safety.output_every"),
    "mcm_samples_huge": ("[mcm]\nn_samples = 10000000000\n", ["--method", "mcm"],
                         "mcm.n_samples"),  # refused at once, not a plan of 10^10 lanes
    "dask_key": ('[run]\ndask = "foo"\n', [], "run.dask"),
    "dask_option": ("", ["--dask", "foo"], "--dask"),
    "dask_port": ("", ["--dask", "tcp://host:99999"], "--dask"),
    "dask_scheme": ("", ["--dask", "http://host:8786"], "--dask"),
    "fmu_nul": ('[cosim]\nvehicle_fmu = "car\\u0000.fmu"\n', [], "cosim.vehicle_fmu"),
    "fmu_escape": ('[cosim]\nvehicle_fmu = "\\u001b[31m.fmu"\n', [], "cosim.vehicle_fmu"),
    "fmu_newline": ('[cosim]\nvehicle_fmu = "a\\nb.fmu"\n', [], "cosim.vehicle_fmu"),
    "fmu_quotes_missing": ('[cosim]\nvehicle_fmu = \'"q" \\\\ Zürich.fmu\'\n', [],
                           "cosim.vehicle_fmu"),
    "wave_passage_paper": ('[seismic]\napparent_velocity = 500.0\nformulation = '
                           '"paper"\n', [], "apparent_velocity"),
    "no_pem_source": ("[irregularity]\nenabled = false\n[seismic]\nenabled = false\n",
                      [], "--method pem"),
}


@pytest.mark.parametrize("case", list(SAME_BAD))
def test_check_refuses_exactly_what_run_refuses(tmp_path, capsys, case):
    """`check` and `run` (and a sweep of the scenario) given the same bad
    input give the same one line naming the key, exit 2, and the run starts
    nothing (no lock, no partial file, no sweep manifest)."""
    text, options, key = SAME_BAD[case]
    toml = tmp_path / "s.toml"
    toml.write_text("[train]\nn_trailers = 0\n" + text)
    rc_c, err_c = cli(capsys, "check", toml, *options)
    out = tmp_path / "r.h5"
    rc_r, err_r = cli(capsys, "run", toml, *options, "--out", out)
    rc_s, err_s = cli(capsys, "sweep", toml, *options, "--set", "train.speed_kmh=200,300",
                      "--out", tmp_path / "sw")
    assert rc_c == rc_r == rc_s == 2, (err_c, err_r, err_s)
    assert key in one_line(err_c) and one_line(err_c) == one_line(err_r), (err_c, err_r)
    assert key in one_line(err_s)
    assert not list(tmp_path.glob("r.h5*"))
    assert not (tmp_path / "sw" / "sweep.json").exists()


def test_hostile_but_valid_fmu_path_is_accepted(tmp_path, capsys):
    """Quotes, backslashes, spaces and unicode in a path are valid: a
    missing FMU at such a path is reported as missing (not as a broken
    scenario), the same by check and run; the path survives to_toml."""
    odd = 'it\'s "my" car \\ Zürich ☃.fmu'
    toml = tmp_path / "s.toml"
    toml.write_text(tomli_w.dumps({"cosim": {"vehicle_fmu": odd}}))
    rc_c, err_c = cli(capsys, "check", toml)
    rc_r, err_r = cli(capsys, "run", toml, "--out", tmp_path / "r.h5")
    assert rc_c == rc_r == 2 and one_line(err_c) == one_line(err_r)
    assert "cosim.vehicle_fmu" in err_c and "control character" not in err_c


def test_second_sweep_on_a_held_folder_is_refused(tmp_path, capsys):
    """A sweep folder has a lock like a results file: a second sweep on the
    same --out while the first holds it is one line, exit 2, and the first
    one's manifest stays as it was."""
    folder = tmp_path / "sw"
    folder.mkdir()
    (folder / "sweep.json").write_text('{"mine": true}\n')
    with OutputLock(folder / "sweep.json"):
        rc, err = cli(capsys, "sweep", QUICK, "--set", "train.speed_kmh=200,300", "--out",
                      folder, "--engine", "monolithic", "--method", "mean")
    assert rc == 2 and "another railquake run" in one_line(err) and str(folder) in err
    assert (folder / "sweep.json").read_text() == '{"mine": true}\n'


# ------------------------------------------------------------------ a user FMU that dies
@pytest.fixture(scope="module")
def user_fmu(tmp_path_factory):
    """A sound user vehicle FMU (tests/test_vehicle_fmu's linear car)."""
    from test_vehicle_fmu import build, scenario_data


    tmp = tmp_path_factory.mktemp("user_fmu")
    return build(tmp, resolve(scenario_data())), scenario_data


def _broken(fmu: Path, dest: Path, slave: str) -> Path:
    """The FMU with its Python slave replaced by ``slave``'s text: what a
    user's FMU that cannot instantiate, or that crashes its process, does."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w") as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith("resources/linear_vehicle.py"):
                data = slave.encode()
            out.writestr(info, data)
    return dest


@pytest.mark.parametrize("how,slave,words", [
    ("raises", "raise ImportError('the slave needs numpy 9')\n", "numpy 9"),
    ("aborts", "import os\nos.abort()\n", "crashed"),
])
def test_a_user_fmu_that_fails_or_crashes_is_one_line(tmp_path, capsys, user_fmu, how, slave,
                                                      words):
    """Tried in a child process before the run: one line naming the FMU,
    exit 1, no lock and no partial file (no batch finished)."""
    fmu, scenario_data = user_fmu
    bad = _broken(fmu, tmp_path / f"Vehicle_{how}.fmu", slave)
    toml = tmp_path / "s.toml"
    toml.write_text(tomli_w.dumps(scenario_data(cosim={"vehicle_fmu": str(bad)})))
    out = tmp_path / "r.h5"
    rc, err = cli(capsys, "run", toml, "--method", "mean", "--workers", "1", "--out", out)
    line = one_line(err)
    assert rc == 1 and bad.name in line and words in line, err
    assert not list(tmp_path.glob("r.h5*"))  # no lock, no partial, no results


# ------------------------------------------------------------------ the plan line
TINY = ROOT / "tests" / "data" / "tiny.toml"


def test_plan_line_before_a_run_and_quiet_keeps_it_out(tmp_path, capsys):
    """One line on stderr before the run (lanes, batches, workers, time and
    memory estimated), none with --quiet; the run itself goes on."""
    argv = ["run", TINY, "--engine", "monolithic", "--method", "mean", "--workers", "1"]
    rc, err = cli(capsys, *argv, "--out", tmp_path / "a.h5")
    plan = [ln for ln in err.splitlines() if ln.startswith("railquake: plan:")]
    assert rc == 0 and len(plan) == 1, err
    assert all(w in plan[0] for w in ("1 lanes", "1 batch", "1 worker", "estimated", "GB"))
    size = re.search(r"it writes about ([\d.]+) (MB|GB)$", plan[0])  # the disk's check's figure
    assert size, plan[0]
    written = (tmp_path / "a.h5").stat().st_size
    assert written <= float(size[1]) * {"MB": 1e6, "GB": 1e9}[size[2]] < 2 * written + 2e6
    (tmp_path / "b.h5").write_bytes((tmp_path / "a.h5").read_bytes())
    rc, err = cli(capsys, *argv, "--quiet", "--resume", "--out", tmp_path / "b.h5")
    assert rc == 0 and "plan:" not in err  # (a resumed complete file: no batch to run)


def test_a_plan_beyond_the_memory_is_refused_naming_run_lanes(tmp_path, capsys, monkeypatch):

    monkeypatch.setattr(run, "available_memory", lambda: 1e8)  # 100 MB free
    out = tmp_path / "r.h5"
    rc, err = cli(capsys, "run", TINY, "--engine", "monolithic", "--out", out)
    assert rc == 2 and "run.lanes" in one_line(err) and "memory" in err
    assert not list(tmp_path.glob("r.h5*"))


@pytest.mark.parametrize("name, combine, minutes, peak_gb", [
    ("paper_7_1.toml", "independent", 27.3, 2.47),  # 12 batches of 201 lanes
    ("paper_7_1.toml", "paper", 4.05, 2.31),        # 2 batches side by side
    ("quick.toml", "independent", 22.9 / 60, 1.2)])  # make run's PEM
def test_the_cost_model_gives_the_measured_runs_within_2x(name, combine, minutes, peak_gb):
    """docs/performance.md, "The figures" (AMD, 2 workers, FMUs, eleventh
    session): wall time and peak memory of all processes, measured.  The
    model the plan line uses is calibrated on a step's parts (fixed and per
    lane, each engine) and on the workers' slowing of each other, not on
    these totals."""
    sc = load(ROOT / "scenarios" / name)
    sc.params["pem"]["combine"] = combine
    for key in ("grid", "seismic_grid"):  # the same lanes, no resonances to compute
        sc.params["pem"][key] = "linear"
    plan = validate(sc, "pem", "cosim")
    seconds, peak = run.estimate(plan, sc.params, "cosim", 2)
    assert 0.5 < seconds / (minutes * 60) < 2 and 0.5 < peak / (peak_gb * 1e9) < 2


# ------------------------------------------------------------------ generated input
def _values():
    from hypothesis import strategies as st

    scalar = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                       st.text(max_size=12),
                       st.sampled_from(["", "x\x00y", "a\nb", "\x1b[2J", "tcp://", "nan",
                                        "Zürich ☃", 'q"\\', "inf", "-1"]))
    return st.one_of(scalar, st.lists(scalar, max_size=3),
                     st.dictionaries(st.text(max_size=4), scalar, max_size=2))


def test_generated_scenario_values_are_one_line_and_exit_2_or_ok(tmp_path):
    """Hypothesis throws generated values at every scenario key through
    `railquake check`: each is accepted (exit 0) or refused in one line,
    exit 2, naming its key; never a failure (exit 1) or a traceback.  On
    the tiny scenario, 60 examples (about 20 s)."""


    keys = [(s, k) for s, t in DEFAULTS.items() for k in t]
    base = tomllib.loads(TINY.read_text())
    base["pem"].update(grid="linear", seismic_grid="linear")  # (adaptive: resonances)
    unnamed = []

    @settings(max_examples=60, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(keys), _values())
    def one(key, value):
        sec, name = key
        d = {s: dict(t) for s, t in base.items()}
        d.setdefault(sec, {})[name] = value
        toml = tmp_path / "g.toml"
        toml.write_text(tomli_w.dumps(d))
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            rc = main(["check", str(toml), "--engine", "monolithic"])
        assert rc in (0, 2), (key, value, err.getvalue())
        if rc == 2:
            line = one_line(err.getvalue())
            assert line.startswith("railquake: error:"), line
            if name not in line and sec not in line:
                unnamed.append((key, value, line))
        else:
            assert out.getvalue().splitlines()[0].endswith(": ok")

    one()
    assert not unnamed, unnamed  # every refusal names its key (or its section)
