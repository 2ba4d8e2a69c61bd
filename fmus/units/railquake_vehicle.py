"""FMI 2.0 co-simulation unit: the train's sprung part (carbody and bogies on
their suspensions, models.vehicle.sprung_port) for N lanes in lock-step.

Inputs: the motion of every wheelset (z, roll, y, yaw with rates and
accelerations) and the structure's prediction of it one communication step
ahead (used with ``motion_ahead = 1``, for a Jacobi master), and the ground
acceleration (the effective earthquake force on the bodies with
``seismic.formulation = "consistent"``, and the absolute accelerations of
the report channels), not declared with wave passage (the bodies then move
in absolute coordinates, the rails' quasi-static motion reaching them in
the wheelset motion: models.ground.vehicle_takes_ground); outputs: the
primary suspension forces on every wheelset (with rates) and the vehicle
report channels.  Published at initialization
(calculated parameters): the axle layout, the unsprung masses, static loads
and creep data the structure unit carries, and the suspension's Jacobians
with respect to the wheelset motion.
"""
from __future__ import annotations

import numpy as np

from railquake.fmus import interface as nm
from railquake.fmus.base import C, I, V, VectorSlave, block_view
from railquake.fmus.common import scenario_params
from railquake.models import variants, vehicle
from railquake.models.ground import vehicle_takes_ground
from railquake.models.channels import VehicleChannels
from railquake.models.integrators import scheme as make_scheme
from railquake.models.integrators import substeps
from railquake.models.signals import Signal
from railquake.models.cosim_sides import VehicleSide, jacobian_blocks
from railquake.models.coupled_solver import port_ground_force
from railquake.models.excitation import GROUND
from railquake.models.train import build_train


class TrainVehicle(VectorSlave):
    description = "railquake train vehicle (sprung part of every car)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.config
        variant = cfg.get("variant", "ice3_23dof")
        self.modelName = "TrainVehicle" if variant == "ice3_23dof" else \
            f"TrainVehicle_{variant}"
        p0 = scenario_params(cfg.get("scenario", ""), {("train", "vehicle_model"): variant})
        self.p0 = p0
        train = build_train(p0)
        self.n_axles = train.n_axles
        self.takes_ground = vehicle_takes_ground(p0)
        self.parameters("vehicle", p0, cfg.get("scenario", ""), self.takes_ground)
        self.i_axle = {key: np.array([self.real(nm.axle_data(k + 1, key),
                                                C.calculatedParameter, V.fixed,
                                                I.calculated, unit=u, description=d)
                                      for k in range(self.n_axles)])
                       for key, u, d in nm.AXLE_DATA}
        self.i_jac = np.array([[[[self.real(nm.jacobian(k + 1, i + 1, j + 1, r),
                                            C.calculatedParameter, V.fixed, I.calculated,
                                            unit=nm.jacobian_unit(i + 1, j + 1, r))
                                  for j in range(4)] for i in range(4)]
                                for k in range(self.n_axles)] for r in (False, True)])
        # inputs q[order][k*4 + m], outputs f[order][k*4 + m]
        self.i_q = [self.lane_block([nm.motion(k + 1, q, o) for k in range(self.n_axles)
                                     for q in nm.MOTION], causality=C.input,
                                    unit=None, start=0.0) for o in range(3)]
        self.i_qa = [self.lane_block([nm.motion_ahead(k + 1, q, o) for k in range(self.n_axles)
                                      for q in nm.MOTION], causality=C.input,
                                     unit=None, start=0.0) for o in range(2)]
        self.i_g = {(g, o): self.lane_block([nm.ground(g, o)], causality=C.input,
                                            unit=nm.rate_unit("m/s2", o), start=0.0)[0]
                    for g in GROUND for o in range(2) if self.takes_ground}
        self.i_f = [self.lane_block([nm.force(k + 1, f, o) for k in range(self.n_axles)
                                     for f in nm.FORCES], causality=C.output, start=0.0)
                    for o in range(2)]
        port = self._sprung(p0, train, variant)
        self.vch = VehicleChannels(port, train.car_types, lateral_force=False)
        self.i_ch = self.lane_block([c.name for c in self.vch.channels], causality=C.output)
        self._set_units(train)
        self.output_group(np.concatenate([b.ravel() for b in self.i_f]), self._forces_out)
        self.output_group(self.i_ch, self._channels_out)
        self.finish_declarations()
        self.stepper = None

    @staticmethod
    def _sprung(p, train, variant):
        r0 = p["wheel_rail"]["wheel_radius"]
        return vehicle.stack_ports([variants.sprung_port(variant, c, r0)
                                    for c in train.car_params])

    def _set_units(self, train) -> None:
        """Units of the motion/force variables and of the channels."""
        for k in range(self.n_axles):
            for m in range(4):
                for o in range(3):
                    u = nm.rate_unit(nm.MOTION_UNITS[m], o)
                    self.set_unit(self.i_q[o][4 * k + m], u)
                    if o < 2:
                        self.set_unit(self.i_qa[o][4 * k + m], u)
                for o in range(2):
                    self.set_unit(self.i_f[o][4 * k + m], nm.rate_unit(nm.FORCE_UNITS[m], o))
        for c, ch in enumerate(self.vch.channels):
            self.set_unit(self.i_ch[c], ch.unit.replace("^", ""))

    # ---------------------------------------------------------------- build
    def build(self):
        p = self.scenario_params({("train", "vehicle_model"):
                                  self.config.get("variant", "ice3_23dof")})
        train = build_train(p)
        if train.n_axles != self.n_axles:
            raise ValueError(f"the scenario's train has {train.n_axles} axles; this unit "
                             f"was built for {self.n_axles}: rebuild it")
        if vehicle_takes_ground(p) != self.takes_ground:
            raise ValueError("seismic.apparent_velocity differs from the scenario this unit "
                             "was built with (its ground inputs): rebuild it")
        self.p, self.train = p, train
        self.port = self._sprung(p, train, self.config.get("variant", "ice3_23dof"))
        self.stepper = VehicleSide(self.port, make_scheme(p), self.lanes,
                                   port_ground_force(self.port, p))
        # the ground accelerations of both directions as one (2, lanes) signal
        # (elementwise, so the same values as one signal per direction)
        self.ground = (Signal(bool(self.parameter("ground_at_step_end")))
                       if self.takes_ground else None)
        self.gravity = self.lane_parameter("gravity").astype(float)
        self.at_end = bool(self.parameter("inputs_at_step_end"))
        self.ahead = bool(self.parameter("motion_ahead")) and not self.at_end
        self.signal = Signal(self.at_end or self.ahead)
        # the inputs and outputs as views of the value array (each block's
        # references are contiguous, lane_block): reads without a copy, writes
        # by slice; made here, per instance (the declarations are shared)
        r = self._r
        self.v_q = [block_view(r, b) for b in self.i_q]
        self.v_qa = [block_view(r, b) for b in self.i_qa]
        self.v_f = [block_view(r, b) for b in self.i_f]
        self.v_ch = block_view(r, self.i_ch)
        # (2 directions, value and rate, lanes)
        self.v_g = (block_view(r, np.array([[self.i_g[(g, o)] for o in range(2)] for g in GROUND]))
                    if self.takes_ground else None)
        self._load_end = None  # (inputs' instant, ground's instant, load) at a step's end
        self._publish(train)
        self._started = False

    def _publish(self, train) -> None:
        for key, vals in train.axle_data().items():
            self._r[self.i_axle[key]] = vals
        Ju, Jv = jacobian_blocks(self.port, self.n_axles)
        self._r[self.i_jac[0]] = Ju
        self._r[self.i_jac[1]] = Jv

    def _inputs(self):
        """q, q', q'' as set: views of the value array (a caller that keeps
        them copies them, as Signal does)."""
        return self.v_q

    def _inputs_now(self):
        """The wheelset motion at the current instant: the inputs as set, or,
        if none was set since the last step and they belong to its start
        (inputs_at_step_end = 0), their extrapolation over the step, the
        motion the step itself used."""
        if self.inputs_fresh or self.at_end or not self._started:
            return self._inputs()
        q, qd = self.signal.at(self.t)
        return q, qd, self.signal.accel_at(self.t)

    def _ground_inputs(self):
        """The ground accelerations as set, (2, lanes), and their rates."""
        return self.v_g[:, 0], self.v_g[:, 1]

    def _ground_at(self, t: float):
        """Ground acceleration (2, lanes) and its rate at t of the current step
        (None, None: the vehicle takes none, wave passage)."""
        if self.ground is None:
            return None, None
        return self.ground.at(t)

    def _load_at(self, t: float):
        """The vehicle's load at instant t of the current step (the wheelset
        motion and the ground acceleration there)."""
        q, qd = self.signal.at(t)
        return self.stepper.load(q, qd, self._ground_at(t)[0])

    def _forces_out(self):
        st = self.stepper
        if self._phase == "initialization":
            # static iteration with the structure: equilibrium on the given
            # static rails, forces without damping terms (the state is solved
            # again on the inputs present at fmi2ExitInitializationMode)
            q, qd, _ = self._inputs()
            st.equilibrium(q, qd, self.gravity)
            # a lane without gravity has no static state: no static forces,
            # whatever rails it was given (a master that starts from the
            # static motion of a gravity lane, docs/ssp.md)
            f, fr = (x * self.gravity[None, :] for x in st.static_forces(q, qd))
        else:
            q, qd, qdd = self._inputs_now()
            # the rate that carries the structure's linear extrapolation of
            # the forces to the vehicle's own prediction for the next step
            ag = self._ground_at(self.t) if self._started and self.ground is not None \
                else None
            f, fr = st.forces_and_rates(q, qd, qdd, self.p["cosim"]["step"], ag)
        self.v_f[0][...] = f
        self.v_f[1][...] = fr

    def _channels_out(self):
        ag = self._ground_at(self.t)[0] if self._started else None
        self.v_ch[...] = self.vch.compute(self.stepper.a, None, ag)

    def initial_state(self):
        self.t = 0.0
        if self.inputs_set:
            self._start()
        # else a master that set no input before the run (fmpy's SSP master):
        # the equilibrium is taken on the first inputs received, at the first step

    def _start(self):
        """Equilibrium on the inputs present (the static rails the master's
        static iteration ended with), accelerations from them."""
        q, qd, qdd = self._inputs()
        if self.ground is not None:
            self.ground.start(0.0, *self._ground_inputs())
        self.stepper.equilibrium(q, qd, self.gravity)
        self.stepper.start(q, qd, self._ground_at(0.0)[0])
        self.signal.start(0.0, q, qd, qdd)
        self._started = True

    def advance(self, t, h):
        dt = self.stepper.sc.dt
        m = substeps(h, dt)
        if not self._started:
            self._start()
        q, qd, qdd = self._inputs()
        if self.ahead:
            self.signal.span(t, q, qd, t + h, *self.v_qa)
        else:
            self.signal.update(t, q, qd, qdd, h=h)
        if self.ground is not None:
            self.ground.update(t, *self._ground_inputs(), h=h)
        st = self.stepper
        # the load at an internal step's end is the next one's start: made
        # once per instant; at the step's start it is the last step's end
        # load when the inputs there are the values that load was made from
        # (inputs at the step's end: the same objects, Signal.instant)
        at_start = (self.signal.instant(t),
                    self.ground.instant(t) if self.ground is not None else None)
        end = self._load_end
        if at_start[0] is not None and end is not None and end[0] is at_start[0] \
                and end[1] is at_start[1]:
            fa = end[2]
        else:
            fa = self._load_at(t)
        for j in range(m):
            tb = t + (j + 1) * dt
            fb = self._load_at(tb)
            st.step(fa, fb)
            fa = fb
        self._load_end = (self.signal.instant(tb),
                          self.ground.instant(tb) if self.ground is not None else None, fb)
        if not np.isfinite(st.x).all():
            raise FloatingPointError(f"vehicle state became non-finite at t = {t + h:.4f} s")
        self.t = t + h

    def extra_state(self):
        if self.stepper is None:
            return None
        return (self.stepper.state(), self.signal.state(), getattr(self, "t", 0.0),
                self._started, None if self.ground is None else self.ground.state())

    def restore_extra_state(self, extra):
        if extra is not None:
            self.stepper.restore(extra[0])
            self.signal.restore(extra[1])
            self.t, self._started = extra[2:4]
            if self.ground is not None:
                self.ground.restore(extra[4])
            self._load_end = None

