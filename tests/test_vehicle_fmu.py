"""`[cosim] vehicle_fmu`: a vehicle FMU written outside the package (a linear
vehicle given by its matrices, tests/data/user_vehicle/linear_vehicle.py,
built here with pythonfmu) runs in place of the built-in unit and, given the
matrices of the built-in ice3_5dof car, reproduces the built-in run; three
wrong FMUs (a wrong name, a wrong unit, a wrong axle count) are each refused
in one line naming the key, exit code 2, before anything runs."""
from __future__ import annotations

import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master import cli
from railquake.master.run import execute
from railquake.master.scenario import load, to_toml
from railquake.master.user_vehicle import attached
from railquake.models import variants, vehicle
from railquake.models.channels import VehicleChannels
from railquake.models.parameters import resolve
from railquake.models.train import build_train

DATA = Path(__file__).resolve().parent / "data"
SCRIPT = DATA / "user_vehicle" / "linear_vehicle.py"
# tiny.toml, 5-DOF cars, two track sources of one frequency each: 5 lanes;
# no earthquake, so the user's vehicle takes no ground input (with the
# earthquake on, the contract asks for one: docs/vehicle_interface.md)
EXTRA = {"train": {"vehicle_model": "ice3_5dof"}, "seismic": {"enabled": False},
         "pem": {"n_irregularity": 1, "n_seismic": 1, "sources": ["vertical", "alignment"]},
         "run": {"lanes": 5}}


def scenario_data(**over) -> dict:
    d = tomllib.loads((DATA / "tiny.toml").read_text())
    for sec, table in {**EXTRA, **over}.items():
        d.setdefault(sec, {}).update(table)
    return d


def export(p: dict, path: Path, mistake: str = "") -> Path:
    """What a user exports from their tool: the sprung part's matrices, the
    axle data and the channel rows (here those of the built-in 5-DOF car)."""
    train = build_train(p)
    r0 = p["wheel_rail"]["wheel_radius"]
    port = vehicle.stack_ports([variants.sprung_port("ice3_5dof", c, r0)
                                for c in train.car_params])
    ch = VehicleChannels(port, train.car_types, lateral_force=False)
    np.savez(path, **{k: getattr(port, k) for k in ("M", "C", "K", "Bu", "Bv", "Dx", "Dv",
                                                    "Eu", "Ev")},
             **train.axle_data(), channel_rows=ch.acc,
             channel_names=np.array([c.name for c in ch.channels]),
             channel_units=np.array([c.unit.replace("^", "") for c in ch.channels]),
             mistake=np.array(mistake))
    return path


def build(tmp: Path, p: dict, mistake: str = "") -> Path:
    from pythonfmu import FmuBuilder

    res = tmp / f"res_{mistake or 'good'}"
    res.mkdir()
    npz = export(p, res / "linear_vehicle.npz", mistake)
    out = tmp / f"fmu_{mistake or 'good'}"
    fmu = Path(FmuBuilder.build_FMU(SCRIPT, dest=out, project_files=[npz],
                                    needsExecutionTool=True))
    return fmu.rename(out / f"Vehicle_{mistake or 'good'}.fmu")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("user_fmu")
    p = resolve(scenario_data())
    out = {m: build(tmp, p, m) for m in ("", "name", "unit")}
    out["axles"] = build(tmp, resolve(scenario_data(train={"n_trailers": 1})), "axles")
    return out


def write_scenario(path: Path, fmu) -> Path:
    d = scenario_data(cosim={"vehicle_fmu": str(fmu)})
    path.write_text(to_toml(d))
    return path


def test_a_users_vehicle_fmu_reproduces_the_built_in_car(fmus, tmp_path):
    # the FMU named in the scenario file, as a user writes it; found and checked by
    # the step between loading and running (load itself opens no FMU)
    mine = load(write_scenario(tmp_path / "mine.toml", fmus[""]))
    assert mine.params["cosim"]["vehicle_fmu"] == str(fmus[""])
    sc_user = attached(mine)
    assert mine.params["cosim"]["vehicle_fmu"] == str(fmus[""])  # not changed
    assert sc_user.params["cosim"]["vehicle_fmu"] == str(fmus[""].resolve())
    from railquake.master.cosim import CosimEngine

    eng = CosimEngine(sc_user.params)  # the user's FMU replaces the built unit
    assert eng.paths["vehicle"] == fmus[""].resolve() and eng.lanes == 1
    execute(sc_user, "pem", "cosim", tmp_path / "user.h5", workers=1, progress=False)
    ref = load(write_scenario(tmp_path / "builtin.toml", ""))
    execute(ref, "pem", "cosim", tmp_path / "builtin.h5", workers=1, progress=False)
    with h5py.File(tmp_path / "user.h5", "r") as a, h5py.File(tmp_path / "builtin.h5") as b:
        names = [str(n) for n in b["raw"].attrs["channels"]]
        assert [str(n) for n in a["raw"].attrs["channels"]] == names
        assert "motor_carbody_vertical_acc" in names
        for n in names:
            ga, gb = a["channels"][n], b["channels"][n]
            # to 1e-6 of the channel's response (a lateral MV is round-off)
            scale = max(np.abs(gb["mean"][:]).max(), gb["sd"][:].max())
            np.testing.assert_allclose(ga["mean"][:], gb["mean"][:], rtol=0,
                                       atol=1e-6 * scale, err_msg=n)
            np.testing.assert_allclose(ga["sd"][:], gb["sd"][:], rtol=0,
                                       atol=1e-6 * scale, err_msg=n)
            assert gb["sd"][:].max() > 0, n
            # the MV extremes over the analysis window, lane by lane as in one run
            for k in ("mean_max", "mean_min"):
                assert abs(ga.attrs[k] - gb.attrs[k]) <= 1e-6 * scale, (n, k)


def test_relative_path_is_found_from_the_scenario(fmus, tmp_path):
    import os

    sub = tmp_path / "sub"
    sub.mkdir()
    rel = Path(os.path.relpath(fmus[""], sub))  # as a user writes it
    sc = attached(load(write_scenario(sub / "rel.toml", rel)))
    assert Path(sc.params["cosim"]["vehicle_fmu"]) == fmus[""].resolve()


@pytest.mark.parametrize("mistake, words", [
    ("name", "has no output 'wheelset[1].Fz'"),
    ("unit", "wheelset[1].Fz has unit N.m, must be N"),
    ("axles", "has 8 axles (wheelset[k].Fz outputs), the train has 4"),
])
def test_a_wrong_fmu_is_refused_in_one_line(fmus, tmp_path, capsys, mistake, words):
    sc = write_scenario(tmp_path / "bad.toml", fmus[mistake])
    code = cli.main(["run", str(sc), "--out", str(tmp_path / "bad.h5"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("railquake: error: cosim.vehicle_fmu: ") and words in err, err
    assert not (tmp_path / "bad.h5").exists()


def test_the_built_in_vehicle_fmu_meets_the_contract():
    """The contract is that of our own unit: the built-in one-lane vehicle FMU
    passes the same check."""
    from railquake.fmus.build import build_unit
    from railquake.master.user_vehicle import check

    p = resolve(scenario_data())
    path = build_unit("vehicle", to_toml(p), 1, None, "ice3_5dof")
    check(path, p)
    p["cosim"]["ordering"] = "jacobi"
    check(path, p)


def test_monolithic_refuses_a_vehicle_fmu(fmus, tmp_path, capsys):
    sc = write_scenario(tmp_path / "m.toml", fmus[""])
    assert cli.main(["run", str(sc), "--engine", "monolithic", "--quiet"]) == 2
    assert "needs --engine cosim" in capsys.readouterr().err
