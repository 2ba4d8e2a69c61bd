"""The command line the grid studies share: ``--scenario`` and ``--set
SECTION.KEY=VALUE`` (a TOML value), applied to the scenario file's mapping
before it is resolved, so an override is checked like a key of the file
(one line naming the key, exit code 2)."""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import h5py

from railquake.master.scenario import Scenario, ScenarioError, from_dict


def add_scenario_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scenario", default="scenarios/quick.toml")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a scenario value (a TOML value), e.g. train.speed_kmh=200")


def overrides(path: str, sets: list) -> dict:
    """The scenario file's mapping with the ``--set`` items applied."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise ScenarioError(f"cannot read scenario {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    for item in sets:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise ScenarioError(f"--set {item}: expected SECTION.KEY=VALUE")
        try:
            v = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            raise ScenarioError(f"--set {key}: not a TOML value: {value}") from None
        data.setdefault(section, {})[name] = v
    return data


def scenario_of(args: argparse.Namespace) -> Scenario:
    """``--scenario`` with ``--set``, resolved; a bad key or value: its one
    line on stderr, exit code 2."""
    try:
        return from_dict(overrides(args.scenario, args.set))
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def scenario_params(args: argparse.Namespace) -> dict:
    """Resolved parameters of ``--scenario`` with ``--set`` (scenario_of)."""
    return scenario_of(args).params


def reusable(path: Path, scenario_text: str) -> bool:
    """Whether ``path`` is a complete results file of this scenario text
    (a study's ``--reuse``: read it instead of running it again)."""
    if not path.exists():
        return False
    with h5py.File(path, "r") as f:
        return bool(f.attrs.get("complete")) and f.attrs["scenario"] == scenario_text
