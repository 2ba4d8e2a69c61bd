"""The structure side of the wheel-rail coupling, shared by the monolithic
solver and the structure FMU.

The vehicle acts on the rails through its port outputs
``F = Dx x + Dv x' + Eu u + Ev u'`` (models.vehicle) with contact inputs
``u = [w; eta] = L u_s + r``.  The feedthrough part (Eu, Ev) depends on the
structure's own motion and is always treated implicitly here, in the
structure's matrices; the vehicle-state part is either assembled with the
vehicle (monolithic) or received from the vehicle unit and frozen over the
communication step (co-simulation), which is the only difference between the
two.  With the lateral creep damping (about 1e5 N s/m per wheel) in Ev this
keeps the exchange free of the added-damping instability of an explicit
coupling (docs/architecture.md).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import moving_contacts as contact_mod


def structure_block(model, contacts, t: float, Eu, Ev, convective: bool = True):
    """Structure matrices with the moving wheelsets and the vehicle
    feedthrough, at time t: (Ms, Cs, Ks, ops).

    Ms = M + Hz^T Mc Hz;  Cs = C + 2v Hz^T Mc Hz1 - L^T Ev L;
    Ks = K + v^2 Hz^T Mc Hz2 - L^T Eu L - v L^T Ev L1.
    ``convective=False`` drops the terms from following the contacts (v = 0),
    for the static state.  Dense arrays for a dense (reduced) model.
    """
    dense = getattr(model, "dense", False)
    ops = contacts.ops(t)
    v = contacts.speed if convective else 0.0
    M0, C0, K0 = model.matrices(contacts.axle_x(t), v)
    L, L1, Hz = ops.L, ops.L1, ops.Hz
    Eu, Ev = _csr(Eu), _csr(Ev)  # block diagonal per axle
    if dense:
        # one product with L^T per matrix: the operators are dense and wide
        n = contacts.n
        McHz = contacts.Mc @ Hz
        XC = -(Ev @ L)
        XC[:n] += 2 * v * (contacts.Mc @ ops.Hz1)
        XK = -(Eu @ L) - v * (Ev @ L1)
        XK[:n] += v**2 * (contacts.Mc @ ops.Hz2)
        return M0 + Hz.T @ McHz, C0 + L.T @ XC, K0 + L.T @ XK, ops
    HzT_Mc = Hz.T @ contacts.Mc
    LT = L.T
    Ms = M0 + HzT_Mc @ Hz
    Cs = C0 + 2 * v * (HzT_Mc @ ops.Hz1) - LT @ (Ev @ L)
    Ks = K0 + v**2 * (HzT_Mc @ ops.Hz2) - LT @ (Eu @ L) - v * (LT @ (Ev @ L1))
    return Ms, Cs, Ks, ops


def _csr(a):
    """a as a CSR matrix (already one: itself, no copy)."""
    return a if sp.issparse(a) and a.format == "csr" else sp.csr_matrix(a)


def irregularity_inputs(values):
    """Per-contact port-input irregularities: r = [rz; ry], r' and rz''
    (computed once per Values object: a step asks several times); with wave
    passage plus the rails' quasi-static motion at the contacts
    (``values.quasi_static``, models.ground), so the wheels follow the
    rails' absolute motion."""
    cached = getattr(values, "_inputs", None)
    if cached is None:
        rz, ry = contact_mod.rail_irregularity(values)
        cached = (np.vstack([rz[0], ry[0]]), np.vstack([rz[1], ry[1]]), rz[2])
        qs = getattr(values, "quasi_static", None)
        if qs is not None:
            cached = tuple(a + b for a, b in zip(cached, qs))
        values._inputs = cached
    return cached


def structure_load(model, contacts, t: float, ops, values, gravity, Eu, Ev,
                   f_rows=None) -> np.ndarray:
    """Loads on the structure at time t that do not depend on its motion or
    on the vehicle state: irregularity feedthrough, static wheel loads (lanes
    with gravity), wheelset inertia of the irregularity, ground motion (the
    effective force -M iota a_g on the structure, and with a shaken train
    on the wheelsets' vertical inertia, -Mc 1 a_gz at the contacts);
    ``f_rows``: forces at the contact rows to add (the frozen vehicle-state
    forces' part, Eg f_state), taken into the same product with L."""
    r, dr, rz2 = irregularity_inputs(values)
    static = contacts.W[:, None] * np.asarray(gravity, float)[None, :]
    S = model.seismic_load(contacts.axle_x(t))
    ag = contacts.ground(values)
    inertia = contacts.Mc @ rz2
    if contacts.motion is None:  # (with wave passage rz2 is the absolute motion)
        inertia = inertia + contacts.ground_mass[:, None] * ag[1][None, :]
    # Hz is the vertical rows of L (moving_contacts.ContactOps): one product
    g = Eu @ r + Ev @ dr
    if f_rows is not None:
        g += f_rows
    g[:len(static)] -= static + inertia
    return ops.L.T @ g + S @ ag


def port_inputs(ops, speed: float, u, ud, values, rows=None, vertical: bool = False):
    """Port inputs [w; eta] and their rates at the contacts from the
    structure state (material derivative following the contact); ``rows``:
    the state's contact rows (models.coupled_solver.ContactRows), if known,
    in place of the products with u and u'.  ``vertical``: w alone (the
    first n rows, the same values)."""
    r, dr, _ = irregularity_inputs(values)
    if rows is not None:
        R = rows.R
        if vertical:
            n = rows.n
            return rows.u[:n] + r[:n], rows.v[:n] + speed * rows.u[R:R + n] + dr[:n]
        return rows.u[:R] + r, rows.v[:R] + speed * rows.u[R:2 * R] + dr
    w, wd = ops.L @ u + r, ops.L @ ud + speed * (ops.L1 @ u) + dr
    if vertical:
        n = ops.Hz.shape[0]
        return w[:n], wd[:n]
    return w, wd


def rail_vertical_accelerations(ops, speed: float, u, ud, ua, rows=None):
    """The rails' vertical acceleration at the contacts following them,
    Hz u'' + 2 v Hz1 u' + v^2 Hz2 u, (n, lanes); ``rows`` as for
    port_inputs."""
    if rows is not None:
        n, R = rows.n, rows.R
        return rows.a[:n] + (2 * speed) * rows.v[R:R + n] + speed**2 * rows.u[2 * R:2 * R + n]
    return ops.Hz @ ua + 2 * speed * (ops.Hz1 @ ud) + speed**2 * (ops.Hz2 @ u)


def wheel_vertical_accelerations(ops, speed: float, u, ud, ua, values, rows=None):
    """The vertical rows of port_accelerations, (n, lanes)."""
    rz, _ = contact_mod.rail_irregularity(values)
    out = rail_vertical_accelerations(ops, speed, u, ud, ua, rows) + rz[2]
    qs = getattr(values, "quasi_static_accel", None)  # wave passage (models.ground)
    return out if qs is None else out + qs[:len(out)]


def port_accelerations(ops, speed: float, u, ud, ua, values):
    """Second time derivative of the port inputs following the contacts:
    the rails' acceleration at the contacts, L u'' + 2 v L1 u' + v^2 L2 u
    (vertical rows then lateral), plus the irregularities' (with wave
    passage also the rails' quasi-static acceleration, models.ground)."""
    rz, ry = contact_mod.rail_irregularity(values)
    a = ops.L @ ua + (2 * speed) * (ops.L1 @ ud) + speed**2 * (ops.L2 @ u)
    n = len(a) // 2
    out = np.vstack([a[:n] + rz[2], a[n:] + ry[2]])
    qs = getattr(values, "quasi_static_accel", None)
    return out if qs is None else out + qs


def vertical_contact_force(contacts, ops, u, ud, ua, values, Fz, gravity,
                           rows=None) -> np.ndarray:
    """Vertical wheel-rail force on each wheel, compression positive:
    Q = W + Mc w'' - Fz, with w'' the wheel's vertical acceleration (with a
    shaken train, its absolute acceleration: the relative one + a_gz; with
    wave passage w'' is absolute, the rails' quasi-static motion in rz2);
    ``rows`` as for port_inputs."""
    _, _, rz2 = irregularity_inputs(values)
    wdd = rail_vertical_accelerations(ops, contacts.speed, u, ud, ua, rows) + rz2
    ground = contacts.ground_mass[:, None] * values.ag["seismic_z"][None, :] if \
        contacts.motion is None else 0.0
    return (contacts.W[:, None] * np.asarray(gravity, float)[None, :] + contacts.Mc @ wdd
            + ground - Fz)
