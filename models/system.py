"""A scenario's physical system: train, structure and their contacts.

The structure side (``StructureSystem``) needs only the train's axle data,
so the structure FMU builds it from what the vehicle publishes; ``System``
adds the train itself (monolithic solver, vehicle FMU, modes).
"""
from __future__ import annotations

import hashlib
import json
from functools import cached_property
from pathlib import Path

import numpy as np

from . import ground
from .cache_dir import CACHE  # precomputed modal reductions (models.cache_dir)
from .channels import StructureChannels, VehicleChannels, bridge_points, point_matrix
from .moving_contacts import Axles, Contacts
from .reduced import ReducedStructure
from .excitation import Zero
from .track_bridge import build_structure
from .train import build_train, car_sequence


class StructureSystem:
    """Structure model, contacts and bridge channels for a train's axles.

    ``structure`` is the model the solvers use (the full FE model, or its
    modal reduction), ``full`` the FE model itself."""

    def __init__(self, p: dict, axles: Axles, log=None, read_dirs=()):
        """read_dirs: folders with precomputed modal reductions, looked in
        before the cache (a structure FMU's resources)."""
        self.p = p
        self.axles = axles
        self.full, self.points, self.structure = _structure(p, axles, log, read_dirs)
        self.motion = ground.quasi_static(p, self.full)  # None: uniform ground motion
        self.contacts = Contacts(self.structure, axles, p["train"]["front_gap"],
                                 p["seismic"]["formulation"] == "consistent", self.motion)
        qs = None if self.motion is None else self.full.observation @ self.full.quasi_static
        self.structure_channels = StructureChannels(car_sequence(p), self.contacts.W, p,
                                                    self.points, qs)

    @cached_property
    def duration(self) -> float:
        """Run time: the rear axle ``rear_gap`` beyond the bridge end, s."""
        return self.contacts.duration(self.p["train"]["rear_gap"])

    def excite(self, excitation, t: float):
        return excitation(t, self.contacts.axle_x(t), self.axles.speed)

    def zero_values(self, lanes: int, t: float):
        return self.excite(Zero(lanes, None if self.motion is None else self.motion.n), t)


# The structure model of the last scenario, kept for the process: every batch
# of a run builds a StructureSystem of the same scenario (each FMU instance,
# each monolithic batch), and the FE model and its reduction depend on the
# parameters and the axles' span and count only.  A reduction read from a
# unit's resources (read_dirs) is the one the cache holds under the same key
# (models.reduced), so the folder it came from is not part of the key.  One
# entry: a paper reduction is some 180 MB.
_SHARED: dict = {}


def _structure(p: dict, axles: Axles, log, read_dirs):
    """(full FE model, bridge points, the model the solvers use), built once
    per process for the same parameters and axles' span and count."""
    key = json.dumps([p, float(axles.span), int(axles.n_contacts)], sort_keys=True,
                     default=_digest)
    if key not in _SHARED or _file_gone(_SHARED[key][2]):
        _SHARED.clear()
        full = build_structure(p, axles.span)
        points = bridge_points(full, p)
        full.observation = point_matrix(points, full.n_dof)
        structure = full
        if p["solver"]["structure"] == "modal":
            s = p["solver"]
            structure = ReducedStructure(full, full.observation, axles.n_contacts,
                                         s["modal_cutoff"], s["residual_band"], CACHE, log,
                                         s["residual_order"], read_dirs)
        _SHARED[key] = (full, points, structure)
    return _SHARED[key]


def _file_gone(structure) -> bool:
    """Whether the file a kept reduction was read from is gone: a unit's
    resources folder (read_dirs) lives as long as the host keeps the unit
    extracted, and fmus.build copies the file into the next unit it builds,
    so the entry is made again (from the cache, or the read_dirs now given)."""
    path = getattr(structure, "cache_file", None)
    return path is not None and not Path(path).exists()


def _digest(x) -> str:
    """A parameter value JSON does not know, as text for the key (an array by
    the digest of its bytes, not its abbreviated repr)."""
    if isinstance(x, np.ndarray):
        return f"{x.dtype}{x.shape}" + hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest()
    return repr(x)


class System(StructureSystem):
    """Train and structure of a scenario."""

    def __init__(self, p: dict, log=None):
        self.train = build_train(p)
        super().__init__(p, self.train.axles(), log)
        self.vehicle_channels = VehicleChannels(self.train.port, self.train.car_types)

    @property
    def channels(self) -> list:
        return self.vehicle_channels.channels + self.structure_channels.channels
