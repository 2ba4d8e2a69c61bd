"""Scenario files: TOML over the parameter table of models.parameters.

A scenario overrides defaults section by section; anything not given keeps
the paper's value.  Every error names the offending key in one line.
"""
from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from railquake.models.parameters import ParameterError, resolve


ScenarioError = ParameterError  # one line naming the key, exit code 2


@dataclass
class Scenario:
    path: Path | None
    text: str  # the TOML as given (stored with every result)
    params: dict  # resolved: defaults overridden by the file

    @property
    def name(self) -> str:
        return self.path.stem if self.path else "defaults"


def load(path) -> Scenario:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError(f"cannot read scenario {path}: {e.strerror}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        raise ScenarioError(f"{path}: starts with a UTF-8 byte-order mark (BOM), which TOML "
                            "does not allow; save the file as UTF-8 without BOM")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset "
                            f"{e.start}); TOML files must be UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    # a user's vehicle FMU (cosim.vehicle_fmu) is found and checked by a step
    # of its own, before a run or a check: master.user_vehicle.attached
    return Scenario(path, text, resolve(data))


def from_dict(overrides: dict) -> Scenario:
    """A scenario built in code (tests, benchmarks)."""
    return Scenario(None, to_toml(overrides), resolve(copy.deepcopy(overrides)))


def to_toml(d: dict) -> str:
    """TOML text of a (partial or resolved) parameter mapping, written by
    tomli-w: strings escaped (quotes, backslashes, control characters),
    lists and tables kept as they are.  The text is the FMU cache key and
    every unit's ``scenario`` parameter; ``tomllib.loads`` gives ``d`` back
    (tuples as lists)."""
    return tomli_w.dumps(d)
