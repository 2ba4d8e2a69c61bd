"""The reconstruction of a unit's inputs inside a communication step
(models.signals) against closed forms."""
import numpy as np
import pytest

from railquake.models.signals import Signal


def _poly(c):
    """(value, rate, accel) of sum c_i t^i as functions of t."""
    p = np.polynomial.Polynomial(c)
    return lambda t: (p(t), p.deriv(1)(t), p.deriv(2)(t))


def _interpolated(f, h, accel=True):
    sig = Signal(at_end=True)
    v0, r0, a0 = f(0.0)
    v1, r1, a1 = f(h)
    sig.start(0.0, v0, r0, a0 if accel else None)
    sig.update(0.0, v1, r1, a1 if accel else None, h=h)
    return sig


def test_the_interpolation_reproduces_a_quintic_polynomial():
    """Value, rate and acceleration at both ends fix a quintic: the
    interpolation is that polynomial inside the step (to round-off)."""
    h = 4e-3
    f = _poly([0.3, -2.0, 50.0, 4e3, -2e6, 3e8])
    sig = _interpolated(f, h)
    for t in np.linspace(0.0, h, 9):
        v, r = sig.at(t)
        want = f(t)
        assert v == pytest.approx(want[0], rel=1e-12, abs=1e-14)
        assert r == pytest.approx(want[1], rel=1e-10, abs=1e-12)
        assert sig.accel_at(t) == pytest.approx(want[2], rel=1e-8, abs=1e-8)


def test_the_fastener_passing_over_a_two_millisecond_step():
    """The 133 Hz of the fastener passing (300 km/h over 0.63 m) over a 2 ms
    step: the quintic stays within 0.05 % of the amplitude, the cubic
    (no accelerations given) is off by more than 1 %, as its error term
    (w h)^4 / 384 says."""
    w, h = 2 * np.pi * 133.0, 2e-3
    f = lambda t: (np.sin(w * t + 0.3), w * np.cos(w * t + 0.3), -w * w * np.sin(w * t + 0.3))
    ts = np.linspace(0.0, h, 41)
    err = lambda sig: max(abs(sig.at(t)[0] - f(t)[0]) for t in ts)
    assert err(_interpolated(f, h)) < 5e-4
    assert err(_interpolated(f, h, accel=False)) > 1e-2


def test_the_ends_are_the_values_given():
    f = _poly([1.0, 2.0, 3.0])
    sig = _interpolated(lambda t: tuple(np.array([x, -x]) for x in f(t)), 1e-3)
    for t in (0.0, 1e-3):
        v, r = sig.at(t)
        assert np.allclose(v, [f(t)[0], -f(t)[0]], rtol=0, atol=1e-15)
        assert np.allclose(sig.accel_at(t), [f(t)[2], -f(t)[2]], rtol=0, atol=1e-9)
