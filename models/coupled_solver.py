"""The coupled solver: a structure with a port model attached at the wheel-
rail contacts, integrated step by step (paper Eqs. 1 and 22).

As the monolithic reference the port is the whole train (23 DOFs per car);
in the structure FMU it is the wheelsets plus the sprung part's feedthrough,
with the sprung part's state-dependent force f_state given (models.vehicle.compose).

Unknowns ``X = [x (port states); u (structure)]``.  With the contact
operators ``L = [Hz; Hy]`` (models.moving_contacts) the port inputs are
``[w; eta] = L u + r`` and ``d/dt [w; eta] = L u' + v L1 u + r'``; the
port outputs F act on the rails through ``L^T F``.  Substituting both gives

    M_G = [[Mv, 0], [0, Ms]]
    C_G = [[Cv, -Bv L], [-L^T Dv, Cs]]
    K_G = [[Kv, -Bu L - v Bv L1], [-L^T Dx, Ks]]
    f_G = [Bu r + Bv r' + Bg f_state + Sv a_g;
           L^T (Eu r + Ev r' + Eg f_state) - Hz^T (W + Mc rz'' + Mc 1 a_gz) + S a_g]

with S, Sv = -M iota the effective earthquake forces on the structure and on
the port's bodies (Sv and the wheelsets' Mc 1 a_gz only with
``seismic.formulation = "consistent"``, docs/assumptions.md A24).

(Ms, Cs, Ks: models.structure_coupling.structure_block), time-varying because the
contacts move.  Each step factors the effective matrix once and solves every
lane of the batch with it.  On a reduced (modal) structure the step does so
without assembling these matrices: the constant port block is eliminated and
only the structure's Schur complement is formed and factored (_ReducedStep).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from . import structure_coupling as coupling, vehicle
from .channels import VehicleChannels
from .integrators import scheme as make_scheme


class CoupledSolver:
    """Structure + port model; the state of a batch is (X, V, A), lanes last."""

    def __init__(self, ssys, port, car_types, dt: float | None = None):
        self.sys = ssys
        self.port = port
        self.speed = ssys.contacts.speed
        self.scheme = make_scheme(ssys.p, dt)
        self.nv, self.ns = port.n, ssys.structure.n_dof
        self.dense = getattr(ssys.structure, "dense", False)
        self.vch = VehicleChannels(port, car_types)
        self.sch = ssys.structure_channels
        self.channels = self.vch.channels + self.sch.channels
        # effective earthquake force on the port's bodies, per unit (a_gy, a_gz)
        self.ground = port_ground_force(port, ssys.p)
        # with wave passage the rails' quasi-static motion at the contacts
        # (models.ground); the port's bodies then move in absolute coordinates
        self.motion = ssys.contacts.motion
        # the port's coupling matrices, sparse (per car) for the products with L
        self._coupling = tuple(sp.csr_matrix(a) for a in (port.Bu, port.Bv, port.Dv.T,
                                                           port.Dx.T))
        # the port's matrices for the products with the lanes' states, sparse:
        # block diagonal by car (or by axle), 0.3-2.6 % full on the paper
        # train, so a product costs its nonzeros per lane, not the dense size
        self.sparse = SparsePort(port)
        # a reduced structure's step: in place, by the Schur complement
        self._reduced = (_ReducedStep(self) if hasattr(ssys.structure, "parts") and self.nv
                         else None)

    # ------------------------------------------------------------ matrices
    def matrices(self, t: float, convective: bool = True):
        """M, C, K of the coupled system at time t, and the contact operators;
        sparse for the full FE structure, dense for a reduced one."""
        pt = self.port
        Ms, Cs, Ks, ops = coupling.structure_block(self.sys.structure, self.sys.contacts, t,
                                                   pt.Eu, pt.Ev, convective)
        if pt.n == 0:
            return Ms, Cs, Ks, ops
        v = self.speed if convective else 0.0
        L, L1 = ops.L, ops.L1
        Bu, Bv, DvT, DxT = self._coupling
        Cvs = -(Bv @ L)
        Kvs = -(Bu @ L) - v * (Bv @ L1)
        Csv, Ksv = -(DvT @ L).T, -(DxT @ L).T
        if self.dense:
            Z = np.zeros((self.nv, self.ns))
            return (np.block([[pt.M, Z], [Z.T, Ms]]), np.block([[pt.C, Cvs], [Csv, Cs]]),
                    np.block([[pt.K, Kvs], [Ksv, Ks]]), ops)
        M = sp.bmat([[sp.csr_matrix(pt.M), None], [None, Ms]], format="csc")
        C = sp.bmat([[sp.csr_matrix(pt.C), Cvs], [Csv, Cs]], format="csc")
        K = sp.bmat([[sp.csr_matrix(pt.K), Kvs], [Ksv, Ks]], format="csc")
        return M, C, K, ops

    def factor(self, A):
        """Factorization with a .solve(rhs) for many right-hand sides."""
        if self.dense:
            return _DenseLU(A)
        return spla.splu(A.tocsc())

    def load(self, t: float, ops, values, gravity, f_state=None) -> np.ndarray:
        """Right-hand side at t; f_state: the frozen vehicle-state forces (if the
        port has them)."""
        pt = self.sparse
        r, dr, _ = coupling.irregularity_inputs(values)
        fs = coupling.structure_load(self.sys.structure, self.sys.contacts, t, ops, values,
                                     gravity, pt.Eu, pt.Ev,
                                     None if f_state is None else pt.Eg @ f_state)
        fv = pt.Bu @ r
        fv += pt.Bv @ dr
        if self.motion is None:  # (with wave passage the port is in absolute coordinates)
            fv += self.ground @ ground_acc(values)
        if f_state is not None:
            fv += pt.Bg @ f_state
        return np.vstack([fv, fs])

    def load_f_state(self, ops, f_state) -> np.ndarray:
        """The part of ``load`` that the frozen forces f_state make (the load
        is linear in them): [Bg f_state; L^T Eg f_state]."""
        pt = self.sparse
        return np.vstack([pt.Bg @ f_state, ops.L.T @ (pt.Eg @ f_state)])

    # ------------------------------------------------------------ outputs
    def rail_forces(self, X, V, ops, values, f_state=None, rows=None) -> np.ndarray:
        """Port outputs F = [Fz; Fy] on the rails (``rows``: the contact rows
        of the state, Step.rows, if the step made them)."""
        pt, nv = self.sparse, self.nv
        w, wd = coupling.port_inputs(ops, self.speed, X[nv:], V[nv:], values, rows)
        F = pt.Dx @ X[:nv]
        F += pt.Dv @ V[:nv]
        F += pt.Eu @ w
        F += pt.Ev @ wd
        if f_state is not None:
            F += pt.Eg @ f_state
        return F

    def outputs(self, t, X, V, A, ops, values, gravity, f_state=None,
                rows=None) -> np.ndarray:
        """The report channels of a state (``rows``: its Step.rows, if any)."""
        con, nv, n = self.sys.contacts, self.nv, self.sys.contacts.n
        F = self.rail_forces(X, V, ops, values, f_state, rows)
        u, ud = X[nv:], V[nv:]
        Q = coupling.vertical_contact_force(con, ops, u, ud, A[nv:], values, F[:n], gravity,
                                            rows)
        R = self.sys.structure.observe(con.axle_x(t))
        if self.motion is None:
            ag = ground_acc(values)
            return np.vstack([self.vch.compute(A[:nv], F[n:], ag),
                              self.sch.compute(R, u, A[nv:], Q, gravity, ag)])
        # wave passage: the port's accelerations are absolute already
        return np.vstack([self.vch.compute(A[:nv], F[n:]),
                          self.sch.compute(R, u, A[nv:], Q, gravity, con.ground(values))])

    def _with_ground(self, values, t: float, before=None):
        """Values with the supports' motion and the rails' quasi-static motion
        at the contacts (wave passage): the ground at rest at t = 0, else
        integrated over the step from ``before``."""
        if self.motion is not None:
            if before is None:
                self.motion.start(values)
            else:
                self.motion.advance(before, values, self.scheme.dt)
            values.quasi_static = self.motion.contact_inputs(
                self.sys.contacts.axle_x(t), self.speed, values)
        return values

    # ------------------------------------------------------------ static
    def static_deflection(self, t: float, f_state=None) -> np.ndarray:
        """Static equilibrium (gravity, lanes of f_state) with the train where it is
        at time t, without the convective terms."""
        M, C, K, ops = self.matrices(t, convective=False)
        lanes = 1 if f_state is None else f_state.shape[1]
        f = self.load(t, ops, self.sys.zero_values(lanes, t), np.ones(lanes), f_state)
        return self.factor(K).solve(np.asfortranarray(f))

    def static_state(self, f_state=None, f_state_rate=None):
        """Displacement and velocity of the steady state at t = 0: the static
        deflection moving with the train (velocity by a central difference of
        the static solutions a little before and after), so the mean-value run
        starts without a spurious transient.  f_state (and its rate): frozen forces."""
        h = 1e-3 * self.scheme.dt
        rate = 0.0 if f_state_rate is None else f_state_rate
        at = lambda t: None if f_state is None else f_state + t * rate
        X = self.static_deflection(0.0, at(0.0))
        V = (self.static_deflection(h, at(h)) - self.static_deflection(-h, at(-h))) / (2 * h)
        return X, V

    # ------------------------------------------------------------ stepping
    def begin(self, excitation, gravity, X=None, V=None, f_state=None):
        """State at t = 0: lanes with gravity from (X, V) (default: the static
        state), the others at rest; accelerations from the equations."""
        gravity = np.asarray(gravity, dtype=float)
        lanes = len(gravity)
        if X is None:
            Xs, Vs = self.static_state()
            X, V = Xs * gravity[None, :], Vs * gravity[None, :]
        X = np.asfortranarray(np.broadcast_to(X, (self.nv + self.ns, lanes)), dtype=float)
        V = np.asfortranarray(np.broadcast_to(V, X.shape), dtype=float)
        M, C, K, ops = self.matrices(0.0)
        vals = self._with_ground(self.sys.excite(excitation, 0.0), 0.0)
        F0 = self.load(0.0, ops, vals, gravity, f_state)
        A = np.asfortranarray(self.factor(M).solve(np.asfortranarray(F0 - C @ V - K @ X)))
        return Step(0.0, X, V, A, F0, ops, vals)

    def advance(self, st, excitation, gravity, f_state1=None, f_state_star=None):
        """One integration step from st (f_state1 / f_state_star: frozen forces at the end
        of the step and at t + tau, if the port has them)."""
        sc = self.scheme
        t1 = st.t + sc.dt
        ops1 = self.sys.contacts.ops(t1)
        vals1 = self._with_ground(self.sys.excite(excitation, t1), t1, st.values)
        F1 = self.load(t1, ops1, vals1, gravity, f_state1)
        up, vp = sc.predict(st.X, st.V, st.A)
        if self._reduced is not None:
            a_star = self._reduced.solve(st.t + sc.tau, sc.load(st.F, F1), up, vp)
        else:
            Ms, Cs, Ks, _ = self.matrices(st.t + sc.tau)
            rhs = sc.load(st.F, F1) - Cs @ vp - Ks @ up
            a_star = self.factor(Ms + sc.c1 * Cs + sc.c2 * Ks).solve(np.asfortranarray(rhs))
        X, V, A = sc.correct(st.X, st.V, st.A, a_star)
        if not np.isfinite(A).all():
            raise FloatingPointError(f"the coupled solver diverged at t = {t1:.4f} s; "
                                     "reduce solver.dt")
        rows = None
        if self._reduced is not None and sc.name == "newmark" and ops1 is self._reduced.ops:
            rows = self._reduced.rows(sc)
        return Step(t1, X, V, A, F1, ops1, vals1, rows)


def port_ground_force(port, p: dict) -> np.ndarray:
    """-M iota of a port's bodies (n, 2) with a shaken train, else zeros (also
    with wave passage, where the bodies move in absolute coordinates on the
    rails' absolute motion, models.ground)."""
    if p["seismic"]["formulation"] == "consistent" and not np.isfinite(
            p["seismic"]["apparent_velocity"]):
        return vehicle.ground_force(port)
    return np.zeros((port.n, 2))


def ground_acc(values) -> np.ndarray:
    """(2, lanes): lateral and vertical ground acceleration of every lane."""
    return np.vstack([values.ag["seismic_y"], values.ag["seismic_z"]])


class ContactRows:
    """The structure's motion at the contact rows of one state: ``u`` rows
    [L; L1; Hz2] of the displacement, ``v`` rows [L; Hz1] of the velocity,
    ``a`` rows [L; L1; Hz2] of the acceleration (R rows of L, n vertical
    ones, Hz = L[:n])."""

    def __init__(self, n: int, R: int, u, v, a):
        self.n, self.R, self.u, self.v, self.a = n, R, u, v, a


# A product with a sparse matrix costs its nonzeros per lane plus some 10 us
# of scipy's call; a dense one its size at BLAS speed plus about 1 us.  The
# paper train's port matrices (120-184 rows, 0.3-2.6 % full) are faster
# sparse, the quick case's (30-46 rows) dense.
SPARSE_FROM = 4096  # entries from which a sparse matrix pays,
SPARSE_BELOW = 0.1  # with a density below this


def product_matrix(a, below: float = SPARSE_BELOW):
    """a for products with the lanes' states: CSR if large and sparse
    enough to pay (under ``below`` full), else a dense array."""
    if sp.issparse(a):
        a = a.toarray()
    a = np.asarray(a, float)
    if a.size >= SPARSE_FROM and np.count_nonzero(a) <= below * a.size:
        return sp.csr_matrix(a)
    return a


class SparsePort:
    """The matrices of a port model (models.vehicle.PortModel) for the
    products with the lanes' states (product_matrix: sparse where that
    pays; None where the port has none)."""

    NAMES = ("M", "C", "K", "Bu", "Bv", "Dx", "Dv", "Eu", "Ev", "Bg", "Eg")

    def __init__(self, port):
        for k in self.NAMES:
            a = getattr(port, k, None)
            setattr(self, k, None if a is None else product_matrix(a))


def block_inverse(A):
    """The inverse of a matrix that is block diagonal up to a permutation
    (a port's step matrix: the cars are not coupled), each block inverted on
    its own, so the inverse has the blocks' pattern exactly (as
    product_matrix gives it: sparse where that pays)."""
    A = np.asarray(A, float)
    k, label = connected_components(sp.csr_matrix(A != 0), directed=False)
    out = np.zeros_like(A)
    for grp in range(k):
        idx = np.flatnonzero(label == grp)
        out[np.ix_(idx, idx)] = np.linalg.inv(A[np.ix_(idx, idx)])
    return product_matrix(out)


@dataclass
class Step:
    """State of a batch at instant t, with the load and operators at t."""

    t: float
    X: np.ndarray
    V: np.ndarray
    A: np.ndarray
    F: np.ndarray
    ops: object
    values: object
    rows: object = None  # the contact rows of the state (ContactRows), if the step made them


class _DenseLU:
    def __init__(self, A):
        self.lu = sla.lu_factor(A, check_finite=False)

    def solve(self, b):
        return sla.lu_solve(self.lu, b, check_finite=False)


class _ReducedStep:
    """The step's solve ``(M + c1 C + c2 K) a* = f* - C v~ - K u~`` for a
    reduced (dense) structure, without assembling the coupled matrices.

    The port block ``Av = Mv + c1 Cv + c2 Kv`` is constant and the couplings
    are ``A_vs = -(P0 L + P1 L1)``, ``A_sv = -L^T Q`` with constant
    ``P0 = c1 Bv + c2 Bu``, ``P1 = c2 v Bv``, ``Q = c1 Dv + c2 Dx``.
    Eliminating the port states leaves the structure's Schur complement

        S = A0 + L^T Z,   Z = [Mc (Hz + 2 c1 v Hz1 + c2 v^2 Hz2); 0] - G0 L - G1 L1

    with ``G0 = c1 Ev + c2 Eu + Q Av^-1 P0``, ``G1 = c2 v Ev + Q Av^-1 P1``
    (constant) and ``A0 = M0 + c1 C0 + c2 K0`` the reduced structure's own
    matrices (constant over the modes, models.reduced.ReducedStructure.parts).
    So a step costs one (ns x R) by (R x ns) product and the LU of S (ns
    unknowns, not nv + ns), written in a preallocated array; the products
    with the lanes' states use the same factors (C v~ + K u~ by parts).
    The same equations as the assembled system (CoupledSolver.matrices),
    solved in another order: equal to round-off (tests/test_reduced.py)."""

    def __init__(self, solver):
        pt, sc, red = solver.port, solver.scheme, solver.sys.structure
        self.red, self.con, self.v = red, solver.sys.contacts, solver.speed
        c1, c2, v = sc.c1, sc.c2, solver.speed
        self.c1, self.c2 = c1, c2
        Av = pt.M + c1 * pt.C + c2 * pt.K
        lu = sla.lu_factor(Av, check_finite=False)
        P0, P1 = c1 * pt.Bv + c2 * pt.Bu, c2 * v * pt.Bv
        Q = c1 * pt.Dv + c2 * pt.Dx
        Ai = lambda X: sla.lu_solve(lu, X, check_finite=False)
        G0 = c1 * pt.Ev + c2 * pt.Eu + Q @ Ai(P0)
        G1 = c2 * v * pt.Ev + Q @ Ai(P1)
        # Z = T0 L + T1 L1 + T2 L2 with the wheelsets' inertia taken in
        # (Hz, Hz1, Hz2 are the vertical rows of L, L1, L2)
        R, n = len(G0), self.con.n
        Mc = np.zeros((R, R))
        Mc[:n, :n] = self.con.Mc.toarray()
        T = (Mc - G0, (2 * c1 * v) * Mc - G1, (c2 * v**2) * Mc)
        self.G = _row_groups(*T)
        self._batched = _batched_groups(self.G, R)
        self._getrf, self._getrs = sla.get_lapack_funcs(("getrf", "getrs"),
                                                        (np.empty((1, 1)),))
        # the products with the lanes' states by sparse matrices (the port's
        # are block diagonal by car, SparsePort), the port block's solve by
        # its inverse, block diagonal likewise
        self.pt, self.nv = solver.sparse, pt.n
        self.Avi = block_inverse(Av)
        self.P0, self.P1, self.Q = (product_matrix(a) for a in (P0, P1, Q))
        self.Mc = self.con.Mc.toarray()  # dense: faster with the wide rows
        m, ns = red.n_modes, red.n_dof
        self.m = m
        # A0 (transposed: S is factored in Fortran order, written as S^T in
        # C order), its block over the modes constant
        self.A0t = np.zeros((ns, ns))
        self.A0t[:m, :m] = (np.eye(m) + c1 * red.Cqq + c2 * np.diag(red.w2)).T
        self.S = np.empty((ns, ns), order="F")
        self.ops, self._products = None, None  # of the last solve

    def solve(self, t: float, f_star, up, vp):
        """a* of every lane, with the matrices at t (= the step's t + tau)."""
        con, red, m, v, c1, c2 = self.con, self.red, self.m, self.v, self.c1, self.c2
        x = con.axle_x(t)
        ops = red.contact_ops(x)
        Mp, Cp, Kp, Cqp, Kqp = red.parts(x, v)
        L, L1, n = ops.L, ops.L1, con.n
        D, R = ops.stacked, len(L)
        # S = A0 + L^T Z, Z = T0 L + T1 L1 + T2 L2 group by group of coupled
        # rows; the rows in the groups' order (L^T Z is a sum over rows)
        if self._batched is not None:  # groups of one size: three batched products
            rows3, T = self._batched
            Dg = D[rows3].reshape(3, T.shape[1], T.shape[2], -1)
            Z = np.matmul(T[0], Dg[0])
            Z += np.matmul(T[1], Dg[1])
            Z += np.matmul(T[2], Dg[2])
            Lg, Z = Dg[0].reshape(R, -1), Z.reshape(R, -1)
        else:
            Z, Lg, L2 = np.empty_like(L), L, D[2 * R:]
            for rows, T0, T1, T2 in self.G:
                Z[rows] = T0 @ L[rows]
                Z[rows] += T1 @ L1[rows]
                Z[rows] += T2 @ L2[rows]
        # A0 written into S^T (its C-ordered view), the block over the modes
        # constant; then S += L^T Z by BLAS in place (every operand
        # Fortran-contiguous) and its LU in place
        S, St = self.S, self.S.T
        St[:m, :m] = self.A0t[:m, :m]
        low = np.multiply(Cqp.T, c1, out=St[m:, :m])  # (c1 Cqp + c2 Kqp)^T
        low += c2 * Kqp.T
        np.multiply(Cqp, c1, out=St[:m, m:])
        St[m:, m:] = (Mp + c1 * Cp + c2 * Kp).T
        S = sla.blas.dgemm(1.0, Lg.T, Z.T, beta=1.0, c=S, trans_b=True, overwrite_c=True)
        lu = self._factor(S)
        # C v~ + K u~ by parts
        pt, nv = self.pt, self.nv
        vv, vs, uv, us = vp[:nv], vp[nv:], up[:nv], up[nv:]
        # rows [L; L1; L2] in one array: [L; Hz1] v~ and [L; L1; Hz2] u~ are
        # one product each
        Dv_, Du_ = D[:R + n] @ vs, D[:2 * R + n] @ us
        a, b, c = Dv_[:R], Du_[:R], Du_[R:2 * R]
        avc = a + v * c
        rv = f_star[:nv] - pt.C @ vv
        rv -= pt.K @ uv
        rv += pt.Bv @ avc
        rv += pt.Bu @ b
        inner = pt.Dv @ vv
        inner += pt.Dx @ uv
        inner += pt.Ev @ avc
        inner += pt.Eu @ b
        inner *= -1.0
        inner[:n] += self.Mc @ ((2 * v) * Dv_[R:] + v**2 * Du_[2 * R:])
        # C0 v~ + K0 u~ of the structure by its blocks (modes, residual)
        uq, up_, vq, vp_ = us[:m], us[m:], vs[:m], vs[m:]
        c0k0 = np.empty(vs.shape)  # (C order: its blocks of rows contiguous)
        np.matmul(red.Cqq, vq, out=c0k0[:m])
        c0k0[:m] += Cqp @ vp_
        c0k0[:m] += red.w2[:, None] * uq
        c0k0[:m] += Kqp @ up_
        c0k0[m:] = Cqp.T @ vq
        c0k0[m:] += Cp @ vp_
        c0k0[m:] += Kp @ up_
        # eliminate the port states
        yv = self.Avi @ rv
        rs = f_star[nv:] - c0k0 + L.T @ (self.Q @ yv - inner)
        xs, info = self._getrs(*lu, rs)
        if info:
            raise ValueError(f"illegal value in the {-info}th argument of getrs")
        # [L; L1] a* for the port states, and Hz2 a* for the contact rows
        Dx_ = D[:2 * R + n] @ xs
        w = self.P0 @ Dx_[:R]
        w += self.P1 @ Dx_[R:2 * R]
        xv = yv + self.Avi @ w
        self.ops, self._products = ops, (Du_, Dv_, Dx_)
        return np.vstack([xv, xs])

    def _factor(self, S):
        """LU of S in place (LAPACK's getrf, as scipy.linalg.lu_factor with
        overwrite_a and check_finite=False, without its wrapper's calls)."""
        lu, piv, info = self._getrf(S, overwrite_a=True)
        if info < 0:
            raise ValueError(f"illegal value in the {-info}th argument of getrf")
        if info > 0:
            warnings.warn(f"Diagonal number {info} is exactly zero. Singular matrix.",
                          sla.LinAlgWarning, stacklevel=3)
        return lu, piv

    def rows(self, sc) -> "ContactRows":
        """The contact rows of the state the last solve led to, from its own
        products: with Newmark the operators at t + tau are those at the end
        of the step, u = u~ + beta dt^2 a*, u' = v~ + gamma dt a*, u'' = a*,
        so [L; L1; Hz2] u, [L; Hz1] u' and [L; L1; Hz2] u'' are sums of the
        products the solve made (the outputs need no product with the
        structure's state of their own)."""
        Du_, Dv_, Dx_ = self._products
        dt = sc.dt
        return ContactRows(self.con.n, len(self.ops.L), Du_ + (0.25 * dt * dt) * Dx_,
                           Dv_ + (0.5 * dt) * Dx_[:len(Dv_)], Dx_)



def _batched_groups(groups, R: int):
    """For groups of rows all of one size g (the cars of a train alike):
    (indices of the groups' rows in [L; L1; L2], in group order, level by
    level; the groups' blocks as (3, groups, g, g)), for batched products;
    None if the sizes differ or the groups do not cover the rows."""
    sizes = {len(grp[0]) for grp in groups}
    rows = np.concatenate([grp[0] for grp in groups])
    if len(sizes) != 1 or len(rows) != R:
        return None
    rows3 = np.concatenate([rows + k * R for k in range(3)])
    T = np.stack([np.stack([grp[1 + k] for grp in groups]) for k in range(3)])
    return rows3, np.ascontiguousarray(T)


def _row_groups(*mats):
    """Groups of rows that the square matrices couple (connected components of
    their joint pattern, e.g. the contacts of one car), with each matrix's
    block: a product with them is one small dense product per group."""
    pattern = sp.csr_matrix(sum(np.abs(a) for a in mats) != 0)
    k, label = connected_components(pattern, directed=False)
    out = []
    for grp in range(k):
        rows = np.flatnonzero(label == grp)
        out.append((rows, *(np.ascontiguousarray(a[np.ix_(rows, rows)]) for a in mats)))
    return out
