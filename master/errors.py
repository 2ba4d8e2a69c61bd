"""One table from an error to the exit code and the line a command prints.

Every command (master.cli.main, the run and the sweep, which add what they
left behind) turns an exception into exactly one line on stderr and an exit
code through ``handle``:

======================================  ====  =====================================
exception                               code  meaning
======================================  ====  =====================================
(none)                                  0     done
BrokenPipeError with stdout closed      0     the reader stopped early (``| head``)
ParameterError (models.parameters,      2     bad input: a scenario key, an option,
scenario keys) and InputError (files,         a file or an ``--out`` that cannot be
options; OutputError, ResumeError,            used; the line names it
ReportError are InputErrors)
KeyboardInterrupt                       130   interrupted (Ctrl-C, SIGINT)
Terminated (a KeyboardInterrupt)        143   terminated (SIGTERM: ``kill``, a batch
                                              system's time limit); as Ctrl-C
any other exception                     1     a failure: divergence, a unit that
                                              failed, a damaged file, ...
======================================  ====  =====================================

A failure's line is the exception's first line (its type name first when it
is not one of ours or a plain FloatingPointError, RuntimeError, ValueError);
``RAILQUAKE_TRACEBACK=1`` re-raises it instead, for debugging.
"""
from __future__ import annotations

import errno
import os
import select
import sys

from railquake.models.parameters import ParameterError

OK, FAILURE, BAD_INPUT, INTERRUPTED, TERMINATED = 0, 1, 2, 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be (on_sigterm),
    so that a killed command stops as cleanly as an interrupted one."""


def on_sigterm(*_) -> None:
    """The SIGTERM handler of master.cli.main."""
    raise Terminated


class InputError(ValueError):
    """Bad input other than a scenario key (a file, an option, an --out);
    exit code 2."""


def exit_code(exc: BaseException) -> int:
    """The exit code of an exception (the table above)."""
    if isinstance(exc, (ParameterError, InputError)):
        return BAD_INPUT
    if isinstance(exc, Terminated):
        return TERMINATED
    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    if isinstance(exc, BrokenPipeError) and stdout_closed():
        return OK
    return FAILURE


def message(exc: BaseException) -> str:
    """The exception as one line."""
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:  # (HDF5's text: lines long)
        return "no space left on the device (the file system is full)"
    text = str(exc).strip()
    line = text.splitlines()[0] if text else type(exc).__name__
    known = (ParameterError, InputError, FloatingPointError, RuntimeError, ValueError)
    if text and not isinstance(exc, known):
        line = f"{type(exc).__name__}: {line}"
    return line


def handle(exc: BaseException, after: str = "") -> int:
    """Print the one line of ``exc`` on stderr and return its exit code;
    ``after``: what a failed or interrupted command left behind (appended to
    the line; bad input leaves nothing behind)."""
    code = exit_code(exc)
    if code == OK:  # the reader of stdout is gone: nothing more to say to it
        _silence_stdout()
        return OK
    if code == FAILURE and os.environ.get("RAILQUAKE_TRACEBACK"):
        raise exc
    if code in (INTERRUPTED, TERMINATED):
        line = "interrupted" if code == INTERRUPTED else "terminated"
    else:
        line = f"error: {message(exc)}"
    if after and code != BAD_INPUT:
        line += f"; {after}"
    try:
        print(f"railquake: {line}", file=sys.stderr)
    except (OSError, ValueError):  # stderr closed too: the exit code says it
        pass
    return code


def say(*args) -> None:
    """print() for progress lines a command writes while it works: a closed
    stdout (``| head -1``) does not stop the work; later lines go nowhere."""
    try:
        print(*args, flush=True)
    except BrokenPipeError:
        _silence_stdout()


def stdout_closed() -> bool:
    """Whether stdout is a pipe whose reading end has gone (poll reports an
    error on the writing end)."""
    try:
        fd = sys.__stdout__.fileno()
        p = select.poll()
        p.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in p.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that Python's flush at exit does not
    report the closed pipe again (the recipe of the signal module's docs)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.__stdout__.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
