"""FMI 2.0 co-simulation unit: the excitations at every axle for N lanes.

Per lane a mode: 0 zero (mean-value run), 1 pseudo-excitation (PEM: source,
frequency index and real or imaginary part), 2 sample (MCM: sample number,
reproducible from the seed).  Outputs: the four track irregularities at
every axle with their first and second time derivatives, and the lateral and
vertical ground accelerations with their rates (models.excitation): one per
lane under uniform ground motion (``ground.acc_y``), one per support and lane
with wave passage (``ground[k].acc_y``, k = 0 the first abutment .. n_spans
the last, each delayed by its arrival time; seismic.apparent_velocity
finite, docs/assumptions.md A26).
"""
from __future__ import annotations

import numpy as np

from railquake.fmus import interface as nm
from railquake.fmus.base import C, V, VectorSlave, block_view
from railquake.fmus.common import scenario_params
from railquake.models import excitation as ex
from railquake.models import seismic
from railquake.models.outline import outline
from railquake.models.train import build_train


class ExcitationGenerator(VectorSlave):
    description = "railquake track irregularities and ground motion"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.config
        p0 = scenario_params(cfg.get("scenario", ""), {})
        train = build_train(p0)
        self.n_axles = train.n_axles
        self.parameters("excitation", p0, cfg.get("scenario", ""))
        x0 = outline(p0, train).x0
        self.i_x0 = np.array([self.real(nm.axle_data(k + 1, "x0"), C.parameter, V.fixed,
                                        unit="m", start=float(x0[k]),
                                        description="axle position along the track at t = 0")
                              for k in range(self.n_axles)])
        n = self.n_axles
        self.i_r = {(s, o): self.lane_block([nm.irregularity(k + 1, s, o) for k in range(n)],
                                            causality=C.output, unit=nm.rate_unit("m", o))
                    for s in ex.TRACK for o in range(3)}
        # (lanes,) under uniform ground motion, (supports, lanes) with wave
        # passage: the shape of the generators' Values.ag[g]
        self.supports = supports = seismic.n_supports(p0)
        self.i_g = {(g, o): self.lane_block(nm.ground_names(g, o, supports),
                                            causality=C.output, unit=nm.rate_unit("m/s2", o))
                    for g in ex.GROUND for o in range(2)}
        if supports is None:
            self.i_g = {key: idx[0] for key, idx in self.i_g.items()}
        outs = np.concatenate([np.ravel(b) for b in (*self.i_r.values(), *self.i_g.values())])
        self.output_group(outs, self.update_outputs)
        self.finish_declarations()
        self.gen = None
        self.t = 0.0

    def build(self):
        p = self.scenario_params()
        if seismic.n_supports(p) != self.supports:
            raise ValueError("seismic.apparent_velocity or bridge.n_spans differ from the "
                             "scenario this unit was built with (its ground outputs): "
                             "rebuild it")
        self.speed = p["train"]["speed_kmh"] / 3.6
        self.x0 = self._r[self.i_x0].copy()
        lane = {k: self.lane_parameter(k) for k in ex.LANE_KEYS}
        self.gen = ex.lane_excitation(p, self.speed, lane)
        # the outputs as Values over views of the value array (each block's
        # references are contiguous, lane_block): the lanes' excitation is
        # written there directly; made here, per instance (the declarations
        # are shared)
        r = self._r
        track = [{s: block_view(r, self.i_r[(s, o)]) for s in ex.TRACK} for o in range(3)]
        ground = [{g: block_view(r, self.i_g[(g, o)]) for g in ex.GROUND} for o in range(2)]
        self.out = ex.Values(*track, *ground)
        self.t = 0.0

    def update_outputs(self):
        self.gen(self.t, self.x0 + self.speed * self.t, self.speed, out=self.out)

    def advance(self, t, h):
        self.t = t + h

    def extra_state(self):
        return self.t

    def restore_extra_state(self, extra):
        self.t = extra if extra is not None else 0.0

