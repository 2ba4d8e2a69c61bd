"""Natural frequencies of the structure and of the cars (checks against the
paper: girder 5.58 / 13.26 Hz, bridge lateral about 3.0 Hz, carbody DVFs in
Table 4)."""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from . import beam, seismic, vehicle


def structure_modes(structure, n: int = 60):
    """Lowest ``n`` undamped modes: frequencies (Hz) and shapes (n_dof, n)."""
    w2, phi = spla.eigsh(structure.K, k=n, M=structure.M, sigma=0.0, which="LM")
    order = np.argsort(w2)
    return np.sqrt(np.abs(w2[order])) / (2 * np.pi), phi[:, order]


def energy_fractions(structure, phi) -> dict:
    """Kinetic-energy share of each mode in girder vertical, girder lateral,
    pier lateral and girder torsion motion (from diagonal mass blocks)."""
    M = structure.M.tocsr()
    total = np.einsum("im,im->m", phi, M @ phi)

    def share(dofs):
        d = np.asarray(dofs)
        d = d[d >= 0]
        sub = M[d][:, d]
        return np.einsum("im,im->m", phi[d], sub @ phi[d]) / total

    g = structure.girders
    cat = lambda lines, c: np.concatenate([ln.dofs[:, c] for ln in lines])
    pier_y = np.concatenate([p.dofs[:, 0] for p in structure.piers]) if structure.piers \
        else np.array([], int)
    return {"girder_vertical": share(cat(g, beam.Z)), "girder_lateral": share(cat(g, beam.Y)),
            "pier_lateral": share(pier_y), "girder_torsion": share(cat(g, beam.RX))}


def bridge_frequencies(structure, n: int = 60, count: int = 5) -> dict:
    f, phi = structure_modes(structure, n)
    e = energy_fractions(structure, phi)
    vertical = f[e["girder_vertical"] > 0.5]
    lateral = f[(e["girder_lateral"] + e["pier_lateral"]) > 0.5]
    return {"girder_vertical_hz": [float(x) for x in vertical[:count]],
            "bridge_lateral_hz": [float(x) for x in lateral[:count]]}


def car_frequencies(c: dict, r0: float) -> dict:
    """Carbody modes of a car whose wheelsets are held by the track (rigid
    track, wheelsets fixed): bounce, pitch, lateral (lower sway), roll and
    yaw, each the mode with the largest share of that carbody motion."""
    Ks, _ = vehicle.suspension_matrices(c, r0)
    bodies = np.arange(15)
    K = Ks[np.ix_(bodies, bodies)]
    M = vehicle.free_mass(c)[np.ix_(bodies, bodies)]
    w2, V = sla.eigh(K, M)
    f = np.sqrt(np.abs(w2)) / (2 * np.pi)
    ke = V * (M @ V)  # kinetic-energy distribution of each mode over DOFs
    ke = ke / ke.sum(axis=0)
    pick = lambda i: float(f[np.argmax(ke[i])])
    # lateral and roll couple into a lower and an upper sway mode: the two
    # modes with the most carbody lateral + roll energy, in frequency order
    sway = sorted(np.argsort(ke[0] + ke[2])[-2:])
    return {"carbody_bounce_hz": pick(1), "carbody_pitch_hz": pick(3),
            "carbody_lateral_hz": pick(0), "carbody_roll_hz": pick(2),
            "carbody_yaw_hz": pick(4),
            "carbody_lower_sway_hz": float(f[sway[0]]),
            "carbody_upper_sway_hz": float(f[sway[1]]),
            "bogie_bounce_hz": pick(6), "bogie_pitch_hz": pick(8)}


def all_frequencies(system) -> dict:
    p = system.p
    cars = {}
    for t in dict.fromkeys(system.train.car_types):
        cars[t] = car_frequencies(p[t], p["wheel_rail"]["wheel_radius"])
    return {"structure": bridge_frequencies(system.full), "vehicles": cars}


def seismic_resonances(system, component: int, floor: float = 0.01,
                       max_zeta: float = 0.5, cars: bool = True) -> list:
    """The resonances a ground acceleration in direction ``component`` (0
    lateral, 1 vertical) excites in the seismic band: (f Hz, damping ratio)
    of the structure modes of the solvers' modal model (models.reduced, or
    the FE model's own modes for ``solver.structure = "full"``) and of the
    car modes on rigid track that matter.  A mode matters if its share of
    the response, estimated as meff S_g(w) w / zeta (effective mass
    (phi^T M iota)^2, ground PSD at the mode; the variance of its modal
    acceleration under white noise of that level), is at least ``floor`` of
    the largest in its system (structure, or a car), and if it is resonant
    (zeta <= max_zeta: a broader one is resolved by the even background).
    Damping ratios from the modal damping phi^T C phi / (2 w): the
    structure's C is not proportional (track dampers), its diagonal is the
    usual estimate of the half-power width 2 zeta f.  ``cars = False``: the
    structure's modes only."""
    p = system.p
    s = p["seismic"]
    w, zeta, gamma = _structure_modal_data(system)
    if gamma.shape[1] > 2:  # wave passage: per support; their sum is the rigid translation
        gamma = gamma.reshape(len(gamma), 2, -1).sum(axis=2)
    groups = [(w, zeta, gamma)]
    groups += [_car_modal_data(p[t], p["wheel_rail"]["wheel_radius"])
               for t in dict.fromkeys(system.train.car_types) if cars]
    out = []
    for w, zeta, gamma in groups:
        f = w / (2 * np.pi)
        band = (f > 0) & (f < s["f_max"])
        q = gamma[:, component] ** 2 * seismic.psd("y", w, s) * w / np.maximum(zeta, 1e-4)
        q = np.where(band, q, 0.0)
        if q.max() <= 0:
            continue
        keep = (q >= floor * q.max()) & (zeta <= max_zeta)
        out += [(float(a), float(z)) for a, z in zip(f[keep], zeta[keep])]
    return sorted(out)


def _structure_modal_data(system):
    """(w rad/s, zeta, Phi^T S) of the structure's modes (M-orthonormal)."""
    s = system.structure
    if hasattr(s, "w2"):  # the reduced model keeps them
        w = np.sqrt(s.w2)
        return w, np.diag(s.Cqq) / (2 * w), s.PhiS
    full = system.full
    f_cut = system.p["seismic"]["f_max"] * 1.5
    n = 40
    while True:
        f, phi = structure_modes(full, min(n, full.n_dof - 2))
        if f.max() >= f_cut or n >= full.n_dof - 2:
            break
        n *= 2
    w = 2 * np.pi * f
    zeta = np.einsum("im,im->m", phi, full.C @ phi) / (2 * w)
    return w, zeta, phi.T @ full.seismic


def car_rigid_track_modes(c: dict, r0: float):
    """(w rad/s, zeta, V M-orthonormal, M) of a car's carbody and bogies on
    rigid track (wheelsets held), lowest first."""
    Ks, Cs = vehicle.suspension_matrices(c, r0)
    b = np.arange(15)
    K, C = Ks[np.ix_(b, b)], Cs[np.ix_(b, b)]
    M = vehicle.free_mass(c)[np.ix_(b, b)]
    w2, V = sla.eigh(K, M)  # M-orthonormal
    w = np.sqrt(np.abs(w2))
    zeta = np.einsum("im,im->m", V, C @ V) / (2 * np.maximum(w, 1e-12))
    return w, zeta, V, M


def _car_modal_data(c: dict, r0: float):
    """(w, zeta, Phi^T M iota) of a car's carbody and bogies on rigid track."""
    w, zeta, V, M = car_rigid_track_modes(c, r0)
    iota = np.zeros((15, 2))
    for i, name in enumerate(vehicle.FREE_NAMES[:15]):
        iota[i] = (name.endswith("_y"), name.endswith("_z"))
    return w, zeta, V.T @ (M @ iota)
