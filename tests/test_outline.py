"""The master plans a run from models.outline, without building the
structure; the outline must be what the built system says."""
from __future__ import annotations

import json

import numpy as np

from railquake.models.outline import outline
from railquake.models.parameters import resolve
from railquake.models.system import System


def test_outline_matches_the_built_system():
    p = resolve({"train": {"n_trailers": 1, "n_motor_cars": 2, "speed_kmh": 250.0},
                 "bridge": {"n_spans": 3}, "solver": {"structure": "full"}})
    o, system = outline(p), System(p)
    assert o.names == [c.name for c in system.channels]
    assert o.units == [c.unit for c in system.channels]
    assert np.array_equal(o.x0, system.contacts.x0)
    assert o.duration == system.duration
    assert o.speed == system.train.speed


def test_planning_on_a_warm_cache_builds_no_structure(monkeypatch, tmp_path):
    """The resonance record (models.resonances) is computed once, with the
    modal reduction, and kept as JSON; planning the quick scenario (adaptive
    track and seismic grids, PEM and MCM) then reads it and constructs no
    System, no structure and no reduction.  The record holds what
    models.modes.seismic_resonances finds on the built system."""
    from railquake.master.run import make_plan
    from railquake.master.scenario import load
    from railquake.models import modes, reduced, resonances, system, track_bridge
    from railquake.models.excitation import pem_plan

    p = load("scenarios/quick.toml").params
    assert p["pem"]["grid"] == "adaptive" and p["pem"]["seismic_grid"] == "adaptive"
    rec = resonances.record(p)  # computed on a cold cache, read on a warm one
    assert json.loads(resonances.path(p).read_text()) == rec
    built = System(p)
    for c in (0, 1):
        assert [list(r) for r in modes.seismic_resonances(built, c)] == rec["seismic"]["cars"][c]

    def refuse(*_a, **_k):
        raise AssertionError("planning built the structure")

    for cls in (system.StructureSystem, reduced.ReducedStructure):
        monkeypatch.setattr(cls, "__init__", refuse)
    monkeypatch.setattr(track_bridge, "build_structure", refuse)
    monkeypatch.setattr(resonances, "compute", refuse)
    plan = make_plan(p, "all", outline(p), "monolithic")
    assert plan.n_pairs == 4 * p["pem"]["n_irregularity"] + 2 * p["pem"]["n_seismic"]
    # the key: the speed and the excitation grids do not enter, the structure does
    q = {**p, "train": {**p["train"], "speed_kmh": 200.0},
         "pem": {**p["pem"], "n_irregularity": 7}}
    assert resonances.key(q) == resonances.key(p)
    assert pem_plan(q, 200 / 3.6)[0]
    stiff = {**p, "fastener": {**p["fastener"], "kz": 2 * p["fastener"]["kz"]}}
    assert resonances.key(stiff) != resonances.key(p)
    assert resonances.cached(stiff, tmp_path) is None  # a cold cache: nothing, no build


def test_check_never_builds_the_structure(monkeypatch, tmp_path, capsys):
    """`railquake check` on a cold cache says when the grids will be placed."""
    from railquake.master.cli import main
    from railquake.models import resonances

    monkeypatch.setattr(resonances, "CACHE", tmp_path)
    monkeypatch.setattr(resonances, "compute", lambda *_a, **_k: 1 / 0)
    assert main(["check", "scenarios/quick.toml"]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "will be placed when the run starts" in out
