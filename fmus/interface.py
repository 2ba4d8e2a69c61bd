"""Variable names of the three units (one place, used by the units and by the
master's connection table).

Structured names, axles numbered 1..n from the rear of the train:

    wheelset[k].z / .roll / .y / .yaw            motion (m, rad) + _rate, _accel
    wheelset[k].z_ahead, .z_rate_ahead, ...      motion predicted one step ahead
    wheelset[k].Fz / .Mx / .Fy / .Mz             primary suspension forces (N, N m) + _rate
    axle[k].vertical / .alignment / .cross_level / .gauge
                                                 irregularity at the axle (m) + _rate, _accel
    ground.acc_y / ground.acc_z                  ground acceleration (m/s2) + _rate
    ground[k].acc_y / ground[k].acc_z            the same at support k = 0 .. n_spans
                                                 (wave passage; 0: the first abutment)
    axle[k].offset, .unsprung_mass, ...          axle data the vehicle publishes
    wheelset[k].dF_dq[i,j], .dF_dqdot[i,j]       its suspension Jacobians (i, j = 1..4)

With lanes > 1 every lane-dependent variable carries the lane as a last index,
``wheelset[3].Fz[2]``; a unit built with one lane has plain names.
An output of one unit and an input of another with the same name are
connected; a calculated parameter and a parameter with the same name are
handed over at initialization.
"""
from __future__ import annotations

MOTION = ("z", "roll", "y", "yaw")
MOTION_UNITS = ("m", "rad", "m", "rad")
FORCES = ("Fz", "Mx", "Fy", "Mz")
FORCE_UNITS = ("N", "N.m", "N", "N.m")
IRREGULARITY = ("vertical", "alignment", "cross_level", "gauge")
GROUND = {"seismic_y": "acc_y", "seismic_z": "acc_z"}  # model source -> name
# what the vehicle publishes per axle and the structure carries
AXLE_DATA = (("offset", "m", "axle position ahead of the rear axle of the train"),
             ("unsprung_mass", "kg", "wheelset mass"),
             ("roll_inertia", "kg.m2", "wheelset roll inertia"),
             ("yaw_inertia", "kg.m2", "wheelset yaw inertia"),
             ("half_contact", "m", "half distance between the wheel-rail contacts (b0)"),
             ("wheel_load", "N", "static load of each wheel"),
             ("axle_load", "kg", "axle load as a mass"),
             ("creep_f11", "N", "Kalker longitudinal creep coefficient per wheel"),
             ("creep_f22", "N", "Kalker lateral creep coefficient per wheel"))


def rate_unit(unit: str, order: int) -> str:
    """Unit of the order-th time derivative: m -> m/s -> m/s2, m/s2 -> m/s3."""
    if order == 0:
        return unit
    num, _, den = unit.partition("/")
    power = order
    if den.startswith("s") and den[1:].isdigit() or den == "s":
        power += int(den[1:] or 1)
        den = ""
    s = "s" if power == 1 else f"s{power}"
    return f"{num}/{den + '.' if den else ''}{s}"


def lane(name: str, l: int, lanes: int) -> str:
    return name if lanes == 1 else f"{name}[{l}]"


def split_lane(name: str, lanes: int) -> tuple:
    """(the name without its lane index, the lane index): the index None
    for a name that is not per lane (``lane``'s inverse)."""
    if lanes == 1 or not name.endswith("]"):
        return name, (0 if lanes == 1 else None)
    base, _, index = name.rpartition("[")
    return base, int(index[:-1])


def base_name(name: str, lanes: int) -> str:
    """The name without its lane index."""
    return split_lane(name, lanes)[0]


def lane_of(name: str, lanes: int) -> int | None:
    """The lane index of a lane-dependent name (None: not per lane)."""
    return split_lane(name, lanes)[1]


def source_of(base: str) -> str | None:
    """The excitation source (models' source name) an irregularity or
    ground variable carries, from its name without the lane index; None for
    any other variable."""
    if base.startswith("axle[") and "." in base:
        quantity = base.split(".", 1)[1]
        return next((s for s in IRREGULARITY
                     if quantity in (s, f"{s}_rate", f"{s}_accel")), None)
    if base.startswith(("ground.", "ground[")) and "." in base:
        quantity = base.split(".", 1)[1].removesuffix("_rate")
        return next((src for src, n in GROUND.items() if n == quantity), None)
    return None


def motion(k: int, q: str, order: int = 0) -> str:
    suffix = ("", "_rate", "_accel")[order]
    return f"wheelset[{k}].{q}{suffix}"


def motion_ahead(k: int, q: str, order: int = 0) -> str:
    """The structure's prediction of the motion at the end of the coming
    communication step (for a Jacobi master; docs/ssp.md)."""
    return f"wheelset[{k}].{q}{'_rate' if order else ''}_ahead"


def force(k: int, f: str, order: int = 0) -> str:
    return f"wheelset[{k}].{f}{'_rate' if order else ''}"


def irregularity(k: int, s: str, order: int = 0) -> str:
    return f"axle[{k}].{s}{('', '_rate', '_accel')[order]}"


def ground(source: str, order: int = 0, support: int | None = None) -> str:
    """Ground acceleration of a seismic source (models' seismic_y/_z), at
    support ``support`` (0 .. n_spans, wave passage) or everywhere (None)."""
    where = "ground" if support is None else f"ground[{support}]"
    return f"{where}.{GROUND[source]}{'_rate' if order else ''}"


def ground_names(source: str, order: int, supports: int | None) -> list:
    """The ground variables of a source: one (uniform ground motion,
    ``supports`` None) or one per support (wave passage)."""
    if supports is None:
        return [ground(source, order)]
    return [ground(source, order, k) for k in range(supports)]


def jacobian(k: int, i: int, j: int, rate: bool) -> str:
    """d(force i)/d(motion j) (or its rate) of wheelset k, i, j = 1..4."""
    return f"wheelset[{k}].dF_dq{'dot' if rate else ''}[{i},{j}]"


def jacobian_unit(i: int, j: int, rate: bool) -> str:
    f, q = FORCE_UNITS[i - 1], MOTION_UNITS[j - 1]
    num = f + (".s" if rate else "")
    if q == "m" and f == "N.m":  # N.m/m = N
        return "N.s" if rate else "N"
    return f"{num}/{q}"


def axle_data(k: int, key: str) -> str:
    return f"axle[{k}].{key}"
