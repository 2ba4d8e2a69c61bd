"""`[cosim] vehicle_fmu`: a vehicle FMU written outside the package (a linear
vehicle given by its matrices, tests/data/user_vehicle/linear_vehicle.py,
built here with pythonfmu) runs in place of the built-in unit and, given the
matrices of the built-in ice3_5dof car, reproduces the built-in run, its
extremes from the analysis window on too; three wrong FMUs (a wrong name, a
wrong unit, a wrong axle count) are each refused in one line naming the key,
exit code 2, before anything runs.  The built-in vehicle built as a one-lane
unit and given as ``vehicle_fmu`` runs one instance per lane beside the
batched units (and, marked canBeInstantiatedOnlyOncePerProcess, lane by
lane) and gives the built-in path's results to 1e-9 of each channel's peak."""
from __future__ import annotations

import json
import os
import shutil
import tomllib
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.fmus import build as fmu_build
from railquake.fmus.base import CONFIG
from railquake.fmus.build import build_unit
from railquake.master import cli
from railquake.master.cosim import CosimEngine
from railquake.master.vehicle_instances import VehicleInstances
from railquake.master.run import execute
from railquake.master.scenario import load, to_toml
from railquake.master.user_vehicle import attached, check, units_text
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


def built_units(cache: Path) -> list:
    """The units' kinds the FMU cache folder holds (fmus.build.unit_path's
    folders: <kind>-<variant>-L<lanes>-<key>)."""
    return sorted(d.name.split("-")[0] for d in (cache / "fmus").iterdir()
                  if d.is_dir() and d.name.split("-")[0] in fmu_build.UNITS)


def test_a_users_vehicle_fmu_reproduces_the_built_in_car(fmus, tmp_path, monkeypatch):
    # an empty FMU cache (fmus.build: RAILQUAKE_CACHE), to see what the run builds
    monkeypatch.setattr(fmu_build, "CACHE", tmp_path / "cache")
    # the FMU named in the scenario file, as a user writes it; found and checked by
    # the step between loading and running (load itself opens no FMU)
    mine = load(write_scenario(tmp_path / "mine.toml", fmus[""]))
    assert mine.params["cosim"]["vehicle_fmu"] == str(fmus[""])
    sc_user = attached(mine)
    assert mine.params["cosim"]["vehicle_fmu"] == str(fmus[""])  # not changed
    assert sc_user.params["cosim"]["vehicle_fmu"] == str(fmus[""].resolve())
    from railquake.master.cosim import CosimEngine

    eng = CosimEngine(sc_user.params)  # the user's FMU replaces the built unit
    # five instances of it beside five-lane structure and excitation units
    assert eng.paths["vehicle"] == fmus[""].resolve() and eng.lanes == 5 and eng.per_lane
    execute(sc_user, "pem", "cosim", tmp_path / "user.h5", workers=1, progress=False)
    # the built-in vehicle unit was not built, neither for the engine nor by the run
    assert built_units(tmp_path / "cache") == ["excitation", "structure"]
    # the units carry the scenario they were built for, without the user's FMU
    with zipfile.ZipFile(eng.paths["structure"]) as z:
        carried = json.loads(z.read(f"resources/{CONFIG}"))["scenario"]
    assert carried == eng.text and fmus[""].name not in carried
    ref = load(write_scenario(tmp_path / "builtin.toml", ""))
    execute(ref, "pem", "cosim", tmp_path / "builtin.h5", workers=1, progress=False)
    # the built-in run reuses them: the user's FMU keys no unit of its own
    assert built_units(tmp_path / "cache") == ["excitation", "structure", "vehicle"]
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
    # every statistic, the extremes from the analysis window (tiny.toml: 0.2 s)
    # and the exceedance probabilities too
    worst = differences(tmp_path / "user.h5", tmp_path / "builtin.h5")
    assert max(worst.values()) < 1e-6, max(worst, key=worst.get)


def test_the_users_fmu_path_keys_no_rebuild_of_the_other_units(tmp_path):
    """Two scenarios that differ only in where the user's FMU lies have the
    same structure and excitation units; any other change is another unit."""
    layer = fmu_build.fmi_layer()

    def units(**over):
        p = resolve(scenario_data(**over))
        return [fmu_build.unit_path(kind, units_text(p), 5, tmp_path,
                                    p["train"]["vehicle_model"], layer)
                for kind in ("structure", "excitation")]

    here = units(cosim={"vehicle_fmu": str(tmp_path / "a" / "Vehicle.fmu")})
    assert units(cosim={"vehicle_fmu": str(tmp_path / "b" / "Renamed.fmu")}) == here
    assert units() == here  # the same scenario with the built-in vehicle
    faster = units(cosim={"vehicle_fmu": str(tmp_path / "a" / "Vehicle.fmu")},
                   train={"speed_kmh": 301.0})
    assert all(a != b for a, b in zip(faster, here))


def test_build_fmus_copies_the_users_fmu_into_the_units_and_the_ssp(fmus, tmp_path,
                                                                      monkeypatch):
    """build-fmus and its SSP take the user's FMU as the vehicle, found from
    the scenario, and build no built-in vehicle unit."""
    monkeypatch.setattr(fmu_build, "CACHE", tmp_path / "cache")
    sub = tmp_path / "sub"
    sub.mkdir()
    sc = write_scenario(sub / "mine.toml", Path(os.path.relpath(fmus[""], sub)))
    out = tmp_path / "out"
    assert cli.main(["build-fmus", "--scenario", str(sc), "--out", str(out)]) == 0
    assert sorted(f.name for f in out.iterdir()) == [
        "ExcitationGenerator.fmu", "SlabTrackBridge.fmu", fmus[""].name, "mine.ssp"]
    assert (out / fmus[""].name).read_bytes() == fmus[""].read_bytes()
    assert built_units(tmp_path / "cache") == ["excitation", "structure"]
    with zipfile.ZipFile(out / "mine.ssp") as z:
        assert z.read(f"resources/{fmus[''].name}") == fmus[""].read_bytes()
        ssd = z.read("SystemStructure.ssd").decode()
    assert f'source="resources/{fmus[""].name}"' in ssd and "TrainVehicle" not in ssd


def test_the_system_fmu_refuses_a_users_fmu_for_more_lanes(fmus, tmp_path, capsys):
    sc = write_scenario(tmp_path / "mine.toml", fmus[""])
    code = cli.main(["build-fmus", "--system", "--scenario", str(sc), "--lanes", "2",
                     "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("railquake: error: cosim.vehicle_fmu: ") and "--lanes 1" in err


def differences(fa: Path, fb: Path) -> dict:
    """{what: |a - b|} of every numeric dataset and attribute of every
    channel of two results files, over the channel's peak (max |MV|, max SD;
    its square for variances and PSDs); exceedance probabilities absolute.
    The channels must be the same."""
    out = {}

    def numeric(x):
        return np.asarray(x).dtype.kind in "fiu"

    def walk(x, y, where, peak):
        for k, v in y.attrs.items():
            if numeric(v):
                out[f"{where}@{k}"] = np.abs(np.asarray(x.attrs[k], float)
                                             - np.asarray(v, float)).max() / peak
        if isinstance(y, h5py.Dataset):
            if numeric(y[()]):
                sq = {"var", "psd"} & set(where.split("/"))
                out[where] = np.abs(x[()] - y[()]).max() / peak ** (2 if sq else 1)
        else:
            for k in y:
                walk(x[k], y[k], f"{where}/{k}", peak)

    with h5py.File(fa, "r") as a, h5py.File(fb, "r") as b:
        names = [str(n) for n in b["raw"].attrs["channels"]]
        assert [str(n) for n in a["raw"].attrs["channels"]] == names
        for n in names:
            gb = b["channels"][n]
            peak = max(np.abs(gb["mean"][:]).max(), gb["sd"][:].max())
            assert peak > 0, n
            walk(a["channels"][n], gb, n, peak)
            if n in b["safety"]:
                walk(a["safety"][n], b["safety"][n], f"safety/{n}", 1.0)
    return out


# the earthquake on, every source with one frequency: 13 lanes in one batch
ONE_LANE = {"pem": {"n_irregularity": 1, "n_seismic": 1}, "run": {"lanes": 16}}


def tiny(**over) -> dict:
    d = tomllib.loads((DATA / "tiny.toml").read_text())
    for sec, table in over.items():
        d.setdefault(sec, {}).update(table)
    return d


@pytest.fixture(scope="module")
def builtin_one_lane(tmp_path_factory):
    """The built-in 23-DOF vehicle built as a one-lane unit for tiny.toml,
    and a copy whose modelDescription says canBeInstantiatedOnlyOncePerProcess."""
    tmp = tmp_path_factory.mktemp("one_lane")
    p = resolve(tiny(**ONE_LANE))
    src = build_unit("vehicle", to_toml(p), 1, None, p["train"]["vehicle_model"])
    many = shutil.copy(src, tmp / "Vehicle.fmu")
    once = tmp / "VehicleOnce.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(once, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                flag = 'canBeInstantiatedOnlyOncePerProcess="false"'
                assert text.count(flag) == 1
                data = text.replace(flag, flag.replace("false", "true")).encode()
            zout.writestr(item, data)
    return Path(many), once


def run_tiny(tmp: Path, name: str, fmu="", **over) -> Path:
    d = tiny(**{**ONE_LANE, **over})
    d.setdefault("cosim", {})["vehicle_fmu"] = str(fmu)
    (tmp / f"{name}.toml").write_text(to_toml(d))
    return execute(attached(load(tmp / f"{name}.toml")), "pem", "cosim", tmp / f"{name}.h5",
                   workers=1, progress=False)


def test_the_built_in_vehicle_as_one_lane_fmu_runs_one_instance_per_lane(
        builtin_one_lane, tmp_path):
    many, _ = builtin_one_lane
    user = run_tiny(tmp_path, "user", many)
    eng = CosimEngine(load(tmp_path / "user.toml").params)
    assert eng.lanes == 16 and eng.per_lane  # N-lane structure, N vehicle instances
    ref = run_tiny(tmp_path, "builtin")
    worst = differences(user, ref)
    assert len(worst) > 200 and any("@p_exceed" in k for k in worst)
    assert any(k.endswith("@sd_max") for k in worst)
    assert max(worst.values()) < 1e-9, max(worst, key=worst.get)


def test_an_fmu_instantiated_once_per_process_runs_lane_by_lane_with_the_window(
        builtin_one_lane, tmp_path, capsys):
    _, once = builtin_one_lane
    # five lanes (the mean, a frequency's two parts of two sources: vertical and
    # lateral channels each with a response, not round-off)
    few = {"pem": {"n_irregularity": 1, "n_seismic": 1, "sources": ["vertical", "alignment"]}}
    user = run_tiny(tmp_path, "once", once, **few)
    err = capsys.readouterr().err
    assert "canBeInstantiatedOnlyOncePerProcess" in err and "one-lane co-simulation" in err
    assert CosimEngine(load(tmp_path / "once.toml").params).lanes == 1
    ref = run_tiny(tmp_path, "builtin", **few)
    worst = differences(user, ref)
    assert any(k.endswith("@mean_max") for k in worst)
    assert max(worst.values()) < 1e-9, max(worst, key=worst.get)


def test_vehicle_instances_exchange_each_lanes_values(builtin_one_lane):
    """The fan-out alone: values set on lane names reach the instance of that
    lane in any order of the names; an idle lane has no instance and reads 0."""
    from railquake.master.fmu_unit import UnitFile

    many, _ = builtin_one_lane
    f = UnitFile(many)
    units = VehicleInstances(f, 3, [True, False, True])
    try:
        assert sorted(units.units) == [0, 2]
        assert "gravity[1]" in units.vars and "axle[1].offset" in units.vars
        units.set_values({"gravity[0]": 1, "gravity[2]": 0, "speed_kmh": 250.0})
        names = ["wheelset[2].z[2]", "wheelset[1].z[0]", "wheelset[1].z[1]",
                 "wheelset[1].z[2]"]
        b = units.block(names)
        units.set(b, [4.0, 1.0, 2.0, 3.0])
        got = units.block(names)
        assert list(units.get(got)) == [4.0, 1.0, 0.0, 3.0]
        for l, name, value in ((0, "wheelset[1].z", 1.0), (2, "wheelset[1].z", 3.0),
                               (2, "wheelset[2].z", 4.0)):
            assert units.units[l].unit.get_real([name])[0] == value
        assert units.units[0].unit.get_real(["speed_kmh"])[0] == 250.0
    finally:
        units.close()
        f.close()


def test_relative_path_is_found_from_the_scenario(fmus, tmp_path):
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
    p = resolve(scenario_data())
    path = build_unit("vehicle", to_toml(p), 1, None, "ice3_5dof")
    check(path, p)
    p["cosim"]["ordering"] = "jacobi"
    check(path, p)


def test_monolithic_refuses_a_vehicle_fmu(fmus, tmp_path, capsys):
    sc = write_scenario(tmp_path / "m.toml", fmus[""])
    assert cli.main(["run", str(sc), "--engine", "monolithic", "--quiet"]) == 2
    assert "needs --engine cosim" in capsys.readouterr().err
