"""A vehicle FMU that is not ours: a linear car in C (tests/data/user_vehicle/
c_vehicle.py generates its modelDescription.xml and source and compiles them
with the machine's C compiler), one instance per lane.  It checks the
contract (docs/vehicle_interface.md) with code that shares nothing with our
units at run time, and

* generated for the scenario's 23-DOF cars, gives the built-in path's
  results (MV, SD, extremes, exceedance probabilities) to 1e-9 of each
  channel's peak, the earthquake on;
* generated for the 5-DOF car and given to a scenario of the 23-DOF train
  (the cars' data are the same), it has no bogie channels: the run leaves
  them out with a one-line notice, gives the built-in ice3_5dof run's
  results on every other channel, and ``compare`` says which channels the
  file lacks."""
from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import h5py
import pytest

from railquake.master import cli
from railquake.master.cosim import CosimEngine
from railquake.master.run import execute
from railquake.master.scenario import load, to_toml
from railquake.master.user_vehicle import attached, check
from railquake.models.parameters import resolve

from test_vehicle_fmu import differences  # noqa: E402  (the comparison of two results files)

DATA = Path(__file__).resolve().parent / "data"
_spec = importlib.util.spec_from_file_location("c_vehicle", DATA / "user_vehicle" / "c_vehicle.py")
c_vehicle = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(c_vehicle)

pytestmark = pytest.mark.skipif(c_vehicle.compiler() is None,
                                reason="no C compiler (cc, gcc or clang) on PATH: the C "
                                       "vehicle FMU cannot be built")

# tiny.toml with the earthquake on, one frequency per source: 13 lanes, one batch
OVER = {"pem": {"n_irregularity": 1, "n_seismic": 1}, "run": {"lanes": 16}}
FEW = {"pem": {"n_irregularity": 1, "n_seismic": 1,
               "sources": ["vertical", "alignment", "seismic_y"]}, "run": {"lanes": 16}}


def tiny(over: dict, **more) -> dict:
    d = tomllib.loads((DATA / "tiny.toml").read_text())
    for sec, table in {**over, **more}.items():
        d.setdefault(sec, {}).update(table)
    return d


def run(tmp: Path, name: str, d: dict, fmu="") -> Path:
    d.setdefault("cosim", {})["vehicle_fmu"] = str(fmu)
    (tmp / f"{name}.toml").write_text(to_toml(d))
    return execute(attached(load(tmp / f"{name}.toml")), "pem", "cosim", tmp / f"{name}.h5",
                   workers=1, progress=False)


def test_the_c_vehicle_fmu_equals_the_built_in_vehicle(tmp_path):
    p = resolve(tiny(OVER))
    fmu = c_vehicle.build(p, tmp_path / "fmu")
    check(fmu, p)  # the contract, read by fmpy from a modelDescription we wrote by hand
    user = run(tmp_path, "c", tiny(OVER), fmu)
    eng = CosimEngine(load(tmp_path / "c.toml").params)
    assert eng.per_lane and eng.lanes == 16
    worst = differences(user, run(tmp_path, "builtin", tiny(OVER)))
    assert any(k.endswith("@p_exceed") for k in worst)
    assert max(worst.values()) < 1e-9, max(worst, key=worst.get)


def test_a_variant_with_fewer_channels_runs_without_them(tmp_path, capsys):
    p = resolve(tiny(FEW))
    assert p["train"]["vehicle_model"] == "ice3_23dof"
    fmu = c_vehicle.build(p, tmp_path / "fmu", variant="ice3_5dof")
    user = run(tmp_path, "c5", tiny(FEW), fmu)
    notes = [line for line in capsys.readouterr().err.splitlines() if "left out" in line]
    assert len(notes) == 1 and "has no motor_bogie_vertical_acc" in notes[0], notes
    ref = run(tmp_path, "builtin5", tiny(FEW, train={"vehicle_model": "ice3_5dof"}))
    full = run(tmp_path, "builtin23", tiny(FEW))
    with h5py.File(user) as a, h5py.File(full) as b:
        lacks = [str(n) for n in b["raw"].attrs["channels"]
                 if str(n) not in a["raw"].attrs["channels"]]
        assert "motor_bogie_vertical_acc" not in a["channels"]
    assert lacks == ["motor_bogie_vertical_acc", "motor_bogie_lateral_acc",
                     "motor_bogie_pitch_acc", "motor_bogie_yaw_acc"]
    worst = differences(user, ref)  # the same channels as the built-in 5-DOF run
    assert max(worst.values()) < 1e-9, max(worst, key=worst.get)
    assert cli.main(["compare", str(full), str(user), "--out", str(tmp_path / "cmp"),
                     "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert f"c5 lacks {len(lacks)} channels the others have: {', '.join(lacks)}" in out, out
    assert "builtin23 lacks" not in out
