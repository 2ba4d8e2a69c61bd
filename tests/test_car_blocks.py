"""The vehicle's products car by car (models.car_blocks): the cars found in
a train's matrices, the products against the dense ones, and the forces
and their predicted rates against the forces' formula and the trial step."""
from __future__ import annotations

import numpy as np
import pytest

from railquake.master.scenario import from_dict
from railquake.models import variants, vehicle
from railquake.models.car_blocks import CarBlocks, car_ranges
from railquake.models.cosim_sides import VehicleSide
from railquake.models.integrators import scheme as make_scheme
from railquake.models.system import System

KINDS = {"C": "xx", "K": "xx", "Bu": "xq", "Bv": "xq", "Dx": "qx", "Dv": "qx", "Eu": "qq",
         "Ev": "qq"}


@pytest.fixture(scope="module")
def train3():
    """Three cars (two motor cars and a trailer): their sprung port."""
    p = from_dict({"train": {"n_trailers": 1, "n_motor_cars": 2},
                   "bridge": {"n_spans": 2}}).params
    train = System(p).train
    port = vehicle.stack_ports([variants.sprung_port(train.variant, c,
                                                     p["wheel_rail"]["wheel_radius"])
                                for c in train.car_params])
    return p, port


def _ranges(port):
    return car_ranges({"x": port.n, "q": port.Bu.shape[1]},
                      [(k[0], k[1], getattr(port, name)) for name, k in KINDS.items()])


def test_every_car_is_found_though_its_vertical_and_lateral_rows_interleave(train3):
    """A car's vertical and lateral motions are two sets of rows that are
    not coupled and interleave: the car is both, 15 states and 4 wheelsets
    (16 motion rows) each."""
    _, port = train3
    cars = _ranges(port)
    assert cars["x"] == [slice(15 * i, 15 * (i + 1)) for i in range(3)]
    assert cars["q"] == [slice(16 * i, 16 * (i + 1)) for i in range(3)]


def test_the_products_by_car_are_the_dense_products(train3):
    _, port = train3
    cars = _ranges(port)
    rng = np.random.default_rng(1)
    for name, k in KINDS.items():
        a = np.asarray(getattr(port, name), float)
        blocks = CarBlocks(a, cars[k[0]], cars[k[1]])
        x = rng.standard_normal((a.shape[1], 7))
        ref = a @ x
        assert np.abs(blocks @ x - ref).max() <= 1e-13 * np.abs(ref).max(), name
        v = x[:, 0]
        assert np.abs(blocks @ v - a @ v).max() <= 1e-13 * np.abs(a @ v).max(), name


def test_a_matrix_that_couples_two_cars_is_refused(train3):
    _, port = train3
    cars = _ranges(port)
    a = np.array(port.C, float)
    a[0, 20] = 1.0  # car 1's first state on car 2's
    with pytest.raises(ValueError, match="coupling two cars"):
        CarBlocks(a, cars["x"], cars["x"])
    # the coupled train is one car: its rows in runs no longer
    coupled = {**{n: getattr(port, n) for n in KINDS}, "C": a}
    got = car_ranges({"x": port.n, "q": port.Bu.shape[1]},
                     [(k[0], k[1], coupled[name]) for name, k in KINDS.items()])
    assert len(got["x"]) == 2 and got["x"][0] == slice(0, 30)


def test_rows_of_a_car_out_of_order_give_no_cars():
    """The q rows of two cars in the order opposite to their states': no
    run of cars alike in both kinds."""
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = a[2, 0] = a[3, 1] = 1.0  # x 0-1 with q 2-3, x 2-3 with q 0-1
    eye = np.eye(4)
    eye[0, 1] = eye[2, 3] = 1.0
    assert car_ranges({"x": 4, "q": 4}, [("x", "x", eye), ("x", "q", a)]) is None


@pytest.mark.parametrize("variant", ["ice3_23dof", "ice3_5dof"])
@pytest.mark.parametrize("shaken", [False, True])
def test_forces_and_rates_are_the_formula_and_the_trial_step(train3, shaken, variant):
    """Both outputs of one pass: the forces Dx x + Dv x' + Eu q + Ev q'
    with the port's own matrices, the rates the trial step itself (the
    full and the condensed vehicle)."""
    p, port = train3
    if variant != "ice3_23dof":
        train = System(p).train
        port = vehicle.stack_ports([variants.sprung_port(variant, c,
                                                         p["wheel_rail"]["wheel_radius"])
                                    for c in train.car_params])
    ground = vehicle.ground_force(port) if shaken else None
    side = VehicleSide(port, make_scheme(p), 5, ground)
    rng = np.random.default_rng(2)
    side.x, side.v, side.a = (rng.standard_normal((port.n, 5)) for _ in range(3))
    q, qd, qdd = (rng.standard_normal((port.Bu.shape[1], 5)) for _ in range(3))
    ag = (rng.standard_normal((2, 5)), rng.standard_normal((2, 5))) if shaken else None
    h = 2 * p["solver"]["dt"]
    f, fr = side.forces_and_rates(q, qd, qdd, h, ag)
    f_ref = port.Dx @ side.x + port.Dv @ side.v + port.Eu @ q + port.Ev @ qd
    fr_ref = side._trial_rates(q, qd, qdd, h, ag)
    assert np.abs(f - f_ref).max() <= 1e-12 * np.abs(f_ref).max()
    assert np.abs(fr - fr_ref).max() <= 1e-9 * np.abs(fr_ref).max()
