"""Slab track and bridge finite-element model (paper Sec. 2.2, 3.3-3.7).

Two rails, slab segments, simply supported girders (five DOFs per node) and
piers (three DOFs per node), all Bernoulli-Euler beams; discrete fasteners
between rail and slab, a continuous CA layer between slab and girder, bearings
between girder ends and pier tops (or abutments), Rayleigh damping of girders
and piers, and slab track on subgrade on both approaches.

The result is a linear time-invariant model ``M u'' + C u' + K u = f``; the
moving train enters through contact interpolation (:meth:`Structure.rail_rows`)
in the solvers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import beam
from .assembly import Assembler
from .moving_contacts import ContactOps


@dataclass
class BeamLine:
    """Nodes of one beam: positions (x for track beams, height for piers) and
    the global DOF index of every node DOF (-1 = fixed)."""

    name: str
    pos: np.ndarray
    dofs: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.pos)


@dataclass
class Layout:
    """Longitudinal geometry in metres from the left end of the track."""

    x_nodes: np.ndarray  # rail node positions
    bridge_start: float
    bridge_end: float
    supports: np.ndarray  # x of abutments and piers, n_spans + 1
    span_nodes: list  # rail-node index ranges (start, stop) of every span

    @property
    def length(self) -> float:
        return float(self.x_nodes[-1])


def make_layout(p: dict, train_axle_span: float) -> Layout:
    """Node grid: approaches long enough for the whole train plus a margin."""
    spacing = p["fastener"]["spacing"]
    tr, br, ap = p["train"], p["bridge"], p["approach"]
    left = tr["front_gap"] + train_axle_span + ap["margin"]
    right = tr["rear_gap"] + train_axle_span + ap["margin"]
    n_left = int(np.ceil(left / spacing))
    n_right = int(np.ceil(right / spacing))
    n_span = max(1, int(round(br["span"] / spacing)))
    pieces = [np.arange(n_left + 1) * spacing]
    x0 = pieces[0][-1]
    supports = [x0]
    span_nodes = []
    start = n_left
    for _ in range(br["n_spans"]):
        xs = x0 + np.linspace(0.0, br["span"], n_span + 1)
        pieces.append(xs[1:])
        span_nodes.append((start, start + n_span + 1))
        start += n_span
        x0 = xs[-1]
        supports.append(x0)
    pieces.append(x0 + np.arange(1, n_right + 1) * spacing)
    x = np.concatenate(pieces)
    return Layout(x, supports[0], supports[-1], np.array(supports), span_nodes)


@dataclass
class Structure:
    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    layout: Layout
    rails: tuple  # (left, right) BeamLine
    slabs: list
    girders: list
    piers: list  # pier i sits under support i + 1 (supports 0 and n are abutments)
    seismic: np.ndarray  # (n_dof, 2) effective force per unit a_gy, a_gz; with wave
    # passage (n_dof, 2 G): per unit a_gy of supports 0..G-1, then a_gz of each
    rayleigh: tuple  # (alpha, beta)
    observation: sp.csr_matrix | None = None  # report-point rows, set by System
    quasi_static: np.ndarray | None = None  # (n_dof, 2 G) influence r_k (wave passage)

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    # -- the solver interface (shared with reduced.ReducedStructure) --------
    def matrices(self, x_axles=None, speed: float = 0.0):
        """M, C, K in the model's coordinates (constant for the full model)."""
        return self.M, self.C, self.K

    def seismic_load(self, x_axles=None) -> np.ndarray:
        return self.seismic

    def observe(self, x_axles=None) -> sp.csr_matrix:
        """Rows of the report points over the model's coordinates."""
        return self.observation

    def contact_ops(self, x_axles: np.ndarray):
        """Interpolation operators to the rail at every contact (2a + side)."""
        n = 2 * len(x_axles)
        mats = {k: [] for k in ("z", "z1", "z2", "y", "y1", "y2")}
        dofs = []
        for side in (0, 1):
            d, rows = self.rail_rows(side, x_axles, deriv=2)
            dofs.append(d)
            for k in mats:
                mats[k].append(rows[k])
        d = np.stack(dofs, axis=1).reshape(n, -1)  # interleave sides
        indptr = np.arange(n + 1) * d.shape[1]

        def csr(k):
            vals = np.stack(mats[k], axis=1).reshape(n, -1)
            return sp.csr_matrix((vals.ravel(), d.ravel(), indptr), shape=(n, self.n_dof))

        return ContactOps(csr("z"), csr("z1"), csr("z2"), csr("y"), csr("y1"), csr("y2"))

    def rail_rows(self, side: int, x: np.ndarray, deriv: int = 2):
        """DOF indices (n, 10) and interpolation rows on rail ``side`` (0 left,
        1 right) at positions ``x`` (n,).  Rows are dicts of (n, 10) arrays:
        'y', 'z' and their x-derivatives 'y1', 'z1', 'y2', 'z2'."""
        return line_rows(self.rails[side], x, deriv)

    def point_rows(self, line: BeamLine, x: float):
        dofs, rows = line_rows(line, np.array([x]), deriv=0)
        return dofs[0], {k: v[0] for k, v in rows.items()}


def line_rows(line: BeamLine, x: np.ndarray, deriv: int = 2):
    x = np.asarray(x, dtype=float)
    pos = line.pos
    if np.any(x < pos[0] - 1e-9) or np.any(x > pos[-1] + 1e-9):
        raise ValueError(f"position outside {line.name} ({pos[0]:.2f} to {pos[-1]:.2f} m)")
    e = np.clip(np.searchsorted(pos, x, side="right") - 1, 0, len(pos) - 2)
    length = pos[e + 1] - pos[e]
    xi = (x - pos[e]) / length
    rows = beam.track_rows(xi, length, deriv=deriv)
    dofs = np.concatenate([line.dofs[e], line.dofs[e + 1]], axis=1)
    return dofs, rows


class _Numbering:
    def __init__(self):
        self.n = 0

    def take(self, n_nodes: int, per_node: int) -> np.ndarray:
        d = np.arange(self.n, self.n + n_nodes * per_node).reshape(n_nodes, per_node)
        self.n += n_nodes * per_node
        return d


def _slab_segments(layout: Layout) -> list:
    """Rail-node index ranges of the slab segments: one per span on the bridge,
    pieces of the same length on the approaches (joints above girder joints)."""
    n_nodes = len(layout.x_nodes)
    first, last = layout.span_nodes[0][0], layout.span_nodes[-1][1] - 1
    per = layout.span_nodes[0][1] - layout.span_nodes[0][0] - 1
    left = sorted({0, *range(first, 0, -per)})
    right = sorted({*range(last, n_nodes - 1, per), n_nodes - 1})
    segs = [(a, b + 1) for a, b in zip(left[:-1], left[1:])]
    segs += list(layout.span_nodes)
    segs += [(a, b + 1) for a, b in zip(right[:-1], right[1:])]
    return segs


def build_structure(p: dict, train_axle_span: float) -> Structure:
    """Assemble M, C, K of rails, slabs, girders and piers from parameters."""
    layout = make_layout(p, train_axle_span)
    x = layout.x_nodes
    nb = _Numbering()
    nd = beam.TRACK_NODE_DOFS
    rails = (BeamLine("left rail", x, nb.take(len(x), nd)),
             BeamLine("right rail", x, nb.take(len(x), nd)))
    slabs = [BeamLine(f"slab {i}", x[a:b], nb.take(b - a, nd))
             for i, (a, b) in enumerate(_slab_segments(layout))]
    girders = [BeamLine(f"girder {i + 1}", x[a:b], nb.take(b - a, nd))
               for i, (a, b) in enumerate(layout.span_nodes)]
    br = p["bridge"]
    n_pe = max(1, int(round(br["pier_height"] / br["pier_element"])))
    heights = np.linspace(0.0, br["pier_height"], n_pe + 1)
    piers = []
    for i in range(br["n_spans"] - 1):
        d = nb.take(n_pe + 1, beam.PIER_NODE_DOFS)
        d[0, :] = -1  # fixed base
        piers.append(BeamLine(f"pier {i + 1}", heights, d))
    # the base node DOFs were allocated then fixed: renumber compactly
    _compact([*rails, *slabs, *girders, *piers])
    n = 1 + max(int(l.dofs.max()) for l in [*rails, *slabs, *girders, *piers])

    asm = Assembler(n)
    bridge = Assembler(n)  # beam matrices of girders and piers, for Rayleigh damping
    _add_track_beams(asm, rails, p["rail"])
    _add_track_beams(asm, slabs, p["slab"], slab=True)
    _add_track_beams(bridge, girders, p["girder"])
    _add_piers(bridge, piers, p["pier"])
    _add_fasteners(asm, rails, slabs, p)
    _add_ca_layer(asm, slabs, girders, layout, p)
    _add_bearings(asm, girders, piers, p["bearing"], p["girder"]["bearing_offset"])

    Mb, Kb = bridge.matrix("M"), bridge.matrix("K")
    alpha, beta = rayleigh_coefficients(p["damping"])
    M = asm.matrix("M") + Mb
    K = asm.matrix("K") + Kb
    C = asm.matrix("C") + alpha * Mb + beta * Kb
    lines = [*rails, *slabs, *girders, *piers]
    R = None
    if np.isfinite(p["seismic"]["apparent_velocity"]):  # wave passage
        R = quasi_static_influence(K.tocsc(), _influence(n, lines),
                                   _support_groups(n, layout, lines, piers))
        iota = R
    else:
        iota = _influence(n, girders + piers if p["seismic"]["formulation"] == "paper"
                          else lines)
    # "paper": the girders' and piers' beam mass only (Mb has no other entries)
    seismic = -((Mb if p["seismic"]["formulation"] == "paper" else M) @ iota)
    return Structure(M.tocsr(), C.tocsr(), K.tocsr(), layout, rails, slabs, girders,
                     piers, seismic, (alpha, beta), quasi_static=R)


def _compact(lines) -> None:
    used = np.unique(np.concatenate([l.dofs[l.dofs >= 0] for l in lines]))
    remap = -np.ones(used.max() + 1, dtype=int)
    remap[used] = np.arange(len(used))
    for l in lines:
        ok = l.dofs >= 0
        l.dofs[ok] = remap[l.dofs[ok]]


def rayleigh_coefficients(d: dict) -> tuple:
    w1, w2 = 2 * np.pi * d["f1"], 2 * np.pi * d["f2"]
    z = d["ratio"]
    return 2 * z * w1 * w2 / (w1 + w2), 2 * z / (w1 + w2)


def _slab_torsion(s: dict) -> tuple:
    """St Venant rigidity and polar mass moment of a solid rectangular slab."""
    w, t = s["width"], s["thickness"]
    J = w * t**3 / 3.0 * (1 - 0.63 * t / w)
    G = s["E"] / (2 * (1 + 0.2))
    rho = s["mass"] / (w * t)
    return G * J, rho * w * t * (w**2 + t**2) / 12.0


def _add_track_beams(asm, lines, s, slab=False) -> None:
    GJ, rho_ip = _slab_torsion(s) if slab else (s["GJ"], s["rho_ip"])
    cache = {}
    for line in lines:
        for e, l in enumerate(line.lengths):
            key = round(l, 9)
            if key not in cache:
                cache[key] = beam.track_beam_matrices(l, s["E"], s["Iy"], s["Iz"], GJ,
                                                      s["mass"], rho_ip)
            k, m = cache[key]
            dofs = np.concatenate([line.dofs[e], line.dofs[e + 1]])
            asm.add("K", dofs, k)
            asm.add("M", dofs, m)


def _add_piers(asm, piers, s) -> None:
    for line in piers:
        for e, l in enumerate(line.lengths):
            k, m = beam.pier_beam_matrices(l, s["E"], s["I"], s["area"], s["mass"])
            dofs = np.concatenate([line.dofs[e], line.dofs[e + 1]])
            asm.add("K", dofs, k)
            asm.add("M", dofs, m)


def _node_point(py: float, pz: float) -> dict:
    """Rows over a track node's 5 DOFs for a point offset (py, pz) from the
    centroid: u_y = y - theta_x pz, u_z = z + theta_x py."""
    return {"y": np.array([1.0, 0, -pz, 0, 0]), "z": np.array([0, 1.0, py, 0, 0]),
            "rx": np.array([0, 0, 1.0, 0, 0])}


def _add_fasteners(asm, rails, slabs, p) -> None:
    f, r = p["fastener"], p["rail"]
    # slab nodes at each rail node position; a joint node carries two slab ends,
    # each of which takes half of the fastener
    owners = {}
    for s in slabs:
        for i, xx in enumerate(s.pos):
            owners.setdefault(round(xx, 6), []).append(s.dofs[i])
    for side, rail in enumerate(rails):
        py = r["half_spacing"] * (1 if side == 0 else -1)
        slab_pt = _node_point(py, r["height"])
        rail_pt = _node_point(0.0, 0.0)
        for i, xx in enumerate(rail.pos):
            ends = owners[round(xx, 6)]
            share = 1.0 / len(ends)
            for sd in ends:
                dofs = np.concatenate([rail.dofs[i], sd])
                for comp, k, c in (("y", f["ky"], f["cy"]), ("z", f["kz"], f["cz"]),
                                   ("rx", f["k_roll"], 0.0)):
                    row = np.concatenate([rail_pt[comp], -slab_pt[comp]])
                    asm.add_spring(dofs, row, share * k, share * c)


def _add_ca_layer(asm, slabs, girders, layout, p) -> None:
    """Continuous springs under the slab: onto the girder on the bridge, onto
    the (rigid) subgrade base on the approaches."""
    s, ca, ap = p["slab"], p["ca_layer"], p["approach"]
    zs = -s["thickness"] / 2  # slab bottom below the slab centroid
    zg = s["height"] - s["thickness"] / 2  # CA interface above the girder centroid
    w2 = s["width"] ** 2 / 12.0
    girder_at = {round(g.pos[0], 6): g for g in girders}
    units = {}  # element matrices by (length, component, on the bridge): most repeat

    def unit_of(l, comp, on_bridge):
        key = (l, comp, on_bridge)  # exact: the same matrices as computed one by one
        if key in units:
            return units[key]

        def upper(xi):
            rr = beam.track_rows(xi, l)
            return rr[comp] - zs * rr["rx"] if comp == "y" else rr[comp]

        def lower(xi):
            rr = beam.track_rows(xi, l)
            return rr[comp] - zg * rr["rx"] if comp == "y" else rr[comp]

        units[key] = beam.distributed_coupling(l, upper, lower if on_bridge else None)
        return units[key]

    for slab in slabs:
        g = girder_at.get(round(slab.pos[0], 6))
        on_bridge = g is not None and len(g.pos) == len(slab.pos)
        props = (ca["ky"], ca["kz"], ca["cy"], ca["cz"]) if on_bridge else \
            (ap["ky"], ap["kz"], ap["cy"], ap["cz"])
        for e, l in enumerate(slab.lengths):
            sd = np.concatenate([slab.dofs[e], slab.dofs[e + 1]])
            gd = np.concatenate([g.dofs[e], g.dofs[e + 1]]) if on_bridge else None
            for comp, k, c in (("y", props[0], props[2]), ("z", props[1], props[3]),
                               ("rx", props[1] * w2, props[3] * w2)):
                unit = unit_of(l, comp, on_bridge)
                dofs = sd if gd is None else np.concatenate([sd, gd])
                if k:
                    asm.add("K", dofs, k * unit)
                if c:
                    asm.add("C", dofs, c * unit)


def _add_bearings(asm, girders, piers, b, offset) -> None:
    """Girder end (5 DOFs, bearing at ``offset`` below its centroid) to the
    pier top (3 DOFs) or, at the abutments, to rigid ground."""
    g_pt = _node_point(0.0, -offset)
    ground = -np.ones(3, dtype=int)
    n_sp = len(girders)
    for i, g in enumerate(girders):
        for end, node in ((0, 0), (1, -1)):
            support = i + end  # 0 .. n_spans
            top = piers[support - 1].dofs[-1] if 0 < support < n_sp else ground
            dofs = np.concatenate([g.dofs[node], top])
            for comp, pier_row, k, c in (("y", [1.0, 0, 0], b["ky"], b["cy"]),
                                         ("z", [0, 1.0, 0], b["kz"], b["cz"]),
                                         ("rx", [0, 0, 1.0], b["krx"], b["crx"])):
                row = np.concatenate([g_pt[comp], -np.array(pier_row)])
                asm.add_spring(dofs, row, k, c)


def _influence(n: int, lines) -> np.ndarray:
    """Influence vectors iota (n_dof, 2) of a unit lateral / vertical ground
    translation on the DOFs of ``lines``: 1 on their y / z translations, 0 on
    the rotations (a rigid translation of the whole structure strains
    nothing, so K iota = 0 over all lines, checked in tests/test_seismic.py).

    The effective earthquake force under uniform ground motion is -M iota a_g
    (relative coordinates).  ``seismic.formulation = "paper"`` applies it to
    girders and piers only, with their beam mass (Eqs. 19-20); "consistent"
    to every structure mass (rails, slabs on the bridge and the approaches,
    girders, piers), the train's masses are loaded in models.coupled_solver
    and models.cosim_sides (docs/assumptions.md, A24)."""
    iota = np.zeros((n, 2))
    for line in lines:
        cols = (beam.Y, beam.Z) if line.dofs.shape[1] == beam.TRACK_NODE_DOFS else (0, 1)
        for k, c in enumerate(cols):
            d = line.dofs[:, c]
            iota[d[d >= 0], k] = 1.0
    return iota


def _support_groups(n: int, layout: Layout, lines, piers) -> np.ndarray:
    """Support group of every DOF (0 .. n_spans): a pier's DOFs belong to its
    support, every track-beam node to the nearest support, so the first
    abutment's bearings and the first approach's subgrade (the CA layer on
    rigid ground) belong to support 0, the last ones to support n_spans."""
    group = np.zeros(n, dtype=int)
    xs = layout.supports
    for line in lines:
        ok = line.dofs >= 0
        if line.dofs.shape[1] == beam.PIER_NODE_DOFS:
            k = next(i for i, pr in enumerate(piers) if pr is line) + 1
            group[line.dofs[ok]] = k
        else:
            near = np.abs(line.pos[:, None] - xs[None, :]).argmin(axis=1)
            group[line.dofs[ok]] = np.broadcast_to(near[:, None], line.dofs.shape)[ok]
    return group


def quasi_static_influence(K, iota: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Quasi-static influence vectors of multi-support excitation (n, 2 G):
    column d G + k is the static displacement of the structure when support
    group k translates by 1 in direction d (0 lateral, 1 vertical) and the
    others stay, r_k = -K_ff^-1 K_fg e_k (Chopra, Dynamics of Structures,
    Sec. 13.5).

    The fixed (ground) DOFs are not assembled, so K_fg is not at hand; but a
    rigid translation strains no element, so for an element touching the
    ground K_e,ff iota = -K_e,fg 1: the load -K_fg e_k is the part of
    K iota on the DOFs next to the ground of group k (only ground-connected
    elements contribute to K iota).  Summed over the groups, r = iota."""
    b = K @ iota  # (n, 2): -K_fg 1 of every direction
    G = int(group.max()) + 1
    B = np.zeros((K.shape[0], 2 * G))
    for d in (0, 1):
        for k in range(G):
            B[:, d * G + k] = np.where(group == k, b[:, d], 0.0)
    return spla.splu(sp.csc_matrix(K)).solve(B)
