"""A scenario's physical system: train, structure and their contacts.

The structure side (``StructureSystem``) needs only the train's axle data,
so the structure FMU builds it from what the vehicle publishes; ``System``
adds the train itself (monolithic solver, vehicle FMU, modes).
"""
from __future__ import annotations

from functools import cached_property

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
        self.full = build_structure(p, axles.span)
        self.points = bridge_points(self.full, p)
        self.full.observation = point_matrix(self.points, self.full.n_dof)
        if p["solver"]["structure"] == "modal":
            s = p["solver"]
            self.structure = ReducedStructure(self.full, self.full.observation,
                                              axles.n_contacts, s["modal_cutoff"],
                                              s["residual_band"], CACHE, log,
                                              s["residual_order"], read_dirs)
        else:
            self.structure = self.full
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


class System(StructureSystem):
    """Train and structure of a scenario."""

    def __init__(self, p: dict, log=None):
        self.train = build_train(p)
        super().__init__(p, self.train.axles(), log)
        self.vehicle_channels = VehicleChannels(self.train.port, self.train.car_types)

    @property
    def channels(self) -> list:
        return self.vehicle_channels.channels + self.structure_channels.channels
