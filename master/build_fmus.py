"""``railquake build-fmus``: the three units (built into the cache by
railquake.fmus.build) copied to ``--out`` beside the scenario's SSP, or the
coupled system as one FMU (``--system``, master.system_fmu)."""
from __future__ import annotations

import shutil

from railquake.fmus.build import build_all, fmu_layer
from railquake.models.parameters import resolve

from . import errors
from .errors import InputError
from .outpath import folder_out
from .scenario import Scenario, load, to_toml
from .ssp import write_ssp
from .system_fmu import system_command


def build_command(args) -> int:
    """``railquake build-fmus [--scenario S] [--lanes N] --out DIR``: the
    three units as DIR/<Unit>.fmu and the scenario's SSP as DIR/<name>.ssp
    (which holds the one-lane units, for a gravity run in another master),
    each unit's line with the FMI layer it carries (fmus.native);
    with ``--system`` the coupled system as one FMU (master.system_fmu)."""
    if args.lanes < 1:
        raise InputError(f"--lanes must be at least 1 (got {args.lanes})")
    args.out = folder_out(args.out, "build/fmus")
    if getattr(args, "system", False):
        return system_command(args)

    sc = load(args.scenario) if args.scenario else Scenario(None, "", resolve({}))
    p = sc.params
    paths = build_all(to_toml(p), args.lanes, None, p["train"]["vehicle_model"], log=errors.say)
    out = args.out
    for kind, path in paths.items():
        dest = out / path.name
        part = dest.with_name(dest.name + ".part")
        shutil.copyfile(path, part)
        part.replace(dest)
        errors.say(f"{kind:10s} {dest}  [{fmu_layer(dest)}]")
    ssp = write_ssp(sc, out / f"{sc.name}.ssp")
    print(f"{'ssp':10s} {ssp}")
    return 0
