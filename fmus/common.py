"""What the three units share: scenario parameters and input signals."""
from __future__ import annotations

import tomllib

import numpy as np

from railquake.models.excitation import GROUND, TRACK, Values
from railquake.models.parameters import resolve
from railquake.models.signals import Signal


def scenario_params(text: str, overrides: dict) -> dict:
    """Resolved parameters from the scenario TOML text (the unit's String
    parameter) and the unit's scalar parameters {(section, key): value},
    validated like a scenario file."""
    data = tomllib.loads(text) if text.strip() else {}
    for (sec, key), val in overrides.items():
        data.setdefault(sec, {})[key] = val
    return resolve(data)


class SignalExcitation:
    """Excitation Values rebuilt from the unit's excitation inputs (see
    models.signals): the structure unit's view of the excitation unit."""

    def __init__(self, n_axles: int, lanes: int, at_end: bool):
        self.track = {s: Signal(at_end) for s in TRACK}
        self.ground = {g: Signal(at_end) for g in GROUND}
        self.n_axles, self.lanes = n_axles, lanes

    def set(self, t: float, r: dict, ag: dict, h: float = 0.0, first: bool = False) -> None:
        """r[s] = (value, rate, accel) arrays (n_axles, lanes); ag[g] = (value, rate)."""
        for s, sig in self.track.items():
            (sig.start(t, *r[s]) if first else sig.update(t, *r[s], h=h))
        for g, sig in self.ground.items():
            (sig.start(t, *ag[g]) if first else sig.update(t, *ag[g], h=h))

    def extrapolated(self) -> "SignalExcitation":
        """The excitation beyond the current step: Taylor extrapolation from
        the latest values received."""
        out = SignalExcitation(self.n_axles, self.lanes, False)
        for mine, theirs in ((self.track, out.track), (self.ground, out.ground)):
            for key, sig in mine.items():
                theirs[key].start(*sig.cur)
        return out

    def __call__(self, t: float, x_axles=None, speed=None) -> Values:
        r, dr, ddr, a, da = {}, {}, {}, {}, {}
        for s, sig in self.track.items():
            r[s], dr[s] = sig.at(t)
            ddr[s] = sig.accel_at(t)
        for g, sig in self.ground.items():
            a[g], da[g] = sig.at(t)
        return Values(r, dr, ddr, a, da)

    def state(self):
        return ({s: q.state() for s, q in self.track.items()},
                {g: q.state() for g, q in self.ground.items()})

    def restore(self, st) -> None:
        for s, q in self.track.items():
            q.restore(st[0][s])
        for g, q in self.ground.items():
            q.restore(st[1][g])

