"""The excitation of a batch at one instant (what every generator returns)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..parameters import GROUND_SOURCES as GROUND
from ..parameters import TRACK_SOURCES as TRACK


@dataclass
class Values:
    """Excitation at one instant for a batch: track processes at every axle
    (n_axles, lanes) with first and second time derivatives, and the ground
    accelerations with their rates: (lanes,) under uniform ground motion, or
    (n_supports, lanes), one row per support, with wave passage
    (seismic.apparent_velocity finite, models.seismic.delays)."""

    r: dict
    dr: dict
    ddr: dict
    ag: dict
    dag: dict
    _rail: tuple | None = None  # per-contact form, cached by contact.rail_irregularity
    # wave passage (models.ground, set by the solver): the supports' (u, v, a),
    # each (2 n_supports, lanes), and the rails' quasi-static motion at the
    # contacts as contact inputs (r, r', rz'')
    ground: tuple | None = None
    quasi_static: tuple | None = None


def zeros(n_axles, lanes, n_supports: int | None = None) -> Values:
    z = lambda: {s: np.zeros((n_axles, lanes)) for s in TRACK}
    shape = lanes if n_supports is None else (n_supports, lanes)
    g = lambda: {s: np.zeros(shape) for s in GROUND}
    return Values(z(), z(), z(), g(), g())
