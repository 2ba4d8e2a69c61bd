"""A train: cars in a row, their axle layout, static loads and port model.

Cars are numbered from the rear: the rear motor car J1, trailers 1..N_v,
then the front motor car J2 (paper Sec. 2.1).  Axles are numbered from the
rear of the train; contact ``2a + s`` is axle ``a`` on the left (s = 0) or
right (s = 1) rail.  The train is not coupled between cars (as in the
paper); its axle layout uses the distance between adjacent axles of coupled
cars.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import variants, vehicle  # variants: the cars' sprung parts (car_port)
from .moving_contacts import Axles
from .parameters import G


@dataclass
class Train:
    car_types: list  # "motor" / "trailer", from the rear
    car_params: list  # parameter dicts per car
    axle_offset: np.ndarray  # axle x relative to the rear axle, m (n_axles,)
    speed: float  # m/s
    port: vehicle.PortModel  # inputs [w of all contacts, eta of all contacts]
    variant: str = "ice3_23dof"

    @property
    def n_cars(self) -> int:
        return len(self.car_types)

    @property
    def n_axles(self) -> int:
        return len(self.axle_offset)

    @property
    def n_contacts(self) -> int:
        return 2 * self.n_axles

    @property
    def axle_span(self) -> float:
        return float(self.axle_offset[-1] - self.axle_offset[0])

    def per_axle(self, key: str) -> np.ndarray:
        return np.repeat([c[key] for c in self.car_params], vehicle.WHEELSETS)

    def axles(self) -> Axles:
        """The axle data the structure carries (published by the vehicle)."""
        return Axles(self.axle_offset.copy(), self.speed, self.per_axle("wheelset_mass"),
                     self.per_axle("wheelset_Ix"), self.per_axle("b0"),
                     self.per_axle("axle_load") * G / 2.0)

    def axle_data(self) -> dict:
        """Per-axle data the vehicle publishes and the structure carries
        (the keys of fmus.interface.AXLE_DATA), each (n_axles,)."""
        ax = self.axles()
        return dict(offset=ax.offset, unsprung_mass=ax.unsprung_mass,
                    roll_inertia=ax.roll_inertia, yaw_inertia=self.per_axle("wheelset_Iz"),
                    half_contact=ax.half_contact, wheel_load=ax.wheel_load,
                    axle_load=self.per_axle("axle_load"), creep_f11=self.per_axle("f11"),
                    creep_f22=self.per_axle("f22"))

    @property
    def static_wheel_load(self) -> np.ndarray:
        """Static load of each wheel (N), per contact: axle load g / 2."""
        return np.repeat(self.per_axle("axle_load") * G / 2.0, 2)



def axles_from_data(a: dict, speed: float) -> Axles:
    """The structure's Axles from published axle data (Train.axle_data)."""
    return Axles(a["offset"], speed, a["unsprung_mass"], a["roll_inertia"],
                 a["half_contact"], a["wheel_load"])


def wheelset_cars(a: dict) -> list:
    """Per-car wheelset parameters (the keys models.vehicle.wheelset_port
    reads) from published axle data (Train.axle_data)."""
    w = vehicle.WHEELSETS
    return [dict(wheelset_mass=a["unsprung_mass"][k], wheelset_Iz=a["yaw_inertia"][k],
                 b0=a["half_contact"][k], f11=a["creep_f11"][k], f22=a["creep_f22"][k],
                 axle_load=a["axle_load"][k])
            for k in range(0, len(a["offset"]), w)]


def car_sequence(p: dict) -> list:
    tr = p["train"]
    seq = ["motor"] + ["trailer"] * tr["n_trailers"]
    if tr["n_motor_cars"] == 2:
        seq.append("motor")
    return seq


def build_train(p: dict) -> Train:
    types = car_sequence(p)
    params = [p[t] for t in types]
    speed = p["train"]["speed_kmh"] / 3.6
    offsets, x_rear = [], 0.0
    for c in params:
        ax = vehicle.axle_offsets(c)
        offsets.append(x_rear - ax[0] + ax)
        x_rear = offsets[-1][-1] + p["train"]["axle_gap"]
    variant = p["train"]["vehicle_model"]
    ports = [variants.car_port(variant, c, p["wheel_rail"], speed) for c in params]
    port = vehicle.reorder_inputs_by_kind(vehicle.stack_ports(ports), len(types),
                                          ports[0].n_contacts)
    return Train(types, params, np.concatenate(offsets), speed, port, variant)
