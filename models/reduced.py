"""Reduced structure: retained modes plus residual (static-correction)
coordinates that follow the moving contacts.

The full FE model (track_bridge) has tens of thousands of DOFs, and every
pseudo-excitation lane would need a full solve per step.  Here the structure
displacement is approximated by

    u = Phi q + Psi(t) p,    Psi(t) = (K^-1 - Phi W^-2 Phi^T) N(t)^T

with Phi the modes below ``solver.modal_cutoff`` (M-orthonormal, W the
circular frequencies) and Psi the residual static shapes of unit loads at the
current contact rows N(t) (vertical and lateral rail interpolation at every
wheel).  Psi is M- and K-orthogonal to Phi, so a Galerkin projection gives

    [I, 0; 0, Mp] [q; p]'' + [Cqq, Cqp; Cpq, Cpp] [q; p]' + [W^2, 0; 0, G] [q; p]
        = [Phi^T f; Psi^T f]

with G = N (K^-1 - Phi W^-2 Phi^T) N^T the residual flexibility at the
contacts (so a quasi-static p equals the contact force and the rail at the
contacts moves by Phi_c q + G p), Mp = N Psi_J^T M Psi_J N^T and
Cpp = N Psi_J^T C Psi_J N^T its residual mass and damping, and
Cqp = Phi^T C Psi_J N^T the damping coupling (the track's dampers make C
non-proportional).  All rail-DOF quantities (subscript J) are computed once,
in bands of ``solver.residual_band`` metres, and interpolated to the
contacts at every step, for the row pairs close enough to couple.  The
basis moves with the train; its time derivative adds convective damping
and stiffness terms (``matrices``).

One static shape per contact makes the receptance at the contact exact at
zero frequency only; with the track's fastener and CA dampers its error
grows with frequency (1.2 % at 40 Hz, 7 % at 100 Hz vertically, 12 %
laterally; the report channels' PEM SDs stay within 1.5 %, A20).
``solver.residual_order`` adds Krylov shapes per contact row, each made
M- and K-orthogonal to the modes with the same residual projection:
order 2 adds ``P_r C Psi1`` (the first-order term of the damped
receptance), order 3 also ``P_r M Psi1``.  The ``modal`` structure
is verified against the ``full`` one in tests/test_reduced.py.
"""
from __future__ import annotations

import hashlib
import os
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import beam
from .moving_contacts import ContactOps

# rail DOF components that enter the contact rows, in J order
_RAIL_COMPONENTS = (beam.Z, beam.RY, beam.Y, beam.RZ)


class ReducedStructure:
    """Same interface as track_bridge.Structure for the solvers, with dense
    matrices (a few hundred coordinates)."""

    dense = True

    def __init__(self, full, observation: sp.csr_matrix, n_contacts: int, cutoff_hz: float,
                 band_m: float, cache_dir: Path | None = None, log=None, order: int = 1,
                 read_dirs=()):
        """cache_dir: where the reduction is kept once built; read_dirs:
        folders looked in first (a structure FMU's resources)."""
        self.full = full
        self.layout = full.layout
        self.order = order  # residual shapes per contact row
        self.n_rows = 2 * n_contacts  # contact rows: vertical, lateral per wheel
        self.band_m = band_m
        data, self.cache_file = _load_or_build(full, observation, cutoff_hz, band_m, cache_dir,
                                               log, order, read_dirs)
        self.bands = _Bands(data.band)
        self.w2, self.PhiJ, self.J, self.Cqq = data.w2, data.PhiJ, data.J, data.Cqq
        self.CqJ, self.PhiS, self.SJ = data.CqJ, data.PhiS, data.SJ
        self.PhiP, self.PsiP = data.PhiP, data.PsiP
        self.n_modes = len(self.w2)
        self._dof2j = -np.ones(full.n_dof, dtype=int)
        self._dof2j[self.J] = np.arange(len(self.J))
        self._rails = _RailRows(full, self._dof2j)
        # everything a contact row reads at its four rail DOFs, rail-DOF-major
        # (a step gathers rows, not columns): modes, then per level the damping
        # coupling to the modes, the seismic load and the report points
        m, L = self.n_modes, order
        self._per_j = np.ascontiguousarray(np.hstack(
            [self.PhiJ] + [c.T for c in self.CqJ] + list(self.SJ) + [c.T for c in self.PsiP]))
        ends = np.cumsum([0, m, L * m, L * self.SJ[0].shape[1], L * self.PsiP[0].shape[0]])
        self._cols = {k: slice(a, b) for k, a, b in zip(("phi", "cq", "s", "p"), ends[:-1],
                                                          ends[1:])}
        self._cache = {}
        self._last = None  # (j, pairs, G, gathered rows) of the last instant, reused
        self._pairs = _RowPairs(band_m + 2 * np.diff(full.rails[0].pos).max())

    # -- interface ------------------------------------------------------
    @property
    def n_dof(self) -> int:
        return self.n_modes + self.order * self.n_rows

    def _local(self, x_axles) -> "_Instant":
        """The contact rows at x_axles; the last two instants are remembered
        (a step asks at its end and, for Wilson-theta, at t + theta dt)."""
        key = np.asarray(x_axles, float).tobytes()
        if key not in self._cache:
            if len(self._cache) >= 2:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = _Instant(self, np.asarray(x_axles, float))
        return self._cache[key]

    def parts(self, x_axles, speed: float = 0.0):
        """The blocks of M, C, K that move with the contacts (``matrices``):
        (Mp, Cp, Kp, Cqp, Kqp); Kqp is zero without speed.  The other blocks
        are constant: I, Cqq and diag(w2) over the modes, zero below Kqp."""
        loc = self._local(x_axles)
        key = ("parts", float(speed))
        if key not in loc.memo:
            Cqp = loc.rows("cq", 0).T
            Kqp = np.zeros_like(Cqp)
            if self.order == 1:  # one level: the sums at the row pairs, then dense
                pv, v = loc.pair_values, speed
                Mp, Cp, Kp = pv("M11", 0, 0), pv("C11", 0, 0), pv("K11", 0, 0)
                if speed:
                    Cp = Cp + 2 * v * pv("M11", 0, 1)
                    Kp = Kp + v**2 * pv("M11", 0, 2) + v * pv("C11", 0, 1)
                    Kqp = v * loc.rows("cq", 1).T
                Mp, Cp, Kp = (loc.dense(a) for a in (Mp, Cp, Kp))
            else:
                Kp, Mp, Cp = loc.levels("K"), loc.levels("M"), loc.levels("C")
                if speed:
                    v = speed
                    Cp = Cp + 2 * v * loc.levels("M", 1)
                    Kp = Kp + v**2 * loc.levels("M", 2) + v * loc.levels("C", 1)
                    Kqp = v * loc.rows("cq", 1).T
            loc.memo[key] = (Mp, Cp, Kp, Cqp, Kqp)
        return loc.memo[key]

    def matrices(self, x_axles, speed: float = 0.0):
        """M, C, K over [q; p] with the contacts at x_axles.  The residual
        shapes move with the contacts at ``speed``: with the basis
        B(t) = [Phi, Psi_J N(t)^T], x' = B xi' + B' xi and B' = v Psi_J N1^T, so
        the projection adds 2 v B^T M B' to the damping and v^2 B^T M B'' +
        v B^T C B' to the stiffness (the damping of a deflection that travels
        with the wheel; the modes are M-orthogonal to the residual shapes)."""
        Mp, Cp, Kp, Cqp, Kqp = self.parts(x_axles, speed)
        m = self.n_modes
        Z = np.zeros((m, len(Kp)))
        M = np.block([[np.eye(m), Z], [Z.T, Mp]])
        C = np.block([[self.Cqq, Cqp], [Cqp.T, Cp]])
        K = np.block([[np.diag(self.w2), Kqp], [Z.T, Kp]])
        return M, C, K

    def contact_ops(self, x_axles) -> ContactOps:
        loc = self._local(x_axles)
        if loc.ops is None:
            # one array [L; L1; L2] (the step multiplies with runs of its
            # rows): [modal part, residual parts] of every row and its
            # x-derivatives (both ends of a residual coupling move with the
            # train), the residual parts summed at the row pairs
            R, m, D = self.n_rows, self.n_modes, np.empty((3 * self.n_rows, self.n_dof))
            pv = loc.pair_values
            for k in range(3):
                D[k * R:(k + 1) * R, :m] = loc.rows("phi", k)
            for l in range(1, self.order + 1):
                name, cols = f"R{l}", slice(m + (l - 1) * R, m + l * R)
                loc.dense(pv(name, 0, 0), out=D[:R, cols])
                loc.dense(pv(name, 1, 0) + pv(name, 0, 1), out=D[R:2 * R, cols])
                loc.dense(pv(name, 2, 0) + 2 * pv(name, 1, 1) + pv(name, 0, 2),
                          out=D[2 * R:, cols])
            loc.ops = ContactOps.from_rows(D[:R], D[R:2 * R], D[2 * R:])
            loc.ops.stacked = D
        return loc.ops

    def seismic_load(self, x_axles) -> np.ndarray:
        loc = self._local(x_axles)
        return np.vstack([self.PhiS, loc.rows("s", 0)])

    def observe(self, x_axles) -> np.ndarray:
        """Rows of the channel points over [q; p]."""
        loc = self._local(x_axles)
        return np.hstack([self.PhiP, loc.rows("p", 0).T])

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.sqrt(self.w2) / (2 * np.pi)


# element DOFs (of 10) that a vertical / lateral contact row uses
_Z_COLS = np.array([beam.Z, beam.RY, 5 + beam.Z, 5 + beam.RY])
_Y_COLS = np.array([beam.Y, beam.RZ, 5 + beam.Y, 5 + beam.RZ])
_Z_SIGN = np.array([1.0, -1.0, 1.0, -1.0])  # dz/dx = -theta_y (models.beam.track_rows)


class _RailRows:
    """The contact rows' rail DOFs and weights, per rail element: the four
    rail DOFs (J indices) a vertical / lateral row uses in every element of
    either rail, and the Hermite weights at the contacts (the entries of
    models.beam.track_rows that a row reads, without building whole rows)."""

    def __init__(self, full, dof2j):
        self.pos = full.rails[0].pos
        if not all(np.array_equal(r.pos, self.pos) for r in full.rails):
            raise ValueError("the rails must share their nodes")
        j = []
        for cols in (_Z_COLS, _Y_COLS):
            per_side = []
            for rail in full.rails:
                d = np.concatenate([rail.dofs[:-1], rail.dofs[1:]], axis=1)[:, cols]
                per_side.append(dof2j[d])
            j.append(np.stack(per_side, axis=1))  # (elements, side, 4)
        self.j = j

    def at(self, x):
        """(j (R, 4), n (3, R, 4)): rows, vertical rows of every contact
        (contact = 2 axle + side) then lateral rows; n[k] the k-th
        x-derivative of the interpolation."""
        pos = self.pos
        if np.any(x < pos[0] - 1e-9) or np.any(x > pos[-1] + 1e-9):
            raise ValueError(f"position outside the rails ({pos[0]:.2f} to {pos[-1]:.2f} m)")
        e = np.clip(np.searchsorted(pos, x, side="right") - 1, 0, len(pos) - 2)
        length = pos[e + 1] - pos[e]
        h = np.repeat(np.stack(beam.hermite((x - pos[e]) / length, length)), 2, axis=1)
        j = np.vstack([self.j[0][e].reshape(-1, 4), self.j[1][e].reshape(-1, 4)])
        if (j < 0).any():
            raise ValueError("a contact row touches a DOF outside the rails")
        return j, np.concatenate([h * _Z_SIGN, h], axis=1)


class _RowPairs:
    """The row pairs close enough to couple (``reach`` apart or less), row
    (vertical rows of every contact, then lateral ones) by row, and their
    flat indices in an (R, R) array.  The contacts move together, so the
    pairs are made again only when an axle's position relative to the first
    moved by a quarter of the smallest margin any pair had to the reach:
    until then no distance can have crossed it, and the pairs are the same
    object (what the instants' gather keys on)."""

    def __init__(self, reach: float):
        self.reach, self._kept = reach, None

    def at(self, x_axles: np.ndarray):
        """(rp, sp, rp * R + sp) at axle positions ``x_axles``."""
        rel = x_axles - x_axles[0]
        k = self._kept
        if k is None or k[0].shape != rel.shape or np.abs(rel - k[0]).max() > k[1]:
            x = np.tile(np.repeat(x_axles, 2), 2)
            d = np.abs(x[:, None] - x[None, :])
            rp, sp = np.nonzero(d <= self.reach)
            self._kept = k = (rel, 0.25 * np.abs(d - self.reach).min(), rp, sp,
                              rp * len(x) + sp)
        return k[2], k[3], k[4]


class _Instant:
    """The contact rows at one set of axle positions: per row its four rail
    DOFs ``j`` and the interpolation weights ``n[k]`` of the k-th
    x-derivative, the rows of the rail-DOF arrays (modes, damping coupling,
    seismic load, report points) and the band matrices' entries between rows
    close enough to couple (the rest of a row pair is outside the residual
    band, hence zero).  The contacts move together, so the row pairs stay the
    same from one instant to the next; the gathered data of a row is reused
    while its contact stays in the same element."""

    def __init__(self, red: ReducedStructure, x_axles: np.ndarray):
        self.j, self.n = j, n = red._rails.at(x_axles)
        self.rp, self.sp, self._flat = red._pairs.at(x_axles)
        self.red, self.R = red, len(j)
        G, W = self._gather(red, j)
        # every row's weights applied to its gathered rail-DOF data: (R, 3, cols)
        self._rows = np.matmul(np.ascontiguousarray(n.transpose(1, 0, 2)), W)
        # N_a A N_b^T of a band matrix, derivative pair and row pair is
        # sum_i na[a, i, p] H[b, i, m, p] with H = G N_b^T (G is (i, j, mats,
        # P): the row pairs last, where einsum is fast); the sums F over i at
        # the first form asked for (pair_values)
        nt = np.ascontiguousarray(n.transpose(0, 2, 1))
        self._na, nb = (np.ascontiguousarray(nt[:, :, k]) for k in (self.rp, self.sp))
        self._H, self._F = np.einsum("ijmp,bjp->bimp", G, nb), None
        self._forms, self._levels, self.memo = {}, {}, {}
        self.ops = None

    def _gather(self, red, j):
        """Band entries of the row pairs and rail-DOF data of the rows,
        updated from the last instant's where a row's DOFs did not change."""
        last = red._last
        if last is None or last[1] is not self.rp:  # (the pairs are the same object while kept)
            G = red.bands.pairs(j[self.rp], j[self.sp])
            W = red._per_j[j]
        else:
            _, _, _, G, W = last
            moved = (last[0] != j).any(axis=1)
            if moved.any():
                pm = moved[self.rp] | moved[self.sp]
                G[..., pm] = red.bands.pairs(j[self.rp[pm]], j[self.sp[pm]])
                W[moved] = red._per_j[j[moved]]
        red._last = (j, self.rp, self.sp, G, W)
        return G, W

    def rows(self, what: str, k: int) -> np.ndarray:
        """Rows over the contact rows of the rail-DOF data ``what`` ('phi',
        'cq', 's', 'p'), k-th x-derivative: ``sum_a n_k[r, a] X[j[r, a]]``,
        (R, c); for several levels, stacked level by level as the residual
        coordinates are."""
        Y = self._rows[:, k, self.red._cols[what]]
        L = self.red.order
        if what == "phi" or L == 1:
            return Y
        return np.vstack(np.hsplit(Y, L))

    def form(self, name: str, a: int, b: int) -> np.ndarray:
        """Dense (R, R) ``N_a A N_b^T`` of band matrix ``name``, N_k the rows'
        k-th x-derivative."""
        key = (name, a, b)
        if key not in self._forms:
            self._forms[key] = self.dense(self.pair_values(name, a, b))
        return self._forms[key]

    def dense(self, values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(R, R) with ``values`` at the row pairs, zero elsewhere (into ``out``)."""
        if out is None:
            out = np.zeros((self.R, self.R))
            out.reshape(-1)[self._flat] = values
        else:
            out[...] = 0.0
            out[self.rp, self.sp] = values
        return out

    def pair_values(self, name: str, a: int, b: int) -> np.ndarray:
        """``N_a A N_b^T`` of band matrix ``name`` at the row pairs (rp, sp)
        (all of them made at the first call: one call costs what a few do)."""
        if self._F is None:
            self._F = np.einsum("aip,bimp->abmp", self._na, self._H)
        return self._F[a, b, self.red.bands.index[name]]

    def levels(self, A: str, b: int = 0) -> np.ndarray:
        """The residual block of ``A`` (K, M or C) over all levels, with the
        column rows differentiated b times: block (l, m) is N A_lm N_b^T, and
        for l > m, (N_b A_ml N^T)^T (only l <= m is stored)."""
        key = (A, b)
        if key not in self._levels:
            L = self.red.order
            if L == 1:
                self._levels[key] = self.form(f"{A}11", 0, b)
            else:
                blk = [[self.form(f"{A}{l}{m}", 0, b) if l <= m
                        else self.form(f"{A}{m}{l}", b, 0).T
                        for m in range(1, L + 1)] for l in range(1, L + 1)]
                self._levels[key] = np.block(blk)
        return self._levels[key]


class _Bands:
    """The band matrices stacked by diagonals: D[m, i, k + w] = A_m[i, i + k],
    kept as rows ``(i, k + w)`` of every matrix's entries (a gather reads the
    matrices' entries of one position together), with a zero row last for the
    positions outside the band."""

    def __init__(self, mats: dict):
        self.index = {k: i for i, k in enumerate(mats)}
        coos = [A.tocoo() for A in mats.values()]
        self.w = max(int(np.abs(c.col - c.row).max()) if c.nnz else 0 for c in coos)
        n, width = coos[0].shape[0], 2 * self.w + 1
        D = np.zeros((n, width, len(coos)))
        for m, c in enumerate(coos):
            D[c.row, c.col - c.row + self.w, m] = c.data
        self.entries = np.vstack([D.reshape(n * width, len(coos)), np.zeros((1, len(coos)))])

    def pairs(self, ja: np.ndarray, jb: np.ndarray) -> np.ndarray:
        """A_m[ja[p, a], jb[p, b]] of every matrix m: (4, 4, mats, P)."""
        w = self.w
        off = jb.T[None, :, :] - ja.T[:, None, :]  # (a, b, P)
        at = np.where(np.abs(off) <= w, ja.T[:, None, :] * (2 * w + 1) + off + w,
                      len(self.entries) - 1)
        return np.ascontiguousarray(self.entries[at].transpose(0, 1, 3, 2))


# ---------------------------------------------------------------- building
def _rail_dofs(full):
    J, x = [], []
    for i, xx in enumerate(full.rails[0].pos):
        for rail in full.rails:
            for c in _RAIL_COMPONENTS:
                J.append(rail.dofs[i, c])
                x.append(xx)
    return np.array(J), np.array(x)


def _modes(full, cutoff_hz: float, log, per_slice: int = 100):
    """The modes below the cutoff, M-orthonormal, ascending.

    Shift-invert Lanczos (ARPACK) in slices of the spectrum: a call with shift
    sigma returns the ``per_slice`` eigenvalues nearest to it, hence every
    eigenvalue in its window [sigma - d, sigma + d], d the farthest returned.
    Each slice keeps the eigenvalues from the previous boundary to a new one
    placed in a wide gap of its own upper part, and the next window must
    reach below that boundary (else its shift is lowered), so no eigenvalue is
    missed or taken twice.  ARPACK's work grows with the square of the
    eigenvalues asked for, so slices cost much less than one call for all."""
    K, M = full.K.tocsc(), full.M.tocsc()
    cut = (2 * np.pi * cutoff_hz) ** 2
    n_max = full.n_dof - 2
    w2s, phis = [], []
    below, sigma, ask = 0.0, 0.0, per_slice  # every eigenvalue < below is kept
    while True:
        k = min(ask, n_max)
        w2, phi = spla.eigsh(K, k=k, M=M, sigma=sigma, which="LM",
                             OPinv=_factor(K - sigma * M if sigma else K))
        order = np.argsort(w2)
        w2, phi = w2[order], phi[:, order]
        d = np.abs(w2 - sigma).max()
        if sigma - d > below and w2s:  # the window does not reach the boundary
            sigma = below + 0.5 * (sigma - below)
            continue
        top = sigma + d
        if top >= cut or k == n_max:
            keep = (w2 >= below) & (w2 < cut)
            w2s.append(w2[keep]), phis.append(phi[:, keep])
            break
        # next boundary: the widest relative gap in the upper 40 % above `below`
        e = w2[w2 >= below]
        i0 = int(0.6 * len(e))
        gaps = (e[i0 + 1:] - e[i0:-1]) / np.abs(e[i0:-1]).clip(1e-300)
        i = i0 + int(np.argmax(gaps))
        new_below = 0.5 * (e[i] + e[i + 1])
        keep = (w2 >= below) & (w2 < new_below)
        w2s.append(w2[keep]), phis.append(phi[:, keep])
        # the next slice: as many eigenvalues as are left below the cutoff
        # at this slice's density (with a margin; at most per_slice), its
        # window reaching a little below the boundary
        density = max(1, int(np.sum(w2 >= new_below))) / (top - new_below)
        ask = min(per_slice, int(1.3 * density * (cut - new_below)) + 20)
        below, sigma = new_below, new_below + 0.8 * ask / (2 * density)
        if log:
            log(f"  {sum(len(x) for x in w2s)} modes up to "
                f"{np.sqrt(below) / (2 * np.pi):.1f} Hz")
    return np.concatenate(w2s), np.hstack(phis)


def _factor(A) -> spla.LinearOperator:
    """Sparse LU of a symmetric matrix with a symmetric fill-reducing order
    (minimum degree on A + A^T, diagonal pivots preferred), for the
    eigensolver's one-vector solves: half the fill of the default column
    order on the track-bridge matrices, a solve in 3.0 ms instead of 6.7 ms
    (paper case; with 512 right-hand sides the default order is faster,
    1.4 s against 1.9 s, so the residual shapes keep it)."""
    lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01,
                   options=dict(SymmetricMode=True))
    op = spla.LinearOperator(A.shape, matvec=lu.solve, matmat=lu.solve, dtype=float)
    op.solve = lu.solve
    return op


SCALE_HZ = 100.0  # Krylov shapes scaled by powers of 2 pi SCALE_HZ: magnitudes like Psi1


def _build(full, pt_rows, cutoff_hz, band_m, log, order):
    w2, Phi = _modes(full, cutoff_hz, log)
    if log:
        log(f"  {len(w2)} modes below {cutoff_hz} Hz")
    J, xJ = _rail_dofs(full)
    nj, N = len(J), full.n_dof
    K, M, C = full.K.tocsr(), full.M.tocsr(), full.C.tocsr()
    lu = spla.splu(full.K.tocsc())  # (the default order: faster for many right-hand sides)
    PhiJ = Phi[J]
    S = full.seismic
    ws = 2 * np.pi * SCALE_HZ
    L = order
    # P_r x = (K^-1 - Phi W^-2 Phi^T) x keeps a shape M- and K-orthogonal to the modes
    residual = lambda X: lu.solve(X) - Phi @ ((Phi.T @ X) / w2[:, None])
    # level 1: unit loads at the rail DOFs; 2: the damping-Krylov shape (the
    # first-order term of the damped receptance); 3: the mass-Krylov shape
    krylov = [None, lambda p1: ws * residual(C @ p1), lambda p1: ws**2 * residual(M @ p1)]
    CqJ = [np.zeros((len(w2), nj)) for _ in range(L)]
    SJ = [np.zeros((nj, S.shape[1])) for _ in range(L)]
    PsiP = [np.zeros((pt_rows.shape[0], nj)) for _ in range(L)]
    names = [f"R{l}" for l in range(1, L + 1)] + [f"{A}{l}{m}" for A in "KMC"
                                                   for l in range(1, L + 1)
                                                   for m in range(l, L + 1)]
    store = {k: ([], [], []) for k in names}
    # The unit-load shapes' modal parts in closed form (K Phi = M Phi W^2,
    # Phi^T M Phi = I): Phi^T K^-1 E = W^-2 Phi_J^T, and their damping
    # coupling Phi^T C Psi = (K^-1 C Phi)^T E - Cqq W^-2 Phi_J^T; and their
    # stiffness coupling Psi_1^T K Psi_m = E^T Psi_m (P_r K P_r = P_r), the
    # residual displacement R_m.  No product with Phi^T or K per chunk.
    Cqq = Phi.T @ (C @ Phi)
    KiCPhi = lu.solve(np.asfortranarray(C @ Phi))
    per_node = 2 * len(_RAIL_COMPONENTS)
    nodes_per_chunk = 64  # > the band in nodes, so the previous chunk is halo enough
    step = nodes_per_chunk * per_node
    chunks = [np.arange(c0, min(nj, c0 + step)) for c0 in range(0, nj, step)]

    def shapes(cols):
        """W^-2 Phi_J^T and the chunk's residual shapes at every level."""
        E = np.zeros((N, len(cols)), order="F")
        E[J[cols], np.arange(len(cols))] = 1.0
        wJ = PhiJ[cols].T / w2[:, None]
        psi = [lu.solve(E) - Phi @ wJ]
        del E
        for l in range(1, L):
            psi.append(krylov[l](psi[0]))
        return wJ, psi

    # Two stages: two threads solve the next two chunks' shapes (SuperLU's
    # solve releases the GIL) while this thread reduces the current chunk to
    # its products and bands, in chunk order as before.  On 2 cores the
    # residual shapes take 29 s instead of 53 s, for about 640 MB more peak
    # memory (docs/performance.md).
    prev = None  # (cols, [Psi per level]) of the previous chunk
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="residual_shapes") as pool:
        ahead = [pool.submit(shapes, c) for c in chunks[:2]]
        for i, cols in enumerate(chunks):
            wJ, psi = ahead.pop(0).result()
            if i + 2 < len(chunks):
                ahead.append(pool.submit(shapes, chunks[i + 2]))
            apsi = {A: [X @ p for p in psi] for A, X in (("M", M), ("C", C))}
            apsi["K"] = [None] + [K @ p for p in psi[1:]]  # K_1m from R_m
            CqJ[0][:, cols] = KiCPhi[J[cols]].T - Cqq @ wJ
            for l in range(L):
                if l:
                    CqJ[l][:, cols] = Phi.T @ apsi["C"][l]
                SJ[l][cols] = psi[l].T @ S
                PsiP[l][:, cols] = pt_rows @ psi[l]
            # residual displacement at the rail DOFs: R_l[j', j] = Psi_l,j at j'
            x0, x1 = xJ[cols].min() - band_m, xJ[cols].max() + band_m
            near = np.flatnonzero((xJ >= x0) & (xJ <= x1))
            for l in range(L):
                _band(store[f"R{l + 1}"], near, cols, psi[l][J[near]], xJ, band_m)
            for A in "KMC":
                for l in range(L):
                    for m in range(l, L):
                        if A == "K" and l == 0:
                            continue
                        tgt = store[f"{A}{l + 1}{m + 1}"]
                        # rows in this chunk; in the previous one (on the diagonal
                        # also giving the transposed entries, which the previous
                        # chunk did not see)
                        _band_product(tgt, psi[l], cols, apsi[A][m], cols, xJ, band_m)
                        if prev is not None:
                            _band_product(tgt, prev[1][l], prev[0], apsi[A][m], cols, xJ,
                                          band_m, mirror=(l == m))
                            if l != m:  # entries (j in chunk, j' in prev)
                                _band_product(tgt, apsi[A][l], cols, prev[1][m], prev[0],
                                              xJ, band_m)
            prev = (cols, psi)
            if log:
                log(f"  residual shapes {cols[-1] + 1}/{nj}")
    mk = lambda t: sp.csr_matrix((np.concatenate(t[2]), (np.concatenate(t[0]),
                                                           np.concatenate(t[1]))),
                                 shape=(nj, nj))
    for m in range(1, L + 1):
        store[f"K1{m}"] = store[f"R{m}"]
    band = {k: mk(v) for k, v in store.items()}
    for l in range(1, L + 1):  # symmetric up to round-off
        for A in "KMC":
            band[f"{A}{l}{l}"] = 0.5 * (band[f"{A}{l}{l}"] + band[f"{A}{l}{l}"].T)
    return Reduction(w2=w2, PhiJ=PhiJ, J=J, band=band, Cqq=Cqq, CqJ=CqJ,
                     PhiS=Phi.T @ S, SJ=SJ, PhiP=pt_rows @ Phi, PsiP=PsiP)


def _band_product(store, P, rows_idx, AP, cols_idx, xJ, band_m, mirror=False, tile=64):
    """The entries of P^T AP (rows_idx x cols_idx) within the band, by tiles
    of columns, each with only the rows in its reach (the band is a few
    metres of a chunk's 40)."""
    xr = xJ[rows_idx]
    for a in range(0, len(cols_idx), tile):
        sub = slice(a, a + tile)
        xc = xJ[cols_idx[sub]]
        near = np.flatnonzero((xr >= xc.min() - band_m) & (xr <= xc.max() + band_m))
        if len(near):
            _band(store, rows_idx[near], cols_idx[sub], P[:, near].T @ AP[:, sub], xJ,
                  band_m, mirror)


def _band(store, rows_idx, cols_idx, block, xJ, band_m, mirror=False):
    """Keep the entries of block (rows_idx x cols_idx) within the band; with
    ``mirror`` also the transposed entries."""
    dx = np.abs(xJ[rows_idx][:, None] - xJ[cols_idx][None, :])
    r, c = np.nonzero(dx <= band_m)
    store[0].append(rows_idx[r])
    store[1].append(cols_idx[c])
    store[2].append(block[r, c])
    if mirror:
        store[0].append(cols_idx[c])
        store[1].append(rows_idx[r])
        store[2].append(block[r, c])


# ---------------------------------------------------------------- the cache
@dataclass
class Reduction:
    """What a reduction computes, all arrays: the modes' squared circular
    frequencies ``w2`` and their rows (``PhiJ`` at the rail DOFs ``J``,
    ``PhiS`` of the seismic load, ``PhiP`` of the report points), the modal
    damping ``Cqq``, per residual level the damping coupling ``CqJ``, seismic
    load ``SJ`` and report rows ``PsiP``, and the band matrices ``band``
    (name -> CSR over the rail DOFs)."""

    w2: np.ndarray
    PhiJ: np.ndarray
    J: np.ndarray
    band: dict
    Cqq: np.ndarray
    CqJ: list
    PhiS: np.ndarray
    SJ: list
    PhiP: np.ndarray
    PsiP: list


FORMAT = "railquake-reduced-1"  # the file's layout (a member ``format``)
_ARRAYS = ("w2", "PhiJ", "J", "Cqq", "PhiS", "PhiP")
_LEVELS = ("CqJ", "SJ", "PsiP")  # one array per residual level


def _members(r: Reduction) -> dict:
    """The file's arrays: plain ones by name, a level list as ``name/l``, a
    band matrix as ``band/<name>/{data,indices,indptr,shape}``."""
    out = {k: np.asarray(getattr(r, k)) for k in _ARRAYS}
    for k in _LEVELS:
        for l, a in enumerate(getattr(r, k)):
            out[f"{k}/{l}"] = np.asarray(a)
    out["band_names"] = np.array(list(r.band), dtype=str)  # in their order
    for name, A in r.band.items():
        A = A.tocsr()
        out.update({f"band/{name}/data": A.data, f"band/{name}/indices": A.indices,
                    f"band/{name}/indptr": A.indptr,
                    f"band/{name}/shape": np.array(A.shape, dtype=np.int64)})
    return out


def _digest(members: dict) -> str:
    """SHA-256 over every member's name, dtype, shape and bytes."""
    h = hashlib.sha256()
    for k in sorted(members):
        a = np.ascontiguousarray(members[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save(r: Reduction, path: Path, key: str) -> None:
    """Write the reduction as an .npz of plain arrays (no object arrays: it
    is read with ``allow_pickle=False``), with its key and the SHA-256 of its
    arrays recorded inside; atomically (a reader sees no file or a whole one)."""
    members = _members(r)
    meta = {"format": np.array(FORMAT), "key": np.array(key),
            "sha256": np.array(_digest(members))}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")  # one per writer
    np.savez(tmp, **members, **meta)
    tmp.replace(path)


def load(path: Path, key: str) -> Reduction:
    """Read a reduction ``save`` wrote; ValueError (one line: why) if the file
    is damaged, not one, or of another key.  Nothing in it can run code."""
    try:
        with np.load(path, allow_pickle=False) as z:
            members = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise ValueError(f"not a readable array file ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    meta = {k: members.pop(k, None) for k in ("format", "key", "sha256")}
    if meta["format"] is None or str(meta["format"]) != FORMAT:
        raise ValueError(f"not a reduction file of format {FORMAT}")
    if meta["key"] is None or str(meta["key"]) != key:
        raise ValueError("its key is not this structure's")
    if meta["sha256"] is None or str(meta["sha256"]) != _digest(members):
        raise ValueError("its SHA-256 differs from the one recorded when it was written")
    try:
        levels = {k: [members[f"{k}/{l}"] for l in range(_count(members, k))]
                  for k in _LEVELS}
        names = [str(n) for n in members["band_names"]]
        band = {n: sp.csr_matrix((members[f"band/{n}/data"], members[f"band/{n}/indices"],
                                  members[f"band/{n}/indptr"]),
                                 shape=tuple(int(x) for x in members[f"band/{n}/shape"]))
                for n in names}
        return Reduction(band=band, **{k: members[k] for k in _ARRAYS}, **levels)
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(f"an incomplete reduction file ({e})") from None


def _count(members: dict, k: str) -> int:
    return sum(1 for m in members if m.startswith(f"{k}/"))


def _key(full, observation, cutoff_hz, band_m, order) -> str:
    """The reduction's key: a SHA-256 of the structure's matrices and the
    reduction's settings."""
    h = hashlib.sha256()
    for a in (full.K, full.M, full.C):
        h.update(a.data.tobytes()), h.update(a.indices.tobytes())
    h.update(full.seismic.tobytes())
    h.update(observation.data.tobytes()), h.update(observation.indices.tobytes())
    h.update(f"{cutoff_hz}|{band_m}|{order}|{SCALE_HZ}|v3".encode())
    return h.hexdigest()


def _load_or_build(full, observation, cutoff_hz, band_m, cache_dir, log, order, read_dirs=()):
    """The reduction and the file it is kept in (None: not kept).  The file
    is ``reduced-<key>.npz`` (an older ``.pkl`` of the same key is never
    read); one that is damaged or not what its name says is rebuilt, with a
    one-line notice."""
    key = _key(full, observation, cutoff_hz, band_m, order)
    name = f"reduced-{key[:20]}.npz"
    notice = log or (lambda line: print(line, file=sys.stderr))
    for d in read_dirs:
        if d and (Path(d) / name).exists():
            try:
                return load(Path(d) / name, key), Path(d) / name
            except ValueError as e:
                notice(f"railquake: ignoring {Path(d) / name}: {e}")
    path = Path(cache_dir) / name if cache_dir else None
    if path is not None and path.exists():
        try:
            return load(path, key), path
        except ValueError as e:
            notice(f"railquake: rebuilding the modal reduction {path}: {e}")
    data = _build(full, observation, cutoff_hz, band_m, log, order)
    if path is not None:
        save(data, path, key)
    return data, path
