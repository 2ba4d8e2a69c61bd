"""The resonances a run's planning needs, in one record computed once per
structure and train with the modal reduction and kept in the cache as a
small JSON file (read without pickle; no module state):

* ``seismic``: models.modes.seismic_resonances (f Hz, zeta) per ground
  direction (0 lateral, 1 vertical), with the cars' modes (``cars``) and
  without (``structure``): the adaptive seismic grid (A25) and the seismic
  validity check (models.validity).
* ``cars``: per car type, every mode of its carbody and bogies on rigid
  track, (f Hz, zeta) with the damping ratio from the modal damping
  phi^T C phi / (2 w) (the suspension's C is not proportional).
* ``wheel_on_track``: (f Hz, zeta) of the wheelset's vertical resonance on
  the track (the band near 40-50 Hz where the wheel-rail forces and the
  bogies respond to short waves): the peak of the in-phase vertical
  response of one wheelset, (I - w^2 G(w) Mc)^-1 with G the structure's
  receptance at the wheelset's two contacts (modes plus residual shapes,
  the solvers' model) and Mc the contact-level wheelset inertia, the
  train over the middle of the bridge; zeta from the half-power width.

The irregularity grid (A19, models.excitation.grids) maps these to
wavenumbers by the speed.  The key is a hash of every parameter the record
depends on (the structure, the train's cars and layout, the modal
reduction's settings, the ground spectrum's shape and band, RECORD); the
speed, the excitation grids, the irregularity spectrum, the run and the
time step do not enter.  A scenario planned on a warm cache builds no
structure; on a cold cache the first planning builds it once (the modal
reduction comes from its own cache).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cache_dir import CACHE
from .channels import bridge_points, point_matrix
from .modes import car_rigid_track_modes, seismic_resonances
from .moving_contacts import start_positions, wheelset_inertia
from .parameters import GROUND_SOURCES, TRACK_SOURCES
from .reduced import ReducedStructure
from .track_bridge import build_structure
from .train import Train, build_train

RECORD = 1  # format and method of the record; part of its key
IGNORED = ("pem", "mcm", "run", "cosim", "safety", "irregularity")  # sections that do not enter
SOLVER_IGNORED = ("structure", "dt", "integrator", "theta")  # always the modal reduction
WHEEL_BAND_HZ = (10.0, 200.0)  # where the wheel-on-track peak is looked for
WHEEL_POINTS = 240  # log-spaced frequencies of that search


def key(p: dict) -> str:
    """Hash of what the record depends on."""
    ident = {k: v for k, v in p.items() if k not in IGNORED}
    ident["solver"] = {k: v for k, v in p["solver"].items() if k not in SOLVER_IGNORED}
    ident["train"] = {k: v for k, v in p["train"].items() if k != "speed_kmh"}
    ident["record"] = RECORD
    text = json.dumps(ident, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def path(p: dict, cache: Path | None = None) -> Path:
    return Path(cache or CACHE) / f"resonances-{key(p)}.json"


def cached(p: dict, cache: Path | None = None) -> dict | None:
    """The record if it is in the cache (None on a cold cache or a file
    that is not a record of this key)."""
    f = path(p, cache)
    try:
        rec = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("key") == key(p) else None


def record(p: dict, cache: Path | None = None, log=None) -> dict:
    """The record of p: from the cache, or computed once and stored there."""
    rec = cached(p, cache)
    if rec is None:
        rec = compute(p, log)
        f = path(p, cache)
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(rec, indent=1))
        os.replace(tmp, f)  # concurrent planners write the same content
    return rec


@dataclass
class _Model:
    """What models.modes.seismic_resonances reads of a system."""

    p: dict
    train: Train
    full: object
    structure: ReducedStructure


def compute(p: dict, log=None) -> dict:
    """Build the structure and its modal reduction (from the reduction's
    cache when it is there) and compute the record."""
    train = build_train(p)
    axles = train.axles()
    full = build_structure(p, axles.span)
    full.observation = point_matrix(bridge_points(full, p), full.n_dof)
    s = p["solver"]
    red = ReducedStructure(full, full.observation, axles.n_contacts, s["modal_cutoff"],
                           s["residual_band"], CACHE, log, s["residual_order"])
    model = _Model({**p, "solver": {**s, "structure": "modal"}}, train, full, red)
    seismic = {name: [[list(r) for r in seismic_resonances(model, c, cars=cars)]
                      for c in (0, 1)]
               for name, cars in (("cars", True), ("structure", False))}
    r0 = p["wheel_rail"]["wheel_radius"]
    cars = {t: car_modes(p[t], r0) for t in dict.fromkeys(train.car_types)}
    return {"key": key(p), "record": RECORD, "seismic": seismic, "cars": cars,
            "wheel_on_track": wheel_on_track(red, train, p)}


def car_modes(c: dict, r0: float) -> list:
    """[f Hz, zeta] of every mode of a car's carbody and bogies on rigid
    track (wheelsets held), lowest first."""
    w, zeta, _, _ = car_rigid_track_modes(c, r0)
    return [[float(f), float(z)] for f, z in zip(w / (2 * np.pi), zeta)]


def wheel_on_track(red: ReducedStructure, train: Train, p: dict) -> list:
    """[f Hz, zeta] of the first wheelset's in-phase vertical resonance on
    the track, the train's middle over the middle of the bridge."""
    axles = train.axles()
    lay = red.layout
    x0 = start_positions(lay, axles, p["train"]["front_gap"])
    x = x0 + 0.5 * (lay.bridge_start + lay.bridge_end) - 0.5 * (x0[0] + x0[-1])
    M, C, K = red.matrices(x)
    Hz = np.asarray(red.contact_ops(x).Hz)[:2]  # the first wheelset's two contacts
    Mc = wheelset_inertia(axles).toarray()[:2, :2]
    f = np.geomspace(*WHEEL_BAND_HZ, WHEEL_POINTS)
    one = np.ones(2)
    amp = np.empty(len(f))
    for i, w in enumerate(2 * np.pi * f):
        G = Hz @ np.linalg.solve(K - w * w * M + 1j * w * C, Hz.T)
        amp[i] = abs(one @ np.linalg.solve(np.eye(2) - w * w * G @ Mc, one)) / 2
    k = int(np.argmax(amp))
    half = amp >= amp[k] / np.sqrt(2)
    lo, hi = k, k
    while lo > 0 and half[lo - 1]:
        lo -= 1
    while hi < len(f) - 1 and half[hi + 1]:
        hi += 1
    zeta = (f[hi] - f[lo]) / (2 * f[k]) if hi > lo else 0.5
    return [float(f[k]), float(min(max(zeta, 1e-3), 0.5))]


# ------------------------------------------------------------------ readers
def needed(p: dict) -> bool:
    """Whether planning p reads the record: an adaptive grid of an enabled
    independent source."""
    pem = p["pem"]
    if pem["combine"] != "independent":
        return False
    src = set(pem["sources"])
    return ((pem["grid"] == "adaptive" and p["irregularity"]["enabled"]
             and bool(src & set(TRACK_SOURCES)))
            or (pem["seismic_grid"] == "adaptive" and p["seismic"]["enabled"]
                and bool(src & set(GROUND_SOURCES))))


def seismic(p: dict, component: int, cars: bool = True) -> list:
    """(f Hz, zeta) the ground motion in direction ``component`` excites."""
    rec = record(p)
    return [tuple(r) for r in rec["seismic"]["cars" if cars else "structure"][component]]


def structure(p: dict, rec: dict | None = None) -> list:
    """(f Hz, zeta) of the structure modes lateral or vertical ground motion
    excites (the bridge's global modes), both directions."""
    rec = rec or record(p)
    return sorted({tuple(r) for c in (0, 1) for r in rec["seismic"]["structure"][c]})
