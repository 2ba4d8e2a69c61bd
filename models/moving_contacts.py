"""The moving wheel-rail contacts on the structure side.

For the contacts at the current axle positions this module gives the
interpolation operators from the structure DOFs to the rail displacement at
every contact, and the structure-side terms of the no-jump condition: the
wheelset's vertical and roll inertia and the static wheel loads, carried by
the rails as moving masses (docs/architecture.md, the paper's M(t)).

No jump: the wheel's vertical position at contact c is
``w_c = Hz_c u + r_c`` with ``r_c`` the vertical irregularity of that rail.
Following the contact at speed v, ``w' = Hz u' + v Hz1 u + r'`` and
``w'' = Hz u'' + 2 v Hz1 u' + v^2 Hz2 u + r''`` (Hz1, Hz2: x-derivatives of
the interpolation).  Per axle the wheelset inertia seen at its two contacts is
``Mc = m/4 [[1, 1], [1, 1]] + Ix/(4 b0^2) [[1, -1], [-1, 1]]`` (z = (wL+wR)/2,
roll = (wL - wR)/(2 b0)), which adds ``Hz^T Mc Hz`` to the mass,
``2 v Hz^T Mc Hz1`` to the damping and ``v^2 Hz^T Mc Hz2`` to the stiffness.
The vertical wheel-rail force on the wheel (compression positive) is
``Q = W + Mc w'' - Fz`` where Fz is the suspension force the vehicle sends.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass
class ContactOps:
    """Sparse (n_contacts, n_dof) interpolation operators at one instant."""

    Hz: sp.csr_matrix
    Hz1: sp.csr_matrix
    Hz2: sp.csr_matrix
    Hy: sp.csr_matrix
    Hy1: sp.csr_matrix
    Hy2: sp.csr_matrix

    def __post_init__(self):
        self._L = self._L1 = self._L2 = None
        self.stacked = None  # [L; L1; L2] as one array, if the structure gives it

    @classmethod
    def from_rows(cls, d0, d1, d2):
        """From dense rows over [vertical; lateral] contact rows and their
        first and second x-derivatives (the H's are views)."""
        n = len(d0) // 2
        ops = cls(d0[:n], d1[:n], d2[:n], d0[n:], d1[n:], d2[n:])
        ops._L, ops._L1, ops._L2 = d0, d1, d2
        return ops

    @property
    def L(self):
        """Rows for the port inputs [w; eta] (vertical then lateral)."""
        if self._L is None:
            self._L = _vstack(self.Hz, self.Hy)
        return self._L

    @property
    def L1(self):
        if self._L1 is None:
            self._L1 = _vstack(self.Hz1, self.Hy1)
        return self._L1

    @property
    def L2(self):
        if self._L2 is None:
            self._L2 = _vstack(self.Hz2, self.Hy2)
        return self._L2


def _vstack(a, b):
    if sp.issparse(a):
        return sp.vstack([a, b]).tocsr()
    return np.vstack([a, b])


@dataclass
class Axles:
    """What the structure needs to know of a train: the axle layout, speed
    and, per axle, the unsprung mass, its roll inertia, the half distance of
    the contacts and the static load of each wheel (docs/architecture.md: the
    vehicle publishes these, the structure carries them)."""

    offset: np.ndarray  # axle x relative to the rear axle, m (n_axles,)
    speed: float  # m/s
    unsprung_mass: np.ndarray  # kg per axle
    roll_inertia: np.ndarray  # kg m^2 per axle
    half_contact: np.ndarray  # b0, m per axle
    wheel_load: np.ndarray  # static load per wheel, N (n_axles,)

    @property
    def n_axles(self) -> int:
        return len(self.offset)

    @property
    def n_contacts(self) -> int:
        return 2 * self.n_axles

    @property
    def span(self) -> float:
        return float(self.offset[-1] - self.offset[0])


def start_positions(layout, axles: Axles, front_gap: float) -> np.ndarray:
    """x of every axle at t = 0: the front axle ``front_gap`` before the bridge."""
    return layout.bridge_start - front_gap - (axles.offset[-1] - axles.offset)


def crossing_time(layout, x0_rear: float, speed: float, rear_gap: float) -> float:
    """Time until the rear axle (at x0_rear at t = 0) is ``rear_gap`` beyond
    the bridge end."""
    return (layout.bridge_end + rear_gap - x0_rear) / speed


class Contacts:
    """Contact geometry and wheelset terms of a train on a structure."""

    def __init__(self, structure, axles: Axles, front_gap: float, shaken: bool = False,
                 motion=None):
        """``shaken``: the wheelsets' vertical inertia takes the effective
        earthquake force (seismic.formulation = "consistent"); ``motion``: the
        quasi-static motion with wave passage (models.ground.QuasiStatic;
        None: uniform ground motion)."""
        self.motion = motion
        self.structure = structure
        self.axles = axles
        self.x0 = start_positions(structure.layout, axles, front_gap)  # (n_axles,)
        self.speed = axles.speed
        self.n = axles.n_contacts
        self.Mc = wheelset_inertia(axles)
        self.W = np.repeat(axles.wheel_load, 2)  # per contact
        # vertical mass per contact under a uniform vertical ground
        # translation (m/2 per wheel; the roll part cancels), 0 if not shaken
        # (unused with wave passage: the wheels follow the rails' absolute motion)
        self.ground_mass = (self.Mc @ np.ones(self.n)) * float(shaken)

    def axle_x(self, t: float) -> np.ndarray:
        return self.x0 + self.speed * t

    def ground(self, values) -> np.ndarray:
        """The ground accelerations the structure's seismic load multiplies:
        (2, lanes) lateral and vertical, or with wave passage (2 n_supports,
        lanes) per support (models.ground)."""
        if self.motion is None:
            return np.vstack([values.ag["seismic_y"], values.ag["seismic_z"]])
        return self.motion.stacked(values)

    def duration(self, rear_gap: float) -> float:
        """Time until the rear axle is ``rear_gap`` beyond the bridge end."""
        return crossing_time(self.structure.layout, self.x0[0], self.speed, rear_gap)

    def on_bridge(self, t) -> np.ndarray:
        """True while any axle is on the bridge."""
        lay = self.structure.layout
        t = np.asarray(t, dtype=float)
        front = self.x0[-1] + self.speed * t
        rear = self.x0[0] + self.speed * t
        return (front >= lay.bridge_start) & (rear <= lay.bridge_end)

    def ops(self, t: float) -> ContactOps:
        return self.structure.contact_ops(self.axle_x(t))


def wheelset_inertia(axles: Axles) -> sp.csr_matrix:
    """Block-diagonal contact-level wheelset inertia Mc (n_contacts square)."""
    m, ix, b0 = axles.unsprung_mass, axles.roll_inertia, axles.half_contact
    blocks = []
    for a in range(axles.n_axles):
        t = m[a] / 4.0 * np.ones((2, 2))
        r = ix[a] / (4.0 * b0[a] ** 2) * np.array([[1.0, -1.0], [-1.0, 1.0]])
        blocks.append(t + r)
    return sp.block_diag(blocks, format="csr")


def rail_irregularity(values):
    """Per-contact irregularities (n_contacts, lanes) from excitation Values at
    the axles: vertical ``[r, r', r'']`` (left/right = profile +- cross level
    / 2) and lateral (alignment +- gauge / 2), with first and second
    derivatives; computed once per Values object."""
    cached = values._rail
    if cached is None:
        def sides(mean, diff, q):
            left, right = q[mean] + 0.5 * q[diff], q[mean] - 0.5 * q[diff]
            return np.stack([left, right], axis=1).reshape(-1, left.shape[-1])

        qs = (values.r, values.dr, values.ddr)
        cached = values._rail = ([sides("vertical", "cross_level", q) for q in qs],
                                 [sides("alignment", "gauge", q) for q in qs])
    return cached
