"""A user's vehicle FMU tried once in a child process before a run.

The FMU carries its own binary, which the master cannot change: it may fail
to instantiate, or take the interpreter down with it (a pythonfmu build
that cannot import its slave aborts the process: "Fatal Python error",
exit 134).  So the run first instantiates it in a child process, and turns
a failure, a crash or a hang there into one line naming the FMU (exit code
1, master.errors) before anything is locked or written.
"""
from __future__ import annotations

import subprocess
import sys

from .user_vehicle import fmu_path
TRIAL_TIMEOUT_S = 120.0
_TRIAL = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="railquake_trial")
fmu.instantiate(loggingOn=True)  # fmpy's logger prints the FMU's messages on stdout
fmu.setupExperiment(startTime=0.0)
fmu.freeInstance()
"""


def try_user_fmu(p: dict) -> None:
    """Instantiate the scenario's vehicle FMU (cosim.vehicle_fmu) once in a
    child process; RuntimeError (exit code 1) with the FMU's name and its
    last message if that fails, crashes or hangs."""
    path = fmu_path(p)
    if path is None:
        return
    what = f"cosim.vehicle_fmu: {path.name}"
    try:
        r = subprocess.run([sys.executable, "-c", _TRIAL, str(path)], capture_output=True,
                           text=True, errors="replace", timeout=TRIAL_TIMEOUT_S,
                           stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"{what}: instantiating it did not finish in "
                           f"{TRIAL_TIMEOUT_S:g} s (tried in a child process)") from None
    if r.returncode == 0:
        return
    said = _said(r.stdout) or _said(r.stderr, last=True)
    how = f"crashed (signal {-r.returncode})" if r.returncode < 0 else \
        f"failed (exit code {r.returncode})"
    raise RuntimeError(f"{what}: its instantiation {how} in a trial process"
                       f"{f': {said}' if said else ''}; the run did not start")


def _said(text: str, last: bool = False) -> str:
    """The FMU's messages (fmpy prints them as ``[STATUS] message``) in one
    line, or the last line of a traceback."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if last:
        lines = [ln for ln in lines[-1:] if not ln.startswith(("File ", "^", "~"))]
    return " ".join(lines)[:300]
