"""PEM planning: the pseudo-excitation lanes of a run and their harmonics
(independent sources, or the paper's combined form of Eq. 28)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..parameters import SOURCES
from ..seismic import delays
from ..parameters import TRACK_SOURCES as TRACK
from .generators import Harmonic
from .grids import common_time_grid, enabled_sources, grids, source_psd


@dataclass(frozen=True)
class PemLane:
    """Real (part 0) or imaginary (part 1) lane of one pseudo-excitation;
    ``source`` is a source name or 'all' for the paper's combined form."""

    source: str
    j: int
    part: int


def pem_plan(p: dict, speed: float):
    """All PEM lanes and the bin of each (source, j): list of PemLane and a
    dict source -> (w rad/s, dw rad/s) of the time-frequency bins."""
    lanes, bins = [], {}
    if p["pem"]["combine"] == "paper":
        w, dw = common_time_grid(p, speed)
        bins["all"] = (w, dw)
        lanes = [PemLane("all", j, part) for j in range(len(w)) for part in (0, 1)]
    else:
        for s, g in grids(p, speed).items():
            dw = g.dk * (speed if s in TRACK else 1.0)
            bins[s] = (g.w, dw)
            lanes += [PemLane(s, j, part) for j in range(len(g.k)) for part in (0, 1)]
    return lanes, bins


def pem_excitation(lanes: list, p: dict, speed: float) -> Harmonic:
    """Harmonic excitation for a list of PemLane."""
    n = len(lanes)
    A, k, phi = (np.zeros((len(SOURCES), n)) for _ in range(3))
    g = grids(p, speed)
    on = enabled_sources(p)
    if p["pem"]["combine"] == "paper":
        w, dw = common_time_grid(p, speed)
        ir = p["irregularity"]
        omin, omax = 2 * np.pi * ir["wavenumber_min"], 2 * np.pi * ir["wavenumber_max"]
    for col, lane in enumerate(lanes):
        ph = 0.0 if lane.part == 0 else -np.pi / 2
        if lane.source == "all":
            for i, s in enumerate(SOURCES):
                if s not in on:
                    continue
                if s in TRACK:
                    om = w[lane.j] / speed
                    if omin <= om <= omax:
                        A[i, col] = np.sqrt(source_psd(s, om, p) / speed * dw[lane.j])
                    k[i, col] = om
                elif w[lane.j] <= 2 * np.pi * p["seismic"]["f_max"]:
                    A[i, col] = np.sqrt(source_psd(s, w[lane.j], p) * dw[lane.j])
                    k[i, col] = w[lane.j]
                phi[i, col] = ph
        else:
            i = SOURCES.index(lane.source)
            gs = g[lane.source]
            A[i, col] = np.sqrt(gs.variance[lane.j])
            k[i, col] = gs.k[lane.j]
            phi[i, col] = ph
    return Harmonic(A, k, phi, p["seismic"], p["irregularity"]["fade_in"], delays(p))
