"""Command line: ``railquake`` (also ``python -m railquake.master``).

Exit codes (master.errors, one table for every command): 0 success, 1 a
failure (divergence, a unit that failed), 2 bad input (scenario key, option,
file, --out), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM); every
failure is one line on stderr.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing.util
import os
import signal
import sys
import threading
from pathlib import Path

from . import errors
from .errors import InputError  # noqa: F401 - raised by the commands (exit code 2)
from .scenario import load


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit code 2, like every
    other bad input (the usage itself is what ``--help`` prints)."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message} (see {self.prog} --help)")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="railquake", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario (mean, PEM, MCM) into an HDF5 file")
    run.add_argument("scenario")
    run.add_argument("--method", choices=("mean", "pem", "mcm", "all"), default="pem")
    run.add_argument("--engine", choices=("cosim", "monolithic"), default="cosim")
    run.add_argument("--out", help="results file (default: results/<scenario>.h5)")
    run.add_argument("--workers", type=int, default=0,
                     help="processes (default: all cores)")
    run.add_argument("--resume", action="store_true",
                     help="complete an interrupted results file")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    _dask_option(run)  # issue 9

    modes = sub.add_parser("modes", help="natural frequencies of bridge and cars")
    modes.add_argument("scenario")
    modes.add_argument("--json", action="store_true", help="JSON on stdout")

    rep = sub.add_parser("report", help="plots and a markdown summary of a results file")
    rep.add_argument("results")
    rep.add_argument("--out", help="output folder (default: next to the file)")

    fm = sub.add_parser("build-fmus", help="build the three FMUs")
    fm.add_argument("--lanes", type=int, default=1)
    fm.add_argument("--out", default="build/fmus")
    fm.add_argument("--scenario", help="scenario whose parameters become the defaults")
    fm.add_argument("--system", action="store_true",
                    help="also write <out>/<scenario>_system.fmu: the three units coupled "
                    "in one FMU (needs --scenario; docs/ssp.md)")

    ssd = sub.add_parser("ssd", help="write an SSP system structure (.ssp) for a scenario")
    ssd.add_argument("scenario")
    ssd.add_argument("--out", help="output .ssp file")

    chk = sub.add_parser("check", help="validate a scenario file: it passes exactly what "
                         "`run` with the same --method, --engine and --dask accepts")
    chk.add_argument("scenario")
    chk.add_argument("--method", choices=("mean", "pem", "mcm", "all"), default="pem")
    chk.add_argument("--engine", choices=("cosim", "monolithic"), default="cosim")
    _dask_option(chk)
    _study_parsers(sub)
    return ap


# ---------------------------------------------------------------- studies (issue 9)
def _study_parsers(sub) -> None:
    """sweep and compare (master/sweep.py, master/compare.py)."""
    sw = sub.add_parser("sweep", help="run every combination of scenario values")
    sw.add_argument("scenario")
    sw.add_argument("--set", action="append", metavar="KEY=V1,V2|KEY=A:B:STEP",
                    help="a dotted scenario key and its values (repeatable)")
    sw.add_argument("--method", choices=("mean", "pem", "mcm", "all"), default="pem")
    sw.add_argument("--engine", choices=("cosim", "monolithic"), default="cosim")
    sw.add_argument("--out", help="study folder (default: results/<scenario>_sweep)")
    sw.add_argument("--workers", type=int, default=0,
                    help="processes per case (default: all cores)")
    sw.add_argument("--resume", action="store_true",
                    help="skip complete cases, resume incomplete ones")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    _dask_option(sw)

    cmp = sub.add_parser("compare", help="results files side by side: tables and overlays")
    cmp.add_argument("results", nargs="+", help="two or more results files (.h5)")
    cmp.add_argument("--out", help="output folder (default: next to the first file)")
    cmp.add_argument("--no-plots", action="store_true", help="tables only")


def _dask_option(parser) -> None:
    parser.add_argument("--dask", metavar="ADDRESS",
                        help="run the batches on the Dask scheduler at ADDRESS "
                             "(tcp://host:8786; docs/distributed.md)")


def entry() -> None:
    """The ``railquake`` command's process: main's exit code.  After an
    HDF5 file whose close failed (a disk that filled mid-run) the process
    ends without Python's final clean-up, in which HDF5 would crash freeing
    that file's objects (master.results.left_unclean)."""
    code = main()
    results = sys.modules.get("railquake.master.results")  # (imported by run only)
    if results is not None and results.left_unclean():
        sys.stdout.flush()
        sys.stderr.flush()
        # the pool's queues and semaphores released first (else the resource
        # tracker warns of them on stderr after the one line)
        getattr(multiprocessing.util, "_exit_function", lambda: None)()
        os._exit(code)
    sys.exit(code)


def main(argv=None) -> int:
    """Every command's exceptions become one line and an exit code here
    (master.errors); ``run`` and ``sweep`` add what they left behind."""
    # SIGTERM (kill, a batch system's time limit) as Ctrl-C: the run keeps
    # its finished batches and says so, instead of dying mid-write
    # (a handler can be set in the main thread only)
    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, errors.on_sigterm) if main_thread else None
    try:
        code = _dispatch(_parser().parse_args(argv))
        sys.stdout.flush()  # a closed stdout shows here, not after the exit code
        return code
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else 0
    except BaseException as e:  # noqa: BLE001 - the one place that maps them
        return errors.handle(e)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)


# A command's module is imported when that command runs (the imports in the
# functions below): report, compare and the study report load matplotlib,
# run, sweep, ssd and build-fmus fmpy, h5py and scipy, so `railquake check`
# and --help stay quick (about 1 s against 4.7 s with every command's module
# at the top, measured on the shared 2-core machine).
def _dispatch(args) -> int:
    cmd = args.command
    if cmd == "report" and Path(args.results).is_dir():  # a sweep folder
        from .study_report import study_report_command  # matplotlib: see above

        return study_report_command(args)
    if cmd == "report":
        from .report import report_command  # matplotlib

        return report_command(args)
    if cmd == "compare":
        from .compare import compare_command  # matplotlib

        return compare_command(args)
    if cmd == "run":
        from .preflight import validate  # fmpy, h5py, scipy
        from .run import run_command  # as preflight

        sc = _attached(load(args.scenario), args.engine)
        return run_command(args, sc, validate(sc, args.method, args.engine, args.dask))
    if cmd == "sweep":
        from .sweep import sweep_command  # fmpy, h5py, scipy

        return sweep_command(args)
    if cmd == "build-fmus":
        from .build_fmus import build_command  # fmpy, pythonfmu

        return build_command(args)
    if cmd == "ssd":
        from .ssp import ssd_command  # fmpy

        return ssd_command(args)
    if cmd == "modes":
        return _modes(args)
    if cmd == "check":
        return _check(args)
    raise AssertionError(cmd)


def _attached(sc, engine: str):
    """The scenario with its user's vehicle FMU (if any) checked, after the
    engine's own check (master.user_vehicle; fmpy and the cars' models)."""
    if not sc.params["cosim"]["vehicle_fmu"]:
        return sc
    from .user_vehicle import attached, require_cosim  # fmpy: only for a user's FMU

    require_cosim(sc.params, engine)
    return attached(sc)


def _check(args) -> int:
    """What `run` checks before it starts, with the same options
    (master.preflight.validate), except that on a cold cache the adaptive
    frequency grids are not placed (their resonances need the structure)."""
    from .preflight import validate  # fmpy, h5py, scipy

    sc = _attached(load(args.scenario), args.engine)
    plan = validate(sc, args.method, args.engine, args.dask, build=False)
    print(f"{args.scenario}: ok")
    if plan is None:
        print("the adaptive frequency grids will be placed when the run starts (the "
              "resonances they need are not in the cache yet: the run computes them once)")
    return 0


def _modes(args) -> int:
    # the FE model and its eigensolvers, as the commands above
    from railquake.models.modes import all_frequencies  # scipy.sparse.linalg
    from railquake.models.system import System  # the whole model

    sc = load(args.scenario)
    p = {k: dict(v) for k, v in sc.params.items()}
    p["solver"]["structure"] = "full"  # modes of the FE model itself
    freqs = all_frequencies(System(p))
    if args.json:
        json.dump(freqs, sys.stdout, indent=2)
        print()
        return 0
    st = freqs["structure"]
    print("girder vertical (Hz): " + ", ".join(f"{f:.2f}" for f in st["girder_vertical_hz"]))
    print("bridge lateral (Hz):  " + ", ".join(f"{f:.2f}" for f in st["bridge_lateral_hz"]))
    for car, f in freqs["vehicles"].items():
        print(f"{car}: " + ", ".join(f"{k[:-3]} {v:.2f} Hz" for k, v in f.items()))
    return 0

