"""What ``--out`` may be, for every command: checked before anything runs.

* ``run`` and ``ssd`` write one file: ``--out`` must be a path that does not
  exist yet or a file of the kind the command writes (a railquake results
  file, an SSP archive), which is replaced when the command has finished.
  Any other file there is the user's (a scenario given as ``--out`` by
  mistake, their own data) and is refused, not replaced.
* ``report``, ``compare``, ``sweep`` and ``build-fmus`` write into a folder:
  ``--out`` must be a folder or a path that does not exist yet; a file there
  with the name of one the command writes with a generic name
  (``summary.md``, ``compare.csv``, ...) is replaced only if it begins as
  the command's own does, so that a folder of the user's keeps its notes
  (``build-fmus`` checks its FMU and SSP names likewise: keep_users_file).

Either way its folder must exist or be creatable, and be writable.  Anything
else (a FIFO, a device, a socket, a symlink to one of them or to nothing, a
folder where a file is written or the reverse, an empty ``--out``) is one line
naming the path, exit code 2 (master.errors.InputError), and the thing at the
path is left as it was.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import InputError


def _what(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _target(path: Path) -> os.stat_result | None:
    """The stat of what ``path`` names (symlinks followed); None when there
    is nothing; InputError for a symlink that points to nothing."""
    try:
        return path.stat()
    except (FileNotFoundError, NotADirectoryError):  # (its folder is checked next)
        if path.is_symlink():
            raise InputError(f"--out {path} is a symlink to nothing "
                             f"({os.readlink(path)}); remove it or give another path") \
                from None
        return None
    except OSError as e:
        raise InputError(f"--out {path}: {e.strerror}") from None


def _parent_ready(path: Path, make: bool = True) -> None:
    """The folder of ``path`` exists (made now if ``make``) and is writable;
    without ``make``: its nearest existing ancestor is a writable folder."""
    parent = path.parent
    if make:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"--out {path}: cannot create the folder {parent}: "
                             f"{e.strerror}") from None
    else:
        while not os.path.lexists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise InputError(f"--out {path}: cannot create the folder {path.parent}: "
                             f"{parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"--out {path}: the folder {parent} is not writable")


def _given(value, default) -> Path:
    if value is None:
        return Path(default)
    if not str(value).strip():
        raise InputError("--out is empty; give a path (or leave --out out for the default "
                         f"{default})")
    if "\0" in str(value):
        raise InputError("--out contains a NUL character")
    return Path(value)


def file_out(value, default, siblings=(), replaces=None) -> Path:
    """``--out`` of a command that writes one file (``run``, ``ssd``);
    ``siblings``: suffixes of files written next to it first (``.partial``,
    ``.lock``), which must be regular files or absent too; ``replaces``:
    (what, why_not), an existing file at ``--out`` is replaced only if it
    is ``what`` the command writes: ``why_not(path)`` is None for one, else
    what the file is instead."""
    path = _given(value, default)
    if not path.name:  # "." or "/": a folder, with no name to put a suffix on
        raise InputError(f"--out {path} is a folder, not a file this command writes; give a "
                         f"file name, e.g. {path / 'run.h5'}")
    for p in (path, *(path.with_name(path.name + s) for s in siblings)):
        st = _target(p)
        if st is not None and not stat.S_ISREG(st.st_mode):
            hint = f"; give a file name, e.g. {p / 'run.h5'}" if stat.S_ISDIR(st.st_mode) \
                else "; it is left as it is"
            name = "--out" if p == path else f"--out {path}: the file next to it"
            raise InputError(f"{name} {p} is {_what(st.st_mode)}, not a file this command "
                             f"writes{hint}")
    if replaces is not None and path.is_file():
        what, why_not = replaces
        reason = why_not(path)
        if reason is not None:
            raise InputError(f"--out {path} is {reason}; only {what} is replaced: give "
                             "another path, or remove the file first")
    _parent_ready(path)
    return path


def keep_users_file(folder: Path, name: str, why_not) -> None:
    """Refuse a folder ``--out`` holding a file ``name`` that the command
    would write over and did not write: ``why_not(path)`` is None for one of
    its own, else what the file is instead (one line; the file is kept)."""
    f = folder / name
    if not os.path.lexists(f):
        return
    reason = why_not(f)
    if reason is not None:
        raise InputError(f"--out {folder} holds a {name} {reason}; it is left as it is: "
                         "give another folder, or move the file")


def _begins_with(head: bytes):
    """why_not for keep_users_file: a file of the command's begins with ``head``."""
    def why_not(f: Path) -> str | None:
        try:
            with open(f, "rb") as fh:
                ours = fh.read(len(head)) == head
        except OSError:
            ours = False
        return None if ours else "this command did not write"
    return why_not


def _not_theirs(folder: Path, writes: dict) -> None:
    """Refuse a folder holding a file the command would write over that it
    did not write (its first bytes are not the command's)."""
    for name, head in writes.items():
        keep_users_file(folder, name, _begins_with(head))


def folder_out(value, default, make: bool = True, writes=None) -> Path:
    """``--out`` of a command that writes into a folder (``report``,
    ``compare``, ``sweep``, ``build-fmus``); the folder is made now, or
    (``make`` false: ``sweep``, which makes it once every case is checked)
    only checked to be makeable.  ``writes``: {file name: the bytes the
    command's own such file begins with}; one there that begins otherwise
    is the user's and refused."""
    path = _given(value, default)
    st = _target(path)
    if st is not None and not stat.S_ISDIR(st.st_mode):
        what = "a file" if stat.S_ISREG(st.st_mode) else _what(st.st_mode)
        raise InputError(f"--out {path} is {what}, not a folder; give a folder (it is made "
                         "if missing)")
    if st is not None:
        _not_theirs(path, writes or {})
    _parent_ready(path, make)
    if not make:
        return path
    try:
        path.mkdir(exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {path}: cannot create the folder: {e.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"--out {path}: the folder is not writable")
    return path
