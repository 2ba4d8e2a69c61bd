"""The co-simulation engine: the three FMUs loaded with fmpy, connected by a
table generated from their variables, stepped with a fixed communication
step in Gauss-Seidel (default) or Jacobi order.

Order of one communication step [t, t + H]:

* the excitation unit first (it has no inputs), so the others receive its
  values at t + H (its outputs are exact at every instant);
* Gauss-Seidel: the structure steps with the suspension forces of t
  (extrapolated with their rates), then the vehicle with the wheelset motion
  of t + H (Hermite interpolation inside the step);
* Jacobi: both step from the values of t; every output is read right after
  the steps, before the new inputs are set (as libcosim's fixed-step
  algorithm does), then the values are exchanged.  The structure publishes
  its prediction of the wheelset motion at the end of the coming step (a
  trial step, ``lookahead = 1``), the vehicle integrates towards it
  (``motion_ahead = 1``).

A lane count is fixed when the FMUs are built; a batch with fewer lanes is
padded with idle lanes.  Only values that can differ from zero cross: the
lane table says which sources each lane excites, and an idle lane's values
stay zero (fmus.protocol.exchanged).
"""
from __future__ import annotations

import time as _time
from dataclasses import replace

import numpy as np

from railquake.fmus import interface as nm
from railquake.fmus import protocol
from railquake.models.excitation import enabled_sources, excited_sources
from railquake.models.ground import vehicle_takes_ground
from railquake.models.recorder import Keep, Recorder

from . import user_vehicle
from .fmu_unit import FmuUnit, UnitError, UnitFile
from .vehicle_instances import VehicleInstances

FMU_DIR = None  # the FMU cache of fmus.build (~/.cache/railquake/fmus)
INIT_ITERATIONS = 6  # static vehicle/structure iterations (contraction ~0.01 each)


class CosimDivergence(FloatingPointError):
    """The coupled run blew up; the message names the unit, time and remedy."""


class Link:
    """Outputs of one unit that feed inputs of the same name of another."""

    def __init__(self, src: FmuUnit, dst: FmuUnit, names: list):
        self.src, self.dst, self.names = src, dst, names
        self.get = src.block(names)
        # the inputs set from the buffer the outputs are read into (no copy
        # between; a VehicleInstances unit keeps its own, in lane order)
        self.put = (dst.block(names, self.get.val) if isinstance(dst, FmuUnit)
                    else dst.block(names))

    def transfer(self) -> None:
        self.dst.set(self.put, self.src.get(self.get))

    def fetch(self) -> None:
        """Read the outputs (transfer = fetch, then deliver)."""
        self.src.get(self.get)

    def deliver(self) -> None:
        """Set the inputs to the outputs last fetched."""
        self.dst.set(self.put, self.get.val)


def link(src: FmuUnit, dst: FmuUnit, skip=None, keep=None):
    """The Link of every output of src with the name of an input of dst
    (fmus.protocol.connected; names containing ``skip`` left out, and with
    ``keep``, a filter of the names, only those it keeps); None if none."""
    names = protocol.connected(src.names("output", "Real"), dst.names("input", "Real"), skip)
    if keep is not None:
        kept = set(keep(names))
        # a value left out stays at the input's start value: only where that is 0
        # (a user's vehicle FMU may declare another)
        names = [n for n in names if n in kept or not _starts_at_zero(dst, n)]
    return Link(src, dst, names) if names else None


def _starts_at_zero(unit: FmuUnit, name: str) -> bool:
    start = unit.vars[name].start
    try:
        return start is not None and float(start) == 0.0
    except ValueError:
        return False


def _transfer(lk: Link | None) -> None:
    if lk is not None:
        lk.transfer()


class CosimEngine:
    """The engine interface over the three FMUs of a scenario (built once);
    every ``run_lanes`` is a CosimRun of its own."""

    def __init__(self, p: dict, fmu_dir=FMU_DIR, log=None):
        self.p = p
        self.user_vehicle = user_vehicle.fmu_path(p)  # a user's vehicle FMU, or None
        self.lanes = user_vehicle.unit_lanes(p)  # one: a user's FMU lane by lane
        # a user's one-lane FMU instantiated once per lane (master.vehicle_instances)
        self.per_lane = bool(self.user_vehicle) and self.lanes > 1
        if self.user_vehicle:  # checked again here (user_vehicle.attached checks it first)
            user_vehicle.check(self.user_vehicle, p)
        # the units' scenario text (without cosim.vehicle_fmu), their scenario
        # parameter (their cache key leaves out the speed: user_vehicle.units_key)
        self.text = user_vehicle.units_text(p)
        # the user's FMU as the vehicle: the built-in vehicle unit is not built
        self.paths = user_vehicle.unit_paths(p, self.lanes, fmu_dir, log, master=True)
        # canonical order (as the monolithic), without those a user's FMU lacks
        self.channels = user_vehicle.report_outline(p).channels
        self._files = {}  # UnitFile per kind, read once for all the engine's batches

    def unit_file(self, kind: str) -> UnitFile:
        if kind not in self._files:
            self._files[kind] = UnitFile(self.paths[kind])
        return self._files[kind]

    def run_lanes(self, lanes, gravity, out_every: int = 1, progress=None,
                  extremes: bool = True, t_from: float = 0.0, keep: Keep | None = None):
        """The engine interface (as models.monolithic.Monolithic.run_lanes):
        the lanes become the excitation unit's integer lane table here, at
        the FMU boundary."""
        n = len(gravity)
        if self.user_vehicle and self.lanes == 1 and n > 1:  # one-lane units: lane by lane
            return self._lane_by_lane(lanes.table(), gravity, out_every, progress, extremes,
                                      t_from, keep)
        if n > self.lanes:
            raise ValueError(f"{n} lanes in a batch; the FMUs were built for {self.lanes}")
        table = {k: np.concatenate([v, np.zeros(self.lanes - n, dtype=v.dtype)])
                 for k, v in lanes.table().items()}  # padded with idle lanes
        grav = np.concatenate([np.asarray(gravity, float), np.zeros(self.lanes - n)])
        with CosimRun(self, table, grav) as run:
            return run.loop(n, out_every, progress, extremes, t_from, keep)

    def _lane_by_lane(self, table: dict, gravity, out_every: int, progress, extremes: bool,
                      t_from: float, keep: Keep | None = None):
        """Every lane of a batch as its own one-lane co-simulation, the results
        stacked (a user's one-lane vehicle FMU that can be instantiated only
        once per process: master.user_vehicle)."""
        parts = []
        for lane in range(len(gravity)):
            one = {k: np.asarray(v)[lane:lane + 1] for k, v in table.items()}
            with CosimRun(self, one, np.asarray(gravity, float)[lane:lane + 1]) as run:
                parts.append(run.loop(1, out_every, progress, extremes, t_from, keep))
        res = parts[0]
        res.values = np.concatenate([r.values for r in parts], axis=2)
        if res.fine is not None:
            res.fine = np.concatenate([r.fine for r in parts], axis=2)
        res.max = np.concatenate([r.max for r in parts], axis=1)
        res.min = np.concatenate([r.min for r in parts], axis=1)
        res.wall = sum(r.wall for r in parts)
        return res


class CosimRun:
    """One batch through the three units: loaded, wired and initialized at
    entry, freed at exit."""

    _q_bound = None  # (bound, |q|, |q| < bound) of _check, made at its first call

    def __init__(self, engine: CosimEngine, table: dict, gravity):
        """table: the excitation unit's integer lane table, gravity 0/1 per
        lane, both for all the units' lanes."""
        self.p, self.channels, self.lanes = engine.p, engine.channels, engine.lanes
        self.t0 = _time.perf_counter()
        self.gs = self.p["cosim"]["ordering"] == "gauss-seidel"
        self.u = {}
        idle = (np.asarray(table["mode"]) == 0) & (np.asarray(gravity) == 0)
        try:
            for k in engine.paths:
                self.u[k] = (VehicleInstances(engine.unit_file(k), self.lanes, ~idle)
                             if k == "vehicle" and engine.per_lane
                             else FmuUnit(engine.unit_file(k), k))
            values = protocol.setup_values(self.p, engine.text, self.p["cosim"]["ordering"],
                                           gravity, table)
            for kind, unit in self.u.items():
                unit.set_values(protocol.for_unit(values[kind], unit.vars))
            u = self.u
            # only the values that can differ from zero cross (fmus.protocol.exchanged)
            excited = excited_sources(table, enabled_sources(self.p))
            keep = lambda names: protocol.exchanged(names, self.lanes, excited, idle)
            self.l_exc = link(u["excitation"], u["structure"], keep=keep)  # None: no excitation
            # ground.acc_y/_z; None with wave passage (the excitation's ground is
            # per support, ground[k].acc_y, for the structure; the vehicle takes none)
            self.l_ground = link(u["excitation"], u["vehicle"], keep=keep)
            # the predicted motion (wheelset[k].*_ahead) only matters to Jacobi
            self.l_q = link(u["structure"], u["vehicle"], skip="_ahead" if self.gs else None,
                            keep=keep)
            self.l_f = link(u["vehicle"], u["structure"], keep=keep)
            self._channel_blocks()
            self._initialize()
        except BaseException:
            self.close()
            raise

    @property
    def links(self) -> list:
        """The links of the run (a None link, nothing to pass, left out)."""
        return [lk for lk in (self.l_exc, self.l_ground, self.l_q, self.l_f) if lk is not None]

    def values_per_step(self) -> int:
        """Values read and written per communication step by the links (the
        channels read come on top)."""
        return sum(2 * len(lk.names) for lk in self.links)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        for unit in self.u.values():
            unit.close()

    def _initialize(self) -> None:
        """The initialization sequence (module functions below), whole."""
        enter_initialization(self.u)
        static_state(self.u, (self.l_exc, self.l_ground), self.l_q, self.l_f)
        exit_initialization(self.u, self.l_q, self.l_f)

    def _channel_blocks(self) -> None:
        """One block of channel outputs per unit, and where each canonical
        channel sits in them."""
        u, L = self.u, self.lanes
        owner = {c.name: "vehicle" if nm.lane(c.name, 0, L) in u["vehicle"].vars
                 else "structure" for c in self.channels}
        self.ch = []
        for kind in ("vehicle", "structure"):
            names = [c.name for c in self.channels if owner[c.name] == kind]
            block = u[kind].block([nm.lane(n, l, L) for n in names for l in range(L)])
            self.ch.append((u[kind], block, [self.channels.index(c) for c in self.channels
                                             if owner[c.name] == kind]))
        self.q_block = self.l_q.get
        base = [nm.base_name(n, L) for n in self.l_q.names]
        self.q_disp = np.array([not b.endswith(("_rate", "_accel", "_rate_ahead"))
                                for b in base])
        # the wheelsets' displacements stay below 1 m (or rad) relative to the
        # ground; with wave passage they are absolute and carry the supports'
        # displacement (up to about half a metre, docs/architecture.md):
        # a bound no ground motion reaches, still met within a few steps by a
        # diverging exchange (it grows by a factor each step)
        self.q_limit = 1.0 if vehicle_takes_ground(self.p) else 1e3

    def _read_channels(self) -> np.ndarray:
        out = np.empty((len(self.channels), self.lanes))
        for unit, block, rows in self.ch:
            out[rows] = unit.get(block).reshape(len(rows), self.lanes)
        return out

    def loop(self, n_real, out_every, progress, extremes=True, t_from=0.0, keep=None):
        p, u = self.p, self.u
        dt, H = p["solver"]["dt"], p["cosim"]["step"]
        m = int(round(H / dt))
        for key, every in (("run.output_every", out_every),
                           ("safety.output_every", 0 if keep is None else keep.fine_every)):
            if every % m:
                raise ValueError(f"{key} ({every}) must be a multiple of "
                                 f"cosim.step / solver.dt ({m})")
        duration = float(u["structure"].get_real(["duration"])[0])
        n_comm = int(round(duration / H))
        rec = Recorder(out_every // m, extremes, t_from, self.channels,
                       f"reduce cosim.step (now {H} s) or solver.dt",
                       keep and replace(keep, fine_every=keep.fine_every // m))
        rec.add(0, 0.0, self._read_channels())
        for k in range(n_comm):
            t = k * H
            self.step(t, H, (lambda: rec.add(k + 1, t + H, self._read_channels()))
                      if rec.wants(k + 1) else None)
            if progress is not None:
                progress(k + 1, n_comm)
        res = rec.result(self.channels, _time.perf_counter() - self.t0, n_comm * m)
        res.values = res.values[:, :, :n_real]
        res.max, res.min = res.max[:, :n_real], res.min[:, :n_real]
        if res.fine is not None:
            res.fine = res.fine[:, :, :n_real]
        return res

    def step(self, t: float, H: float, record=None) -> None:
        """One communication step [t, t + H] of the three units; ``record()``
        (if given) reads the channels at t + H, before a Jacobi master sets
        the new inputs."""
        veh, st, exc = self.u["vehicle"], self.u["structure"], self.u["excitation"]
        exc.do("doStep", t, H)
        _transfer(self.l_exc)
        _transfer(self.l_ground)
        if self.gs:
            st.do("doStep", t, H)
            self.l_q.transfer()
            self._check(t + H)
            veh.do("doStep", t, H)
            self.l_f.transfer()
            if record is not None:
                record()
            return
        # as a generic FMI master (libcosim): every output is read right
        # after the steps, before any new input is set
        st.do("doStep", t, H)
        veh.do("doStep", t, H)
        self.l_q.fetch()
        self.l_f.fetch()
        self._check(t + H)
        if record is not None:
            record()
        self.l_q.deliver()
        self.l_f.deliver()

    def _check(self, t: float) -> None:
        """Wheelset displacements must stay finite and below q_limit m (or rad)."""
        q = self.q_block.val
        if self._q_bound is None:
            # the bound of |q| per value: q_limit for a displacement, inf for
            # a rate (finite is all it must be); |q| < bound fails for nan
            # and inf, so one comparison is the whole check
            self._q_bound = (np.where(self.q_disp, self.q_limit, np.inf), np.empty(len(q)),
                             np.empty(len(q), dtype=bool))
        bound, q_abs, ok = self._q_bound
        np.less(np.abs(q, out=q_abs), bound, out=ok)
        if ok.all():
            return
        bad_mask = ~np.isfinite(q) | (self.q_disp & (np.abs(q) >= self.q_limit))
        bad = int(np.argmax(bad_mask))
        name = self.l_q.names[bad]
        raise CosimDivergence(
            f"the structure unit's {name} = {q[bad]:.3g} at t = {t:.4f} s: the "
            f"co-simulation diverged; reduce cosim.step (now {self.p['cosim']['step']} s) "
            "or use cosim.ordering = \"gauss-seidel\"")


# ------------------------------------------------------------------ initialization
# The one initialization sequence of the three units, after each has its
# set-up values (fmus.protocol.setup_values).  Our master runs it whole
# (CosimRun); the SSP writer (master.ssp.handover_values) runs its first part
# to learn what is handed over, the system FMU's build
# (master.system_fmu.static_motion) its first two to learn the static state.
#
# 1. enter_initialization: the vehicle enters initialization mode and hands
#    its calculated parameters (axle data, suspension Jacobians) to the
#    structure, which enters and hands its own (axle positions) to the
#    excitation, which enters;
# 2. static_state: the excitation exits, its outputs at t = 0 go to the
#    structure and the vehicle, and the static state of vehicle and
#    structure is iterated (static_iteration);
# 3. exit_initialization: the structure exits, the vehicle receives its
#    motion and exits, the structure receives the vehicle's forces.
def enter_initialization(u: dict) -> tuple[dict, dict]:
    """Step 1 on the units ``u`` (kind -> FmuUnit): what was handed over,
    (vehicle -> structure, structure -> excitation) parameters."""
    veh, st, exc = u["vehicle"], u["structure"], u["excitation"]
    veh.do("enterInitializationMode")
    to_structure = _handover(veh, st)
    st.do("enterInitializationMode")
    to_excitation = _handover(st, exc)
    exc.do("enterInitializationMode")
    return to_structure, to_excitation


def static_state(u: dict, excitation_links, motion: Link, forces: Link) -> None:
    """Step 2: ``excitation_links`` (excitation -> structure, -> vehicle; a
    None link has nothing to pass: no excitation, a user's vehicle FMU
    without ground input, or wave passage), then the static iteration."""
    u["excitation"].do("exitInitializationMode")
    for lk in excitation_links:
        _transfer(lk)
    static_iteration(motion, forces)


def exit_initialization(u: dict, motion: Link, forces: Link) -> None:
    """Step 3: out of initialization mode, each unit with its partner's
    latest outputs."""
    u["structure"].do("exitInitializationMode")
    motion.transfer()
    u["vehicle"].do("exitInitializationMode")
    forces.transfer()


def static_iteration(motion: Link, forces: Link) -> None:
    """The coupled static state of vehicle and structure in initialization
    mode: their static outputs (wheelset motion, suspension forces)
    alternated INIT_ITERATIONS times, a fixed point contracting by about
    0.01 per pass."""
    for _ in range(INIT_ITERATIONS):
        motion.transfer()
        forces.transfer()


def _handover(src: FmuUnit, dst: FmuUnit) -> dict:
    """Calculated parameters of src -> parameters of the same name of dst
    (fmus.protocol.handed_over); what was set."""
    names = protocol.handed_over(src.names("calculatedParameter", "Real"),
                                 dst.names("parameter", "Real"))
    values = dict(zip(names, (float(x) for x in src.get_real(names)))) if names else {}
    if values:
        dst.set_values(values)
    return values


__all__ = ["CosimEngine", "CosimRun", "CosimDivergence", "UnitError", "enter_initialization",
           "static_state", "exit_initialization"]
