"""The lanes of a batch: as objects (``LaneSet``: the mean lane, PEM lanes,
sample numbers), and as the integer lane table the excitation unit takes as
parameters (the FMU boundary), each with the excitation it describes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..parameters import SOURCES
from ..seismic import n_supports
from .generators import Zero
from .mcm import sample_excitation
from .pem import PemLane, pem_excitation
from .values import Values


MODES = {0: "zero", 1: "pseudo", 2: "sample"}
LANE_KEYS = ("mode", "source", "frequency_index", "part", "sample")


def lane_table(n: int) -> dict:
    """An empty per-lane description: integer arrays for every LANE_KEYS
    (the excitation unit's lane parameters); mode 0 = no excitation."""
    return {k: np.zeros(n, dtype=np.int64) for k in LANE_KEYS}


@dataclass
class LaneSet:
    """A batch's lanes in order: ``n_zero`` lanes without excitation (the
    mean-value lane), the PEM lanes (PemLane), then the MCM samples
    ``samples`` (range of sample numbers)."""

    n_zero: int = 0
    pem: list = field(default_factory=list)
    samples: range = range(0)

    def __len__(self) -> int:
        return self.n_zero + len(self.pem) + len(self.samples)

    def excitation(self, p: dict, speed: float) -> "LaneExcitation":
        groups, i = [], self.n_zero
        if self.pem:
            groups.append((np.arange(i, i + len(self.pem)), pem_excitation(self.pem, p, speed)))
            i += len(self.pem)
        if len(self.samples):
            groups.append((np.arange(i, i + len(self.samples)),
                           sample_excitation(np.asarray(self.samples), p, speed)))
        return LaneExcitation(groups, len(self), n_supports(p))

    def table(self) -> dict:
        """The integer lane table (the excitation unit's lane parameters)."""
        t = lane_table(len(self))
        i = self.n_zero
        for lane in self.pem:
            t["mode"][i] = 1
            t["source"][i] = -1 if lane.source == "all" else SOURCES.index(lane.source)
            t["frequency_index"][i], t["part"][i] = lane.j, lane.part
            i += 1
        t["mode"][i:] = 2
        t["sample"][i:] = np.asarray(self.samples)
        return t


def excited_sources(table: dict, enabled) -> dict:
    """{source: (lanes,) bool}: the lanes of an integer lane table whose
    excitation of each source can differ from zero (``enabled``: the
    scenario's enabled sources, grids.enabled_sources).  Every other source
    of a lane is exactly 0.0 at every instant: a zero lane has none, a
    pseudo-excitation lane of one source only that one, a combined (Eq. 28)
    lane or a sample the enabled sources."""
    mode, source = np.asarray(table["mode"]), np.asarray(table["source"])
    out = {}
    for i, s in enumerate(SOURCES):
        on = s in enabled
        out[s] = ((mode == 1) & ((source == i) | ((source < 0) & on))) | ((mode == 2) & on)
    return out


class LaneExcitation:
    """Lanes of mixed modes: each group evaluated once, scattered to its lanes."""

    def __init__(self, groups, lanes: int, n_supports: int | None = None):
        self.groups, self.lanes = groups, lanes  # [(lane indices, excitation)]
        self.n_supports = n_supports  # ground accelerations per support (wave passage)
        # a group's lanes as a slice where they are a run (LaneSet's groups
        # are): scattered without a fancy index; the lanes of no group are 0
        self._at = [_run(idx) for idx, _ in groups]
        covered = np.zeros(lanes, dtype=bool)
        for idx, _ in groups:
            covered[idx] = True
        rest = np.flatnonzero(~covered)
        # one group of every lane in order: its generator's Values are the batch's
        self._whole = len(groups) == 1 and isinstance(self._at[0], slice) \
            and self._at[0] == slice(0, lanes)
        # every group a run of lanes whose generator writes into given Values:
        # into ``out`` each writes its own lanes (views), nothing to scatter
        self._direct = all(isinstance(at, slice) and getattr(gen, "takes_out", False)
                           for (_, gen), at in zip(groups, self._at))
        self._rest_at = _run(rest) if len(rest) else None

    def __call__(self, t, x_axles, speed, out: Values | None = None):
        """The Values of every lane; ``out``: Values (the shapes Zero gives:
        a unit's outputs, say) to write them into, returned."""
        if self._whole:
            gen = self.groups[0][1]
            if out is None:
                return gen(t, x_axles, speed)
            if getattr(gen, "takes_out", False):
                return gen(t, x_axles, speed, out=out)
        if out is None:
            out = Zero(self.lanes, self.n_supports)(t, x_axles, speed)
        else:
            if self._rest_at is not None:
                for attr in _ATTRS:
                    for a in getattr(out, attr).values():
                        a[..., self._rest_at] = 0.0
            if self._direct:
                for (_, gen), at in zip(self.groups, self._at):
                    gen(t, x_axles, speed, out=_lanes_of(out, at))
                return out
        for (_, gen), at in zip(self.groups, self._at):
            v = gen(t, x_axles, speed)
            for attr in _ATTRS:
                dst, src = getattr(out, attr), getattr(v, attr)
                for s in dst:
                    dst[s][..., at] = src[s]
        return out


_ATTRS = ("r", "dr", "ddr", "ag", "dag")


def _lanes_of(v: Values, at: slice) -> Values:
    """Values whose arrays are views of v's at the lanes ``at``."""
    return Values(*({k: a[..., at] for k, a in getattr(v, attr).items()} for attr in _ATTRS))


def _run(idx):
    """idx as a slice if it is a run of consecutive lanes, else idx."""
    idx = np.asarray(idx)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def lane_excitation(p: dict, speed: float, lane: dict) -> LaneExcitation:
    """The excitation of every lane from the per-lane integer parameters."""
    mode = lane["mode"]
    L = len(mode)
    bad = [m for m in np.unique(mode) if int(m) not in MODES]
    if bad:
        raise ValueError(f"lane mode {bad[0]} is not one of {MODES}")
    groups = []
    pseudo = np.flatnonzero(mode == 1)
    if len(pseudo):
        lanes = [PemLane("all" if lane["source"][i] < 0 else SOURCES[lane["source"][i]],
                         int(lane["frequency_index"][i]), int(lane["part"][i]))
                 for i in pseudo]
        groups.append((pseudo, pem_excitation(lanes, p, speed)))
    sample = np.flatnonzero(mode == 2)
    if len(sample):
        groups.append((sample, sample_excitation(lane["sample"][sample], p, speed)))
    return LaneExcitation(groups, L, n_supports(p))
