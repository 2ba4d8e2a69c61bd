"""Reconstruction of a unit's inputs inside a communication step.

A co-simulation unit sees its inputs only at communication points, but
integrates over several internal steps.  Each input comes with its rate (and
for the excitations its second derivative), so it can be rebuilt at any
instant of the step:

* ``at_end = False`` (standard FMI semantics, any master): the values belong
  to the start of the step and are extrapolated by a Taylor expansion;
* ``at_end = True`` (our Gauss-Seidel master hands over values already
  valid at the end of the step): the previous and the new values are joined
  by Hermite interpolation, quintic when both ends have an acceleration
  (value, rate and acceleration matched at both ends), else cubic.  At a
  communication step of a few internal steps the wheelset motion carries
  the 133 Hz fastener passing: over 2 ms the cubic misses it by about 2 %,
  the quintic by 0.03 % (tests/test_signals.py).
"""
from __future__ import annotations

import numpy as np


_END = 1e-9  # |s| or |s - 1| below this: an end of the step (internal steps land there)


class Signal:
    def __init__(self, at_end: bool = False):
        self.at_end = at_end
        self.prev = None  # (t, value, rate)
        self.cur = None  # (t, value, rate, accel)

    def start(self, t: float, value, rate, accel=None) -> None:
        """The values known at initialization (instant t)."""
        a = None if accel is None else np.array(accel, float)
        self.cur = (t, np.array(value, float), np.array(rate, float), a)
        self.prev = self.cur

    def update(self, t_start: float, value, rate, accel=None, h: float = 0.0) -> None:
        """New inputs before a step [t_start, t_start + h]."""
        value, rate = np.array(value, float), np.array(rate, float)
        accel = None if accel is None else np.array(accel, float)
        if self.at_end:
            self.prev = self.cur
            self.cur = (t_start + h, value, rate, accel)
        else:
            self.cur = (t_start, value, rate, accel)

    def span(self, t0: float, v0, r0, t1: float, v1, r1) -> None:
        """Both ends of the coming step given (a Signal built with at_end =
        True): cubic Hermite interpolation between them."""
        self.prev = (t0, np.array(v0, float), np.array(r0, float), None)
        self.cur = (t1, np.array(v1, float), np.array(r1, float), None)

    def at(self, t: float):
        """Value and rate at instant t of the current step."""
        if self.at_end:
            t0, v0, r0, a0 = self.prev
            t1, v1, r1, a1 = self.cur
            h = t1 - t0
            if h <= 0:
                return v1, r1
            s = (t - t0) / h
            if abs(s) < _END or abs(s - 1) < _END:  # an end: the values themselves
                return (v0.copy(), r0.copy()) if s < 0.5 else (v1.copy(), r1.copy())
            if a0 is not None and a1 is not None:
                return _quintic(s, h, v0, r0, a0, v1, r1, a1)
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            d00, d10 = (6 * s**2 - 6 * s) / h, 3 * s**2 - 4 * s + 1
            d01, d11 = (-6 * s**2 + 6 * s) / h, 3 * s**2 - 2 * s
            return (h00 * v0 + h10 * h * r0 + h01 * v1 + h11 * h * r1,
                    d00 * v0 + d10 * r0 + d01 * v1 + d11 * r1)
        t0, v0, r0, a0 = self.cur
        d = t - t0
        if a0 is None:
            return v0 + d * r0, r0
        return v0 + d * r0 + 0.5 * d * d * a0, r0 + d * a0

    def instant(self, t: float):
        """The end of the step t lands on (the tuple its values come from) if
        ``at`` returns values given there, else None.  The tuples are never
        changed in place, so one that is still this signal's gives the same
        values as when it was seen: a caller may reuse what it made from them
        (the vehicle unit's load at a step's end, the next step's start)."""
        if not self.at_end or self.prev is None:
            return None
        t0, t1 = self.prev[0], self.cur[0]
        h = t1 - t0
        if h <= 0:
            return None
        s = (t - t0) / h
        if abs(s) < _END or abs(s - 1) < _END:
            return self.prev if s < 0.5 else self.cur
        return None

    def accel_at(self, t: float):
        """Second derivative (held over the step, or from the Hermite
        polynomial: at the ends of a quintic the accelerations given)."""
        if self.at_end:
            t0, v0, r0, a0 = self.prev
            t1, v1, r1, a1 = self.cur
            h = t1 - t0
            if h <= 0:
                return a1 if a1 is not None else 0 * v1
            s = (t - t0) / h
            if a0 is not None and a1 is not None:
                if abs(s) < _END or abs(s - 1) < _END:
                    return a0.copy() if s < 0.5 else a1.copy()
                return _quintic_accel(s, h, v0, r0, a0, v1, r1, a1)
            return ((12 * s - 6) * (v0 - v1) / h**2 + (6 * s - 4) * r0 / h
                    + (6 * s - 2) * r1 / h)
        a0 = self.cur[3]
        return a0 if a0 is not None else 0 * self.cur[1]

    def state(self):
        return (self.prev, self.cur)

    def restore(self, st) -> None:
        self.prev, self.cur = st


def _quintic(s: float, h: float, v0, r0, a0, v1, r1, a1):
    """Value and rate at s = (t - t0) / h of the quintic Hermite polynomial
    through value, rate and acceleration at both ends."""
    s2, s3, s4, s5 = s * s, s**3, s**4, s**5
    w = (1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5,
         0.5 * (s2 - 3 * s3 + 3 * s4 - s5), 10 * s3 - 15 * s4 + 6 * s5,
         -4 * s3 + 7 * s4 - 3 * s5, 0.5 * (s3 - 2 * s4 + s5))
    d = (-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4,
         0.5 * (2 * s - 9 * s2 + 12 * s3 - 5 * s4), 30 * s2 - 60 * s3 + 30 * s4,
         -12 * s2 + 28 * s3 - 15 * s4, 0.5 * (3 * s2 - 8 * s3 + 5 * s4))
    terms = (v0, h * r0, h * h * a0, v1, h * r1, h * h * a1)
    return (sum(c * x for c, x in zip(w, terms)),
            sum(c * x for c, x in zip(d, terms)) / h)


def _quintic_accel(s: float, h: float, v0, r0, a0, v1, r1, a1):
    """Second derivative of the polynomial of _quintic."""
    s2, s3 = s * s, s**3
    w = (-60 * s + 180 * s2 - 120 * s3, -36 * s + 96 * s2 - 60 * s3,
         1 - 9 * s + 18 * s2 - 10 * s3, 60 * s - 180 * s2 + 120 * s3,
         -24 * s + 84 * s2 - 60 * s3, 3 * s - 12 * s2 + 10 * s3)
    terms = (v0, h * r0, h * h * a0, v1, h * r1, h * h * a1)
    return sum(c * x for c, x in zip(w, terms)) / (h * h)


def taylor(value, rate, accel, h: float):
    """Value and rate h seconds ahead by a second-order Taylor step."""
    return value + h * rate + 0.5 * h * h * accel, rate + h * accel


HERMITE = 384.0  # cubic Hermite: |f - p| <= h^4 max|f''''| / 384


def hermite_error(k_max: float, step: float) -> float:
    """Bound of the cubic Hermite interpolation error relative to a
    harmonic's amplitude at the highest wavenumber or frequency k_max
    (rad per unit of ``step``), on a grid of that step."""
    return (k_max * step) ** 4 / HERMITE


def hermite_step(k_max: float, error: float) -> float:
    """The largest grid step whose hermite_error at k_max is ``error``."""
    return (HERMITE * error) ** 0.25 / k_max
