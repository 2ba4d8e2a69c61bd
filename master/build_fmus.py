"""``railquake build-fmus``: the three units (built into the cache by
railquake.fmus.build) copied to ``--out`` beside the scenario's SSP, or the
coupled system as one FMU (``--system``, master.system_fmu)."""
from __future__ import annotations

import shutil

from railquake.fmus.build import fmu_layer
from railquake.models.parameters import resolve

from . import errors
from .errors import InputError
from .outpath import folder_out, keep_users_file
from .scenario import Scenario, load
from .ssp import not_ssp, write_ssp
from .system_fmu import not_fmu, system_command
from .user_vehicle import KEY, attached, fmu_path, unit_paths


def build_command(args) -> int:
    """``railquake build-fmus [--scenario S] [--lanes N] --out DIR``: the
    three units as DIR/<Unit>.fmu (a user's vehicle FMU, ``cosim.vehicle_fmu``,
    copied in place of the built-in vehicle, which is then not built) and
    the scenario's SSP as DIR/<name>.ssp (which holds the one-lane units,
    for a gravity run in another master),
    each unit's line with the FMI layer it carries (fmus.native);
    with ``--system`` the coupled system as one FMU (master.system_fmu)."""
    if args.lanes < 1:
        raise InputError(f"--lanes must be at least 1 (got {args.lanes})")
    args.out = folder_out(args.out, "build/fmus")
    if getattr(args, "system", False):
        return system_command(args)

    # a user's vehicle FMU found and checked; it is copied, the built-in vehicle not built
    sc = attached(load(args.scenario)) if args.scenario else Scenario(None, "", resolve({}))
    p = sc.params
    paths = unit_paths(p, args.lanes, None, log=errors.say)
    out = args.out
    _not_a_users(out, [path.name for path in paths.values()], f"{sc.name}.ssp")
    for kind, path in paths.items():
        dest = out / path.name
        part = dest.with_name(dest.name + ".part")
        shutil.copyfile(path, part)
        part.replace(dest)
        what = KEY if kind == "vehicle" and fmu_path(p) else fmu_layer(dest)
        errors.say(f"{kind:10s} {dest}  [{what}]")
    ssp = write_ssp(sc, out / f"{sc.name}.ssp")
    print(f"{'ssp':10s} {ssp}")
    return 0


def _not_a_users(out, fmus: list, ssp: str) -> None:
    """Before anything is copied: an FMU or SSP name in ``out`` that holds a
    file of another kind (a user's, not a zip archive of ours) is refused,
    one line, and kept (master.outpath.keep_users_file)."""
    for name in fmus:
        keep_users_file(out, name, not_fmu)
    keep_users_file(out, ssp, lambda f: None if (r := not_ssp(f)) is None else f"that is {r}")
