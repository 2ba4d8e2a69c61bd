"""The ground motion as the solvers see it with wave passage (multi-support
excitation, seismic.apparent_velocity finite, docs/assumptions.md A26).

The structure moves in coordinates relative to its quasi-static motion
``sum_k r_k u_g,k`` (models.track_bridge.quasi_static_influence); its loads
are ``-M r_k a_g,k`` per support k and direction, with the ground
accelerations of the lanes given per support (Values.ag[s]: (n_supports,
lanes), models.excitation).  What rides on the track (the train's bodies,
the wheelsets' moving masses) is shaken by the quasi-static acceleration of
the track where it is, taken here as the linear interpolation between the
supports' accelerations along x (constant beyond the end supports: the
approaches move with the abutments).  Under uniform motion none of this is
used: the solvers keep their one ground acceleration per lane.
"""
from __future__ import annotations

import numpy as np


class SupportMotion:
    """Interpolation of the supports' ground accelerations along the track."""

    def __init__(self, supports_x):
        self.x = np.asarray(supports_x, float)
        self.n = len(self.x)

    def weights(self, x) -> np.ndarray:
        """(len(x), n_supports): linear hat functions of the supports at x,
        constant beyond the first and last support."""
        x = np.asarray(x, float)
        return np.stack([np.interp(x, self.x, e) for e in np.eye(self.n)], axis=1)

    def stacked(self, values) -> np.ndarray:
        """(2 n_supports, lanes): lateral accelerations of the supports, then
        vertical (the column order of the structure's seismic load); a
        uniform value (one per lane) moves every support alike."""
        rows = []
        for s in ("seismic_y", "seismic_z"):
            a = np.asarray(values.ag[s], float)
            rows.append(np.broadcast_to(a, (self.n, a.shape[-1])) if a.ndim == 1 else a)
        return np.vstack(rows)

    def at(self, x, values) -> np.ndarray:
        """(2, len(x), lanes): lateral and vertical quasi-static acceleration
        of the track at positions x."""
        W = self.weights(x)
        ag = self.stacked(values)
        return np.stack([W @ ag[:self.n], W @ ag[self.n:]])


def motion(p: dict, layout) -> SupportMotion | None:
    """The support motion of a scenario's structure (None: uniform)."""
    if np.isfinite(p["seismic"]["apparent_velocity"]):
        return SupportMotion(layout.supports)
    return None
