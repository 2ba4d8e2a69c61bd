"""FMI 2.0 co-simulation unit: slab track and bridge with the wheelsets riding
on it (rails, slabs, girders, piers; wheelset vertical and roll inertia as
moving masses under the no-jump condition; wheelset lateral and yaw motion
with the wheel-rail creep forces), for N lanes in lock-step sharing one
factorization per step (models.cosim_sides.StructureSide).

Inputs: the primary suspension forces on every wheelset (with rates), the
irregularities at every axle and the ground acceleration: one per lane under
uniform ground motion, one per support and lane with wave passage
(``ground[k].acc_y``; seismic.apparent_velocity finite, docs/assumptions.md
A26), where the structure moves relative to its quasi-static motion under
the supports' loads and its wheelsets ride on the rails' absolute motion
(models.ground), so the wheelset motion it gives the vehicle is absolute.  Outputs: the
motion of every wheelset, its prediction one communication step ahead
(``lookahead``), and the structure report channels.  Parameters
from the vehicle unit (axle layout, unsprung masses, loads, creep data,
suspension Jacobians) arrive at initialization; the initial positions of the
axles are published for the excitation unit.
"""
from __future__ import annotations

import numpy as np

from railquake.fmus import interface as nm
from railquake.fmus.base import C, I, Slots, V, VectorSlave
from railquake.fmus.common import SignalExcitation, scenario_params
from railquake.models import seismic, variants, vehicle
from railquake.models.channels import structure_side_channels
from railquake.models.cosim_sides import StructureSide, jacobian_blocks
from railquake.models.excitation import GROUND, TRACK
from railquake.models.integrators import substeps
from railquake.models.signals import taylor
from railquake.models.system import StructureSystem
from railquake.models.train import axles_from_data, build_train, car_sequence, wheelset_cars

class SlabTrackBridge(VectorSlave):
    description = "railquake slab track and bridge with the wheelsets"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.config
        p0 = scenario_params(cfg.get("scenario", ""), {})
        train = build_train(p0)
        self.n_axles = train.n_axles
        self.parameters("structure", p0, cfg.get("scenario", ""))
        # axle data and Jacobians from the vehicle (defaults: the build scenario)
        jac = jacobian_blocks(vehicle.stack_ports(
            [variants.sprung_port(train.variant, c, p0["wheel_rail"]["wheel_radius"])
             for c in train.car_params]), self.n_axles)
        defaults = train.axle_data()
        self.i_axle = {key: np.array([self.real(nm.axle_data(k + 1, key), C.parameter,
                                                V.fixed, unit=u, start=defaults[key][k],
                                                description=d)
                                      for k in range(self.n_axles)])
                       for key, u, d in nm.AXLE_DATA}
        self.i_jac = np.array([[[[self.real(nm.jacobian(k + 1, i + 1, j + 1, r), C.parameter,
                                            V.fixed, unit=nm.jacobian_unit(i + 1, j + 1, r),
                                            start=jac[int(r)][k, i, j])
                                  for j in range(4)] for i in range(4)]
                                for k in range(self.n_axles)] for r in (False, True)])
        self.i_x0 = np.array([self.real(nm.axle_data(k + 1, "x0"), C.calculatedParameter,
                                        V.fixed, I.calculated, unit="m",
                                        description="axle position along the track at t = 0")
                              for k in range(self.n_axles)])
        self.real("duration", C.calculatedParameter, V.fixed, I.calculated, unit="s",
                  description="time until the train has left the bridge")
        n = self.n_axles
        self.i_f = [self.lane_block([nm.force(k + 1, f, o) for k in range(n)
                                     for f in nm.FORCES], causality=C.input)
                    for o in range(2)]
        self.i_r = {(s, o): self.lane_block([nm.irregularity(k + 1, s, o) for k in range(n)],
                                            causality=C.input, unit=nm.rate_unit("m", o))
                    for s in TRACK for o in range(3)}
        # (lanes,) under uniform ground motion, (supports, lanes) with wave passage
        self.supports = supports = seismic.n_supports(p0)
        self.i_g = {(g, o): self.lane_block(nm.ground_names(g, o, supports),
                                            causality=C.input, unit=nm.rate_unit("m/s2", o))
                    for g in GROUND for o in range(2)}
        if supports is None:
            self.i_g = {key: idx[0] for key, idx in self.i_g.items()}
        self.i_q = [self.lane_block([nm.motion(k + 1, q, o) for k in range(n)
                                     for q in nm.MOTION], causality=C.output)
                    for o in range(3)]
        self.i_qa = [self.lane_block([nm.motion_ahead(k + 1, q, o) for k in range(n)
                                      for q in nm.MOTION], causality=C.output)
                     for o in range(2)]
        ssys_channels = structure_side_channels(p0, train)
        self.i_ch = self.lane_block([c.name for c in ssys_channels], causality=C.output)
        self._units(ssys_channels)
        # the same variables for the step's reads and writes: each lane block
        # is a run of references, so a view of the values, not a gather
        self.s_f = [Slots(b) for b in self.i_f]
        self.s_r = {key: Slots(b) for key, b in self.i_r.items()}
        self.s_g = {key: Slots(b) for key, b in self.i_g.items()}
        self.s_q = [Slots(b) for b in self.i_q]
        self.s_qa = [Slots(b) for b in self.i_qa]
        self.s_ch = Slots(self.i_ch)
        self.output_group(np.concatenate([b.ravel() for b in self.i_q]), self._motion_out)
        self.output_group(np.concatenate([b.ravel() for b in self.i_qa]), self._ahead_out)
        self.output_group(self.i_ch, self._channels_out)
        self.finish_declarations()
        self.side = None

    def _units(self, channels) -> None:
        for k in range(self.n_axles):
            for m in range(4):
                for o in range(3):
                    self.set_unit(self.i_q[o][4 * k + m], nm.rate_unit(nm.MOTION_UNITS[m], o))
                for o in range(2):
                    self.set_unit(self.i_f[o][4 * k + m], nm.rate_unit(nm.FORCE_UNITS[m], o))
                    self.set_unit(self.i_qa[o][4 * k + m], nm.rate_unit(nm.MOTION_UNITS[m], o))
        for c, ch in enumerate(channels):
            self.set_unit(self.i_ch[c], ch.unit.replace("^", ""))

    # ---------------------------------------------------------------- build
    def build(self):
        r = self._r
        p = self.scenario_params()
        if seismic.n_supports(p) != self.supports:  # its ground inputs
            raise ValueError("seismic.apparent_velocity or bridge.n_spans differ from the "
                             "scenario this unit was built with (its ground inputs): "
                             "rebuild it")
        a = {key: r[self.i_axle[key]] for key, _u, _d in nm.AXLE_DATA}
        # the modal reduction this FMU was built with is in its resources
        self.ssys = StructureSystem(p, axles_from_data(a, p["train"]["speed_kmh"] / 3.6),
                                    read_dirs=(self.resources,))
        cars = wheelset_cars(a)
        Ju, Jv = r[self.i_jac[0]], r[self.i_jac[1]]
        self.gravity = self.lane_parameter("gravity").astype(float)
        self.exc = SignalExcitation(self.n_axles, self.lanes,
                                    bool(self.parameter("inputs_at_step_end")))
        self.side = StructureSide(self.ssys, cars, car_sequence(p), p["wheel_rail"], Ju, Jv,
                                  self.gravity)
        self._r[self.i_x0] = self.ssys.contacts.x0
        self._r[self.idx("duration")] = self.ssys.duration
        self.p = p
        self.lookahead = bool(self.parameter("lookahead"))
        self.h = p["cosim"]["step"]  # the communication step (the last one taken)
        self._eq_done = False

    def _read_excitation(self, t, h=0.0, first=False):
        rr = self._r  # (views: the signals take copies)
        r = {s: tuple(self.s_r[(s, o)].read(rr) for o in range(3)) for s in TRACK}
        g = {q: tuple(self.s_g[(q, o)].read(rr) for o in range(2)) for q in GROUND}
        self.exc.set(t, r, g, h, first)

    def _forces(self):
        """The suspension forces and their rates received (views of the
        inputs: what takes them computes from them at once)."""
        return self.s_f[0].read(self._r), self.s_f[1].read(self._r)

    def _motion_out(self):
        side = self.side
        if self._phase == "initialization":
            # static iteration: each read re-solves under the latest forces
            f, fr = self._forces()
            self._read_excitation(0.0, first=True)
            side.equilibrium(self.exc, f if self._eq_done else None,
                             fr if self._eq_done else None)
            self._eq_done = True
            q, qd = side.static_motion()
            self.s_q[0].write(self._r, q)
            self.s_q[1].write(self._r, qd)
            # the accelerations the run starts with (a master that hands
            # these values over last gives the vehicle the same as at t = 0)
            self.s_q[2].write(self._r, side.motion()[2])
            return
        for o, v in enumerate(side.motion()):
            self.s_q[o].write(self._r, v)

    def _predict(self, forces=None) -> None:
        """lookahead = 1: the wheelset motion at the end of the coming
        communication step, from a trial of that step (made when the current
        instant is reached, so reading it changes nothing).  A vehicle with
        motion_ahead = 1 integrates towards it and, read before new inputs are
        set (a Jacobi master), evaluates its forces with it: the structure
        takes the forces it receives then with that motion."""
        if self.lookahead:
            f, fr = forces if forces is not None else (None, None)
            self._ahead[_instant(self.t + self.h)] = self.side.predict(
                self.h, self.exc.extrapolated(), f, fr)

    def _ahead_out(self):
        """The wheelset motion at the end of the coming communication step:
        the structure's prediction (lookahead = 1) or the Taylor extrapolation
        of the motion.  In initialization mode the prediction is made from
        the static state under the latest forces, the one the unit publishes
        at t = 0 after initialization: a master that exchanges nothing
        between fmi2ExitInitializationMode and the first step (fmpy's
        container FMU, docs/ssp.md) gives the vehicle the same first step."""
        h = self.h
        if self._phase == "running" and self.lookahead:
            q, qd, _ = self._ahead[_instant(self.t + h)]
        elif self._phase == "initialization" and self.lookahead:
            self.compute_group(self._motion_out)
            f = self._forces() if self.inputs_set else (None, None)
            q, qd, _ = self.side.predict(h, self.exc.extrapolated(), *f)
        else:
            self.compute_group(self._motion_out)
            q, qd = taylor(*(self._r[b] for b in self.i_q), h)
        self.s_qa[0].write(self._r, q)
        self.s_qa[1].write(self._r, qd)

    def _channels_out(self):
        """The channels at the current instant (the vertical wheel-rail force
        feeds the suspension forces through): with the forces received since
        the last step, or, if none was set (a master that reads outputs before
        it sets the new inputs), with the forces the step used at its end."""
        if self._phase != "running":
            return
        f = self._forces()[0] if self.inputs_fresh else None
        self.s_ch.write(self._r, self.side.outputs(f))

    def initial_state(self):
        self._read_excitation(0.0, first=True)
        f, fr = self._forces()
        if not self._eq_done:
            self.side.equilibrium(self.exc)
        self.side.start(self.exc)
        self.t = 0.0
        self._ahead = {}
        self._predict(self._forces() if self.inputs_set else None)

    def advance(self, t, h):
        side = self.side
        m = substeps(h, side.dt)
        f, fr = self._forces()
        # the forces received at the start of the step, with the motion the
        # vehicle evaluated them with (lookahead: the prediction it was given)
        seen = self._ahead.pop(_instant(t), None) if self.lookahead else None
        self._ahead = {k: v for k, v in self._ahead.items() if k > _instant(t)}
        side.freeze(t, f, fr, seen)
        self._read_excitation(t, h)
        for _ in range(m):
            side.step(self.exc)
        self.h = h
        if not side.finite():
            raise FloatingPointError(f"structure state became non-finite at t = {t + h:.4f} s")
        self.t = t + h
        self._predict()

    def extra_state(self):
        if self.side is None or not self.side.started:
            return None
        return (self.side.state(), self.exc.state(), getattr(self, "t", 0.0), self.h,
                dict(getattr(self, "_ahead", {})))

    def restore_extra_state(self, extra):
        if extra is not None:
            self.exc.restore(extra[1])
            self.side.restore(extra[0], self.exc)
            self.t, self.h = extra[2:4]
            self._ahead = dict(extra[4])


def _instant(t: float) -> int:
    """A communication point as a key (nanoseconds)."""
    return int(round(t * 1e9))
