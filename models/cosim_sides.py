"""The numerics of the two coupled co-simulation units, without FMI.

Partition (docs/architecture.md, extended): the **vehicle side** is the sprung
part of every car (carbody and bogies on their suspensions,
models.vehicle.sprung_port); the **structure side** is the slab track and
bridge together with the wheelsets: their vertical and roll inertia as moving
masses (no jump) and their lateral and yaw motion with the wheel-rail creep
forces (models.vehicle.wheelset_port).  What crosses the interface is soft:
per wheelset its motion q = (z, roll, y, yaw) one way and the primary
suspension forces f = (Fz, Mx, Fy, Mz) the other.  (With the wheelset's
lateral DOF on the vehicle side instead, the creep damping f22/v of about
1e5 N s/m per wheel crosses the interface, and the one-step lag of an
explicit exchange adds about (f22/v) h of spurious mass per wheel, 20 % of
the wheelset's at h = 1 ms; measured in docs/coupling.md.)

The structure side treats the suspension's feedthrough (f's dependence on q,
published by the vehicle as per-wheelset Jacobians) implicitly, and
extrapolates the rest, the vehicle-state part of the forces
``f_state = f - Eu q - Ev q'``, over a step from its value
and rate; the vehicle extrapolates q from its value, rate and acceleration.
Both integrate with models.integrators, so as the step shrinks the pair
converges to the monolithic solver.  Lanes are the last axis everywhere.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from . import structure_coupling as coupling, vehicle
from .car_blocks import car_product, car_ranges
from .coupled_solver import ContactRows, CoupledSolver, Step, block_inverse
from .signals import Signal


class VehicleSide:
    """M x'' + C x' + K x = Bu q + Bv q' + Sg a_g with the wheelset motion q
    (and the ground acceleration a_g) given; ``ground``: Sg = -M iota (n, 2),
    the effective earthquake force on the bodies (None: not shaken)."""

    def __init__(self, port, scheme, lanes: int, ground=None):
        self.port, self.sc, self.lanes = port, scheme, lanes
        self.ground = None if ground is None or not np.any(ground) else ground
        A = port.M + scheme.c1 * port.C + scheme.c2 * port.K
        self.lu_K = sla.lu_factor(port.K)
        self.lu_M = sla.lu_factor(port.M)
        # the matrices of the step for products with the lanes: the cars are
        # not coupled to each other, so every matrix is block diagonal by car
        # and is applied car by car where its blocks are dense enough, else
        # as CSR (models.car_blocks; a port whose cars cannot be told apart
        # as one block); the step's matrix by its inverse, block diagonal too
        nq = port.Bu.shape[1]
        kind = {"C": "xx", "K": "xx", "Bu": "xq", "Bv": "xq", "Dx": "qx", "Dv": "qx",
                "Eu": "qq", "Ev": "qq"}
        coupled = [("x", "x", port.M)] + [(k[0], k[1], getattr(port, name))
                                          for name, k in kind.items()]
        self.cars = car_ranges({"x": port.n, "q": nq}, coupled) \
            or {"x": [slice(0, port.n)], "q": [slice(0, nq)]}
        blocks = lambda a, k: car_product(a, self.cars[k[0]], self.cars[k[1]])
        self._sp = {name: blocks(getattr(port, name), k) for name, k in kind.items()}
        self._A_inv = blocks(_dense(block_inverse(A)), "xx")
        self._rate_maps = {}  # h -> (per car: rows of f, of f', columns), ground part
        n = port.n
        self.x, self.v, self.a = (np.zeros((n, lanes)) for _ in range(3))

    def load(self, q, qd, ag=None):
        """Loads from the wheelset motion and ag (2, lanes), the lateral and
        vertical ground acceleration."""
        f = self._sp["Bu"] @ q + self._sp["Bv"] @ qd
        if self.ground is not None and ag is not None:
            f += self.ground @ ag
        return f

    def equilibrium(self, q, qd, gravity) -> None:
        """Quasi-static state of the lanes with gravity riding the rails'
        static deflection (wheelset motion q without irregularity, and its
        rate); the other lanes at rest."""
        on = np.asarray(gravity, float)[None, :]
        self.x = sla.lu_solve(self.lu_K, self.port.Bu @ q) * on
        self.v = sla.lu_solve(self.lu_K, self.port.Bu @ qd) * on

    def start(self, q, qd, ag=None) -> None:
        """Accelerations from the equations of motion with the full inputs."""
        self.a = sla.lu_solve(self.lu_M, self.load(q, qd, ag) - self.port.C @ self.v
                              - self.port.K @ self.x)

    def step(self, f0, f1) -> None:
        """One step from the loads at both ends."""
        sc, m = self.sc, self._sp
        up, vp = sc.predict(self.x, self.v, self.a)
        rhs = sc.load(f0, f1) - m["C"] @ vp
        rhs -= m["K"] @ up
        self.x, self.v, self.a = sc.correct(self.x, self.v, self.a, self._A_inv @ rhs)

    def forces(self, q, qd):
        """Primary suspension forces on the wheelsets (Fz, Mx, Fy, Mz each)."""
        m = self._sp
        f = m["Dx"] @ self.x
        f += m["Dv"] @ self.v
        f += m["Eu"] @ q
        f += m["Ev"] @ qd
        return f

    def static_forces(self, q, qd):
        """The stiffness part of the forces and its rate (initialization:
        the static state has no damping forces, as in the monolithic solver)."""
        pt = self.port
        return pt.Dx @ self.x + pt.Eu @ q, pt.Dx @ self.v + pt.Eu @ qd

    def force_rates(self, qd, qdd):
        """df/dt, for the structure's extrapolation of f over a step."""
        pt = self.port
        return pt.Dx @ self.v + pt.Dv @ self.a + pt.Eu @ qd + pt.Ev @ qdd

    def forces_and_rates(self, q, qd, qdd, h: float, ag=None):
        """``forces(q, qd)`` and ``predicted_rates(q, qd, qdd, h, ag)`` together:
        both are linear in the same vector, so per car one stack of the
        car's states and motion and two products with it (made once per h,
        ``_car_maps``)."""
        if h not in self._rate_maps:
            self._rate_maps[h] = self._car_maps(self._rate_map(h))
        cars, ground = self._rate_maps[h]
        out = np.empty((2,) + q.shape)
        for (xs, qs), (Wf, Wr) in zip(zip(self.cars["x"], self.cars["q"]), cars):
            z = np.concatenate([self.x[xs], self.v[xs], self.a[xs], q[qs], qd[qs], qdd[qs]])
            np.matmul(Wf, z, out=out[0, qs])
            np.matmul(Wr, z, out=out[1, qs])
        if ag is not None:
            out[1] += ground @ np.vstack(ag)
        return out[0], out[1]

    def _car_maps(self, R):
        """The maps of forces_and_rates from the rate map R over
        [x; x'; x''; q; q'; q''; a_g; a_g']: per car the rows of the forces
        (Dx, Dv, Eu, Ev) and of R over the car's own columns, and R's ground
        columns (every car's)."""
        pt, n, nq = self.port, self.port.n, self.port.Bu.shape[1]
        R = _dense(R)
        zx, zq = np.zeros((nq, n)), np.zeros((nq, nq))
        D = [_dense(getattr(pt, k)) for k in ("Dx", "Dv", "Eu", "Ev")]
        W = np.vstack([np.hstack([D[0], D[1], zx, D[2], D[3], zq, np.zeros((nq, 4))]), R])
        cars, used = [], np.zeros(W.shape, dtype=bool)
        for xs, qs in zip(self.cars["x"], self.cars["q"]):
            x, qi = np.arange(n)[xs], np.arange(nq)[qs]
            cols = np.concatenate([x, n + x, 2 * n + x, 3 * n + qi, 3 * n + nq + qi,
                                   3 * n + 2 * nq + qi])
            cars.append(tuple(np.ascontiguousarray(W[np.ix_(rows, cols)])
                              for rows in (qi, nq + qi)))
            used[np.ix_(np.concatenate([qi, nq + qi]), cols)] = True
        used[nq:, 3 * n + 3 * nq:] = True
        if np.any(W[~used]):
            raise ValueError("the rate map couples two cars")
        return cars, np.ascontiguousarray(R[:, 3 * n + 3 * nq:])

    def predicted_rates(self, q, qd, qdd, h: float, ag=None):
        """Secant rate of the forces over the coming step of h seconds, from a
        trial of that step with the wheelset motion extrapolated linearly
        (q + s q', q' + s q''): the structure extrapolates the vehicle-state
        part of the forces linearly over the step, and with this rate it
        reaches the forces the vehicle will actually produce, up to the
        vehicle's response to the (small) deviation of the wheelsets from
        that extrapolation.  The instantaneous rate (``force_rates``) misses
        the curvature of the forces, 1.8 % of a bogie's pitch acceleration SD
        at a 1 ms step (docs/coupling.md).  ``ag``: (value, rate) of the
        ground acceleration, extrapolated linearly likewise.

        The trial is linear in the state and the inputs, with constant
        matrices: it is one product with its matrix (``_trial_rates`` applied
        to unit columns, made once per h), not a step."""
        return self.forces_and_rates(q, qd, qdd, h, ag)[1]

    def _rate_map(self, h: float):
        """The matrix of _trial_rates over [x; x'; x''; q; q'; q''; a_g; a_g']."""
        n, nq = self.port.n, self.port.Bu.shape[1]
        k = 3 * n + 3 * nq + 4
        eye = np.eye(k)
        saved = self.state()
        x, v, a = eye[:n], eye[n:2 * n], eye[2 * n:3 * n]
        o = 3 * n
        q, qd, qdd = eye[o:o + nq], eye[o + nq:o + 2 * nq], eye[o + 2 * nq:o + 3 * nq]
        ag = (eye[o + 3 * nq:o + 3 * nq + 2], eye[o + 3 * nq + 2:])
        try:
            self.x, self.v, self.a = x.copy(), v.copy(), a.copy()
            R = self._trial_rates(q, qd, qdd, h, ag)
        finally:
            self.restore(saved)
        return R

    def _trial_rates(self, q, qd, qdd, h: float, ag=None):
        """predicted_rates by the trial step itself."""
        saved = self.state()
        m = max(1, int(round(h / self.sc.dt)))
        d = h / m
        f0 = self.forces(q, qd)
        ground = (lambda s: None) if ag is None else (lambda s: ag[0] + s * ag[1])
        for j in range(m):
            sa, sb = j * d, (j + 1) * d
            self.step(self.load(q + sa * qd, qd + sa * qdd, ground(sa)),
                      self.load(q + sb * qd, qd + sb * qdd, ground(sb)))
        f1 = self.forces(q + h * qd, qd + h * qdd)
        self.restore(saved)
        return (f1 - f0) / h

    def state(self):
        return (self.x.copy(), self.v.copy(), self.a.copy())

    def restore(self, st) -> None:
        self.x, self.v, self.a = (s.copy() for s in st)


def _dense(a) -> np.ndarray:
    return a.toarray() if sp.issparse(a) else np.asarray(a, float)


def jacobian_blocks(port, n_axles: int):
    """Per-wheelset 4x4 blocks of the sprung port's feedthrough (Eu, Ev),
    (n_axles, 4, 4) each: what the vehicle unit publishes.  A suspension that
    couples wheelsets directly (a condensed bogie) has off-diagonal blocks;
    the structure then treats those explicitly, as part of f_state."""
    return [np.array([E[4 * a:4 * a + 4, 4 * a:4 * a + 4] for a in range(n_axles)])
            for E in (port.Eu, port.Ev)]


class StructureSide:
    """Structure + wheelsets, with the sprung part's forces frozen over a
    step: a CoupledSolver whose port is every car's wheelsets composed with
    the sprung feedthrough (models.vehicle.jacobian_port)."""

    def __init__(self, ssys, car_params: list, car_types: list, wheel_rail: dict,
                 Ju, Jv, gravity, dt: float | None = None):
        """Ju, Jv: (n_axles, 4, 4) feedthrough blocks of the sprung port."""
        self.sys = ssys
        self.gravity = np.asarray(gravity, float)
        self.Ju, self.Jv = sla.block_diag(*Ju), sla.block_diag(*Jv)
        # the blocks themselves for the step's products: a product by axle
        # (_by_axle) costs the blocks' entries, not the whole matrix's
        self._J = (np.array(Ju, float), np.array(Jv, float))
        ports, Qw, Qx = [], [], []
        w = vehicle.WHEELSETS
        for i, c in enumerate(car_params):
            sl = slice(4 * w * i, 4 * w * (i + 1))
            jac = vehicle.jacobian_port(self.Ju[sl, sl], self.Jv[sl, sl])
            wheels = vehicle.wheelset_port(c, wheel_rail, ssys.axles.speed)
            ports.append(vehicle.compose(jac, wheels, c["b0"]))
            a, b = vehicle.wheelset_motion(c["b0"])
            Qw.append(a), Qx.append(b)
        port = vehicle.reorder_inputs_by_kind(vehicle.stack_ports(ports), len(ports),
                                              vehicle.N_CONTACT)
        self.solver = CoupledSolver(ssys, port, car_types, dt)
        self.Qw, self.Qx = sla.block_diag(*Qw), sla.block_diag(*Qx)
        n_q = self.Qw.shape[0]
        # Qx picks a wheelset state into a row of q (lateral, yaw: one 1 in
        # the rows it fills, Qw none there): q[rows] = x_w[cols], no product
        rx, cx = np.nonzero(self.Qx)
        self._Qx_pick = None
        if (np.all(self.Qx[rx, cx] == 1.0) and len(set(rx.tolist())) == len(rx)
                and not np.any(self.Qw[rx])):
            self._Qx_pick = (rx, cx)
        lanes = len(self.gravity)
        self.f_state0 = np.zeros((n_q, lanes))
        self.f_state_rate = np.zeros((n_q, lanes))
        self.t_f_state = 0.0
        self.st = None
        self.excitation = None
        # (state, f_state) the state's load F was made with: a new f_state
        # changes F by its own part only (CoupledSolver.load_f_state)
        self._F_with = None

    @property
    def channels(self):
        return self.solver.channels

    @property
    def dt(self) -> float:
        """The internal integration step."""
        return self.solver.scheme.dt

    @property
    def started(self) -> bool:
        return self.st is not None

    def finite(self) -> bool:
        return bool(np.isfinite(self.st.X).all())

    def f_state_at(self, t: float):
        return self.f_state0 + (t - self.t_f_state) * self.f_state_rate

    # -- wheelset motion (what the vehicle receives) --------------------------
    def motion(self, st=None):
        """q, q', q'' of every wheelset (4 per axle: z, roll, y, yaw).  A
        step is asked for its motion several times (the output, the forces'
        hand-over, the channels): computed once per state."""
        st = st or self.st
        cached = getattr(self, "_motion", None)
        if cached is not None and cached[0] is st:
            return cached[1]
        out = self._motion_of(st)
        self._motion = (st, out)
        return out

    def _motion_of(self, st):
        s, nv = self.solver, self.solver.nv
        ops, vals = st.ops, st.values
        u, ud, ua = st.X[nv:], st.V[nv:], st.A[nv:]
        # the vertical contact inputs (all that Qw takes)
        w, wd = coupling.port_inputs(ops, s.speed, u, ud, vals, st.rows, vertical=True)
        wdd = coupling.wheel_vertical_accelerations(ops, s.speed, u, ud, ua, vals, st.rows)
        return tuple(self._q_of(a, x[:nv]) for a, x in ((w, st.X), (wd, st.V), (wdd, st.A)))

    def _q_of(self, w, xw):
        """Qw w + Qx x_w (Qx a pick where it is one: the same values)."""
        if self._Qx_pick is None:
            return self.Qw @ w + self.Qx @ xw
        rx, cx = self._Qx_pick
        q = self.Qw @ w
        q[rx] += xw[cx]
        return q

    def _by_axle(self, which: int, x):
        """J x for J = Ju (which 0) or Jv (1), block by block:
        (n_axles, 4, 4) @ (n_axles, 4, lanes)."""
        blocks = self._J[which]
        return np.matmul(blocks, x.reshape(len(blocks), 4, -1)).reshape(x.shape)

    def static_motion(self):
        """q and q' of the static state (no irregularity), for the vehicle's
        equilibrium."""
        st = self.st
        zero = self.sys.zero_values(st.X.shape[1], st.t)
        s, nv = self.solver, self.solver.nv
        w, wd = coupling.port_inputs(st.ops, s.speed, st.X[nv:], st.V[nv:], zero)
        n = self.sys.contacts.n
        return (self.Qw @ w[:n] + self.Qx @ st.X[:nv],
                self.Qw @ wd[:n] + self.Qx @ st.V[:nv])

    # -- exchange ------------------------------------------------------------
    def f_state_from(self, f, motion=None):
        """The vehicle-state part of the suspension forces f, with the
        wheelset motion of the current state (or ``motion``):
        f_state = f - Ju q - Jv q'."""
        q, qd, _ = self.motion() if motion is None else motion
        out = f - self._by_axle(0, q)
        out -= self._by_axle(1, qd)
        return out

    def freeze(self, t: float, f, f_rate=None, motion=None) -> None:
        """Take the suspension forces f (and rates) received at t, the start
        of a step, with the wheelset motion of the current state (or the
        motion ``(q, q', q'')`` the vehicle evaluated them with)."""
        motion = self.motion() if motion is None else motion
        self.f_state0 = self.f_state_from(f, motion)
        _, qd, qdd = motion
        if f_rate is None:
            self.f_state_rate = np.zeros_like(self.f_state0)
        else:
            self.f_state_rate = f_rate - self._by_axle(0, qd)
            self.f_state_rate -= self._by_axle(1, qdd)
        self.t_f_state = t
        if self.st.t == 0.0 or self.solver.scheme.takes_start_load:
            self.st = self._with_f_state(self.f_state_at(self.st.t))
        # else (Newmark) the state's load stays made with the forces before
        # (self._F_with says which): the step takes the end load alone, so the
        # product with the contact rows that would make it again (a tenth of
        # the quick case's structure step) is not made

    def _with_f_state(self, f_state):
        """The current state with the load for the forces f_state: at t = 0 (the
        first forces of the run) also accelerations consistent with them."""
        st = self.st
        if st.t == 0.0 and self.excitation is not None:
            return self._made(self.solver.begin(self.excitation, self.gravity, st.X, st.V,
                                                f_state), f_state)
        if self._F_with is not None and self._F_with[0] is st:
            F = self.solver.load_f_state(st.ops, f_state - self._F_with[1])
            F += st.F  # (a new array: the sum in place, the same values)
        else:
            F = self.solver.load(st.t, st.ops, st.values, self.gravity, f_state)
        return self._made(Step(st.t, st.X, st.V, st.A, F, st.ops, st.values, st.rows),
                          f_state)

    def _made(self, st, f_state):
        """st, whose load was made with the forces f_state (remembered)."""
        self._F_with = (st, f_state)
        return st

    def predict(self, h: float, excitation, f=None, f_rate=None):
        """The wheelset motion q, q' at the end of a trial of the coming step
        of h seconds, with the forces extrapolated as for a real step (f,
        f_rate: forces just received at the current instant, else the current
        extrapolation), and q'' there as a vehicle that interpolates the
        motion over the step towards this prediction sees it (cubic Hermite,
        models.signals).  Changes nothing."""
        saved = (self.st, self.f_state0, self.f_state_rate, self.t_f_state, self._F_with)
        q0, qd0, _ = self.motion()
        try:
            if f is not None:
                self.freeze(self.st.t, f, f_rate)
            for _ in range(max(1, int(round(h / self.solver.scheme.dt)))):
                self.step(excitation)
            q, qd, _ = self.motion()
        finally:
            self.st, self.f_state0, self.f_state_rate, self.t_f_state, self._F_with = saved
        seen = Signal(at_end=True)
        seen.span(0.0, q0, qd0, h, q, qd)
        return q, qd, seen.accel_at(h)

    # -- initial state ---------------------------------------------------------
    def equilibrium(self, excitation, f=None, f_rate=None) -> None:
        """Static state of the lanes with gravity under the static suspension
        forces f and their rates (VehicleSide.static_forces, computed on
        the previous static rails; None: no forces); the master repeats it
        with the vehicle until both agree."""
        s = self.solver
        f_state, gr = np.zeros_like(self.f_state0), np.zeros_like(self.f_state0)
        if f is not None and self.st is not None:
            q, qd = self.static_motion()
            f_state = (f - self.Ju @ q) * self.gravity[None, :]
            if f_rate is not None:
                gr = (f_rate - self.Ju @ qd) * self.gravity[None, :]
        X, V = s.static_state(f_state, gr)
        self.f_state0, self.f_state_rate, self.t_f_state = f_state, gr, 0.0
        self.excitation = excitation
        self.st = self._made(s.begin(excitation, self.gravity, X * self.gravity,
                                     V * self.gravity, f_state), f_state)

    def start(self, excitation) -> None:
        """The state at t = 0 from the static state, with the excitation at
        t = 0 (accelerations consistent with it and the current forces)."""
        st = self.st
        self.excitation = excitation
        self.st = self._made(self.solver.begin(excitation, self.gravity, st.X.copy(),
                                               st.V.copy(), self.f_state0), self.f_state0)

    # -- stepping ----------------------------------------------------------------
    def step(self, excitation) -> None:
        s = self.solver
        t1 = self.st.t + s.scheme.dt
        f1 = self.f_state_at(t1)
        self.st = self._made(s.advance(self.st, excitation, self.gravity, f1), f1)

    def outputs(self, f=None):
        """The report channels of the current state, with the forces f just
        received (None: the extrapolation of the forces the last step used).
        Changes nothing."""
        if f is None:
            st, f_state = self.st, self.f_state_at(self.st.t)
        else:
            f_state = self.f_state_from(f)
            st = self._with_f_state(f_state) if self.st.t == 0.0 else self.st
        return self.solver.outputs(st.t, st.X, st.V, st.A, st.ops, st.values,
                                   self.gravity, f_state, st.rows)

    def state(self):
        """The state as data: with the step's contact rows and the forces its
        load was made with, so that a restored run continues bit for bit as
        the run it was taken from (the rows and the load's update by the
        forces' change are sums that a recomputation matches only to
        round-off)."""
        st = self.st
        ground = getattr(st.values, "ground", None)  # wave passage: the supports' motion
        r = st.rows
        rows = None if r is None else (r.n, r.R, r.u.copy(), r.v.copy(), r.a.copy())
        f_with = (self._F_with[1].copy() if self._F_with is not None
                  and self._F_with[0] is st else None)
        return (st.t, st.X.copy(), st.V.copy(), st.A.copy(), st.F.copy(),
                self.f_state0.copy(), self.f_state_rate.copy(), self.t_f_state,
                None if ground is None else tuple(g.copy() for g in ground), rows, f_with)

    def restore(self, data, excitation) -> None:
        t, X, V, A, F, f_state0, gr, tg, ground, rows, f_with = data
        ops = self.sys.contacts.ops(t)
        vals = self.sys.excite(excitation, t)
        if ground is not None:  # the supports' motion and the rails' at the contacts
            vals.ground = tuple(g.copy() for g in ground)
            vals.quasi_static = self.solver.motion.contact_inputs(
                self.sys.contacts.axle_x(t), self.solver.speed, vals)
        rows = None if rows is None else ContactRows(rows[0], rows[1], *(a.copy()
                                                                        for a in rows[2:]))
        self.st = Step(t, X.copy(), V.copy(), A.copy(), F.copy(), ops, vals, rows)
        # the forces F was made with (None: made again at the next freeze)
        self._F_with = None if f_with is None else (self.st, f_with.copy())
        self.f_state0, self.f_state_rate, self.t_f_state = f_state0.copy(), gr.copy(), tg
