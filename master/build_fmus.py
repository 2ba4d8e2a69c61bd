"""``railquake build-fmus``: the three units (built into the cache by
railquake.fmus.build) copied to ``--out`` beside the scenario's SSP, or the
coupled system as one FMU (``--system``, master.system_fmu)."""
from __future__ import annotations

import shutil
from pathlib import Path

from railquake.fmus.build import build_all, fmu_layer
from railquake.models.parameters import resolve

from .scenario import Scenario, load, to_toml
from .ssp import write_ssp
from .system_fmu import system_command


def build_command(args) -> int:
    """``railquake build-fmus [--scenario S] [--lanes N] --out DIR``: the
    three units as DIR/<Unit>.fmu and the scenario's SSP as DIR/<name>.ssp
    (which holds the one-lane units, for a gravity run in another master),
    each unit's line with the FMI layer it carries (fmus.native);
    with ``--system`` the coupled system as one FMU (master.system_fmu)."""
    if getattr(args, "system", False):
        return system_command(args)

    sc = load(args.scenario) if args.scenario else Scenario(None, "", resolve({}))
    p = sc.params
    paths = build_all(to_toml(p), args.lanes, None, p["train"]["vehicle_model"], log=print)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for kind, path in paths.items():
        dest = out / path.name
        part = dest.with_name(dest.name + ".part")
        shutil.copyfile(path, part)
        part.replace(dest)
        print(f"{kind:10s} {dest}  [{fmu_layer(dest)}]")
    ssp = write_ssp(sc, out / f"{sc.name}.ssp")
    print(f"{'ssp':10s} {ssp}")
    return 0
