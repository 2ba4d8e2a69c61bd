"""Step-by-step integration in acceleration form for time-varying systems.

Both schemes solve, once per step, ``(M + c1 C + c2 K) a* = f* - C v~ - K u~``
with the matrices evaluated at the instant ``t + tau``; every caller (the
monolithic solver and each FMU) shares this code, so the co-simulation and
the reference integrate identically.

* Newmark, average acceleration (beta = 1/4, gamma = 1/2): tau = dt,
  f* = f(t + dt).  Unconditionally stable, second order, no numerical damping.
* Wilson-theta (linear acceleration over tau = theta dt, theta = 1.4 by
  default): f* = f(t) + theta (f(t + dt) - f(t)); the end-of-step state is
  interpolated back to t + dt.  Unconditionally stable for theta >= 1.37,
  with some numerical damping of the highest modes.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Scheme:
    name: str
    dt: float
    theta: float = 1.0

    @property
    def tau(self) -> float:
        """Offset of the instant at which the system is solved."""
        return self.theta * self.dt if self.name == "wilson" else self.dt

    @property
    def c1(self) -> float:
        return self.tau / 2.0 if self.name == "wilson" else 0.5 * self.dt

    @property
    def c2(self) -> float:
        return self.tau**2 / 6.0 if self.name == "wilson" else 0.25 * self.dt**2

    @property
    def takes_start_load(self) -> bool:
        """Whether the step's load depends on the load at its start (Wilson's
        f* does; Newmark's is the end load alone)."""
        return self.name == "wilson"

    def load(self, f0, f1):
        """Effective load f* from the loads at t and t + dt."""
        if self.name == "wilson":
            return f0 + self.theta * (f1 - f0)
        return f1

    def predict(self, u, v, a):
        """u~, v~ at t + tau (the parts not depending on a*)."""
        if self.name == "wilson":
            tau = self.tau
            return u + tau * v + tau**2 / 3.0 * a, v + tau / 2.0 * a
        dt = self.dt
        return u + dt * v + 0.25 * dt**2 * a, v + 0.5 * dt * a

    def correct(self, u, v, a, a_star):
        """State at t + dt from the state at t and the solved a*."""
        dt = self.dt
        if self.name == "wilson":
            a1 = a + (a_star - a) / self.theta
            v1 = v + dt / 2.0 * (a + a1)
            u1 = u + dt * v + dt**2 / 6.0 * (2.0 * a + a1)
            return u1, v1, a1
        return u + dt * v + 0.25 * dt**2 * (a + a_star), v + 0.5 * dt * (a + a_star), a_star


def scheme(p: dict, dt: float | None = None) -> Scheme:
    s = p["solver"]
    return Scheme(s["integrator"], s["dt"] if dt is None else dt, s["theta"])


def substeps(h: float, dt: float) -> int:
    """Internal steps of dt in a communication step h (the step rule of the
    units): h must be a whole multiple of dt."""
    m = int(round(h / dt))
    if m < 1 or abs(m * dt - h) > 1e-9 * max(h, 1e-12):
        raise ValueError(f"communication step {h} s is not a multiple of dt = {dt} s")
    return m
