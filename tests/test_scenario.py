"""Scenario files: every input error is a ScenarioError whose one-line
message names the key; the CLI turns it into exit code 2 and one line on
stderr; the paper scenario is the defaults."""
from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest

from conftest import ROOT
from railquake.master import scenario
from railquake.master.scenario import ScenarioError
from railquake.models.parameters import defaults, resolve

BAD = [
    ({"bridges": {"n_spans": 3}}, "bridges"),  # unknown section
    ({"bridge": {"n_span": 3}}, "bridge.n_span"),  # unknown key
    ({"bridge": {"span": "32"}}, "bridge.span"),  # string for a number
    ({"bridge": {"n_spans": 3.0}}, "bridge.n_spans"),  # float for an int
    ({"bridge": {"n_spans": True}}, "bridge.n_spans"),  # bool for an int
    ({"bridge": {"span": True}}, "bridge.span"),  # bool for a float
    ({"seismic": {"enabled": 1}}, "seismic.enabled"),  # int for a bool
    ({"pem": {"n_seismic": "200"}}, "pem.n_seismic"),
    ({"bridge": {"n_spans": 1}}, "bridge.n_spans"),  # below the minimum
    ({"bridge": {"n_spans": 101}}, "bridge.n_spans"),  # above the maximum
    ({"seismic": {"dbga": -0.1}}, "seismic.dbga"),
    ({"solver": {"integrator": "euler"}}, "solver.integrator"),  # bad choice
    ({"irregularity": {"grade": "medium"}}, "irregularity.grade"),
    ({"seismic": {"t_b": 8.0, "t_c": 7.0}}, "seismic.t_b"),  # t_b > t_c
    ({"pem": {"sources": ["vertical", "lateral"]}}, "pem.sources"),
]


@pytest.mark.parametrize("overrides,key", BAD, ids=[k for _, k in BAD])
def test_bad_input_names_the_key(overrides, key):
    with pytest.raises(ScenarioError) as e:
        scenario.from_dict(overrides)
    msg = str(e.value)
    assert key in msg
    assert "\n" not in msg


def test_good_overrides_are_applied():
    p = scenario.from_dict({"bridge": {"n_spans": 3, "span": 24}, "seismic": {"dbga": 0.2}}).params
    assert p["bridge"]["n_spans"] == 3
    assert p["bridge"]["span"] == 24.0 and isinstance(p["bridge"]["span"], float)
    assert p["seismic"]["dbga"] == 0.2
    d = defaults()
    assert p["girder"] == d["girder"] and p["trailer"] == d["trailer"]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "railquake.master", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_cli_check_bad_scenario(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[bridge]\nn_spans = 1  # needs at least two spans\n")
    r = _cli("check", str(f))
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "bridge.n_spans" in lines[0]


def test_cli_check_unknown_key(tmp_path):
    f = tmp_path / "typo.toml"
    f.write_text("[seismic]\ndbga = 0.15\nt_bb = 0.8\n")
    r = _cli("check", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "seismic.t_bb" in lines[0]


def test_cli_check_quick_scenario():
    r = _cli("check", "scenarios/quick.toml")
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""


# the run-control sections: how many samples / what to store, not the case
RUN_CONTROL = ("mcm", "run")


# the defaults that are not the paper's (docs/assumptions.md A24)
NOT_PAPER = {("seismic", "formulation"): "paper"}


def test_paper_scenario_is_the_default_case():
    """The physics of scenarios/paper_7_1.toml is exactly the defaults, but
    for the defaults that deliberately differ from the paper (NOT_PAPER)."""
    p = scenario.load(ROOT / "scenarios" / "paper_7_1.toml").params
    d = defaults()
    for (sec, key), paper in NOT_PAPER.items():
        assert d[sec][key] != paper
        d[sec][key] = paper
    assert p.keys() == d.keys()
    for sec in d:
        if sec not in RUN_CONTROL:
            assert p[sec] == d[sec], sec


def test_paper_scenario_resolves_to_exactly_the_defaults():
    p = scenario.load(ROOT / "scenarios" / "paper_7_1.toml").params
    d = defaults()
    for (sec, key), paper in NOT_PAPER.items():
        d[sec][key] = paper
    assert p == d


HOSTILE_STRINGS = ['a "quoted" name', "back\\slash\\", "C:\\Users\\x\\car.fmu", "tab\there",
                   "new\nline", "unicode: Zürich 東京 ☃", "'single' and \"double\"", "",
                   "trailing space ", "#not a comment", "[not] = a table", "nul\x00byte",
                   "\x7f\x1b[31m"]


@pytest.mark.parametrize("text", HOSTILE_STRINGS)
def test_to_toml_round_trips_hostile_strings(text):
    """The writer escapes what TOML must escape: a string comes back as it
    went in, alone, in a list and in an inline (nested) table."""
    d = {"cosim": {"vehicle_fmu": text, "ordering": "jacobi"},
         "pem": {"sources": (text, "vertical")},
         "x": {"inner": {"s": text, "n": 1, "f": 0.1, "inf": float("inf"), "b": True}}}
    back = tomllib.loads(scenario.to_toml(d))
    assert back["cosim"] == d["cosim"]
    assert back["pem"]["sources"] == [text, "vertical"]  # a list, not a string
    assert back["x"] == d["x"]


def test_to_toml_keeps_lists_and_numbers_typed():
    """A resolved scenario written and read back resolves to itself (the
    units parse this text: their parameters must be the master's)."""
    p = scenario.load(ROOT / "scenarios" / "quick.toml").params
    text = scenario.to_toml(p)
    assert resolve(tomllib.loads(text)) == p
    assert tomllib.loads(text)["pem"]["sources"] == list(p["pem"]["sources"])
