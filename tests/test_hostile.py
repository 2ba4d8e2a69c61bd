"""Hostile input, second round (issue 25): every command, given a damaged
file, an unusable --out or a closed stdout, answers with one line on stderr
and the exit code of master.errors (2 bad input, 1 failure, 130
interrupted, 0 for a reader that went away), never a traceback, and leaves
what is at its --out as it was.  Tiny cases only: nothing here runs a
simulation longer than a few steps."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from railquake.master import errors
from railquake.master.cli import main
from test_report import make_results

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "quick.toml"


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def cli(capsys, *argv) -> tuple:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture
def results(tmp_path) -> Path:
    """A small complete results file (the final layout, no run needed)."""
    return make_results(tmp_path / "ok.h5") or tmp_path / "ok.h5"


# ------------------------------------------------------------------ --out
def _fifo(tmp):
    p = tmp / "fifo"
    os.mkfifo(p)
    return p


def _devnull_link(tmp):
    p = tmp / "null"
    p.symlink_to("/dev/null")
    return p


def _dangling(tmp):
    p = tmp / "dangling"
    p.symlink_to(tmp / "nowhere")
    return p


def _file(tmp):
    p = tmp / "notes.txt"
    p.write_text("mine\n")
    return p


def _folder(tmp):
    p = tmp / "folder"
    p.mkdir()
    return p


def _under_a_file(tmp):
    return _file(tmp) / "x.h5"


BAD_OUT = {"fifo": _fifo, "devnull_link": _devnull_link, "dangling": _dangling,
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
        if argv[0] == "run":
            assert "without --resume" in line and "continue with" not in line
    assert bad.exists()


def test_stale_lock_is_not_in_use_and_a_live_one_is(tmp_path, capsys):
    """An unfinished file with a lock file that no process holds (a killed
    run) is unfinished; with a live holder it is in use, naming its pid."""
    from railquake.master.results import OutputLock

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
    anyway, exit 0, nothing on stderr (no BrokenPipeError)."""
    for argv in (["check", QUICK], ["compare", results, results, "--no-plots", "--out",
                                    tmp_path / "cmp"]):
        p = _closed_stdout(argv, tmp_path)
        assert p.returncode == 0 and p.stderr == "", (argv, p.stderr)
    assert (tmp_path / "cmp" / "compare.csv").exists()


def test_exit_code_table():
    """The one table (master.errors): each class of error to its code."""
    from railquake.master.outpath import InputError
    from railquake.master.report import ReportError
    from railquake.master.results import OutputError, ResumeError
    from railquake.models.parameters import ParameterError

    for e in (ParameterError("k"), InputError("x"), OutputError("o"), ResumeError("r"),
              ReportError("f")):
        assert errors.exit_code(e) == errors.BAD_INPUT
    assert errors.exit_code(KeyboardInterrupt()) == errors.INTERRUPTED
    for e in (RuntimeError("x"), FloatingPointError("d"), OSError(5, "EIO"), KeyError("k")):
        assert errors.exit_code(e) == errors.FAILURE
    assert errors.message(KeyError("k")) == "KeyError: 'k'"
    assert errors.message(RuntimeError("a\nb")) == "a"
