"""`railquake sweep`: every combination, values checked before anything runs,
one file per case named after its values, the manifest, resume case by case
and batch by batch."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master import cli, sweep
from railquake.master.results import OutputError, partial_path
from railquake.master.scenario import Scenario, load, to_toml
from railquake.models.parameters import ParameterError
from test_vehicle_fmu import built_units

TINY = Path(__file__).resolve().parent / "data" / "tiny.toml"
SETS = ["train.speed_kmh=250,300", "seismic.enabled=true,false"]


def test_parse_lists_ranges_and_literals():
    assert sweep.parse_set("train.speed_kmh=150:410:20") == \
        ("train.speed_kmh", [150.0 + 20 * i for i in range(14)])
    assert sweep.parse_set("bridge.n_spans=2:4:1") == ("bridge.n_spans", [2, 3, 4])
    assert sweep.parse_set("seismic.enabled=true,false") == ("seismic.enabled", [True, False])
    assert sweep.parse_set("train.vehicle_model=ice3_23dof,\"ice3_5dof\"") == \
        ("train.vehicle_model", ["ice3_23dof", "ice3_5dof"])
    assert sweep.parse_set('pem.sources=["vertical"],["vertical","gauge"]')[1] == \
        [["vertical"], ["vertical", "gauge"]]


@pytest.mark.parametrize("spec, words", [
    ("train.speedx=1,2", "unknown key train.speedx"),
    ("train.speed_kmh=100,700", "train.speed_kmh = 700.0 is above the maximum"),
    ("train.vehicle_model=ice3_23dof,foo", "train.vehicle_model = 'foo' is not one of"),
    ("bridge.n_spans=2:3:0.5", "bridge.n_spans must be an integer"),
    ("train.speed_kmh=200:300:x", "train.speed_kmh: range"),
    ("seismic.enabled=yes", "seismic.enabled must be true or false"),
    ("seismic.t_c=0.5,9.0", "seismic.t_b <= seismic.t_c <= seismic.t_d"),
])
def test_bad_values_stop_before_anything_runs(tmp_path, capsys, spec, words):
    out = tmp_path / "study"
    code = cli.main(["sweep", str(TINY), "--set", "pem.kappa=2.5,3", "--set", spec,
                     "--out", str(out), "--engine", "monolithic", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()  # nothing written, nothing run


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "study"
    cases = sweep.run_sweep(load(TINY), [sweep.parse_set(s) for s in SETS], out,
                            "pem", "monolithic", workers=1, progress=False, log=None)
    return out, cases


def test_every_combination_one_file_each(study):
    out, cases = study
    names = sorted(p.name for p in out.glob("*.h5"))
    assert names == sorted(["train.speed_kmh=250__seismic.enabled=true.h5",
                            "train.speed_kmh=250__seismic.enabled=false.h5",
                            "train.speed_kmh=300__seismic.enabled=true.h5",
                            "train.speed_kmh=300__seismic.enabled=false.h5"])
    man = json.loads((out / "sweep.json").read_text())
    assert man["keys"] == ["train.speed_kmh", "seismic.enabled"]
    assert man["values"] == {"train.speed_kmh": [250.0, 300.0],
                             "seismic.enabled": [True, False]}
    assert man["scenario"] == TINY.read_text()
    assert [c["file"] for c in man["cases"]] == [c.file for c in cases]
    sd = {}
    for c in man["cases"]:
        with h5py.File(out / c["file"], "r") as f:
            assert f.attrs["complete"]
            text = f.attrs["scenario"]
            assert f"speed_kmh = {c['values']['train.speed_kmh']}" in text
            assert "n_spans = 2" in text  # the base scenario's values stay
            g = f["channels/girder_mid_lateral_acc"]
            sd[tuple(c["values"].values())] = (float(g.attrs["sd_max"]), "seismic_y" in g["psd"])
    # the switched-off earthquake is really off in that case's run
    for v in (250.0, 300.0):
        assert sd[(v, True)][1] and not sd[(v, False)][1]
        assert sd[(v, True)][0] > sd[(v, False)][0]


def test_resume_skips_complete_and_finishes_partial(study, monkeypatch):
    out, cases = study
    target = out / cases[1].file
    with h5py.File(target, "r") as f:
        before = f["channels/motor_carbody_vertical_acc/sd"][:]
    with h5py.File(target, "a") as f:  # as if killed before its last batch
        f.attrs["complete"] = False
        f["raw/done"][-1] = False
        f["raw/pem_contrib"][:, -1, :] = 0.0
    calls = []
    real = sweep.execute

    def spy(sc, method, engine, path, workers=0, resume=False, progress=True, **kw):
        calls.append((Path(path).name, resume))
        return real(sc, method, engine, path, workers, resume, progress, **kw)

    monkeypatch.setattr(sweep, "execute", spy)
    sweep.run_sweep(load(TINY), [sweep.parse_set(s) for s in SETS], out, "pem",
                    "monolithic", workers=1, resume=True, progress=False, log=None)
    assert calls == [(cases[1].file, True)]
    with h5py.File(target, "r") as f:
        assert f.attrs["complete"]
        np.testing.assert_array_equal(f["channels/motor_carbody_vertical_acc/sd"][:], before)


def test_without_resume_an_interrupted_case_is_kept(study, monkeypatch):
    """A sweep rerun without --resume refuses, before any case runs, to
    start a case anew over the finished batches its interrupted run left."""
    out, cases = study
    part = partial_path(out / cases[1].file)
    shutil.copyfile(out / cases[1].file, part)  # as an interrupted run leaves it
    calls = []
    monkeypatch.setattr(sweep, "execute", lambda *a, **k: calls.append(a))
    try:
        with pytest.raises(OutputError, match=f"{part.name} keeps .* --resume"):
            sweep.run_sweep(load(TINY), [sweep.parse_set(s) for s in SETS], out, "pem",
                            "monolithic", workers=1, progress=False, log=None)
    finally:
        part.unlink()
    assert calls == []


def test_resume_refuses_a_file_of_another_run(study, tmp_path):
    out, _ = study
    other = [sweep.parse_set("train.speed_kmh=250,300"), sweep.parse_set("seismic.enabled=true,false")]
    with pytest.raises(ParameterError, match="different scenario, method or engine"):
        sweep.run_sweep(load(TINY), other, out, "mean", "monolithic", workers=1,
                        resume=True, progress=False, log=None)


@pytest.mark.parametrize("workers", [1, 2])
def test_every_case_runs_on_one_executor(tmp_path, monkeypatch, workers):
    """The sweep makes one executor (this process, or a pool whose workers
    stay from case to case) and hands it to every case's run."""
    from railquake.master import executors

    seen = []

    def spy(sc, method, engine, path, workers=0, resume=False, progress=True, **kw):
        seen.append(kw["executor"])  # the run itself is not the point here
        return path

    monkeypatch.setattr(sweep, "execute", spy)
    sweep.run_sweep(load(TINY), [sweep.parse_set(s) for s in SETS], tmp_path / "s", "pem",
                    "monolithic", workers=workers, progress=False, log=None)
    assert len(seen) == 4 and all(e is seen[0] for e in seen)
    # tiny.toml: two PEM batches per case
    kind = executors.InProcess if executors.worker_count(workers, 2) == 1 \
        else executors.ProcessPool
    assert type(seen[0]) is kind


def test_a_sweep_over_speed_builds_its_units_once_and_runs_each_case_as_its_own(
        tmp_path, monkeypatch):
    """Through the FMUs the master's units are keyed without the speed,
    which it sets on every unit before each batch (user_vehicle.units_key):
    the second case of a speed sweep builds nothing, and its results equal,
    to the bit, a run of that speed with units built for it."""
    from railquake.fmus import build as fmu_build
    from railquake.master.run import execute

    monkeypatch.setattr(fmu_build, "CACHE", tmp_path / "swept")
    sweep.run_sweep(load(TINY), [sweep.parse_set("train.speed_kmh=250,300")],
                    tmp_path / "study", "all", "cosim", workers=1, progress=False, log=None)
    assert built_units(tmp_path / "swept") == ["excitation", "structure", "vehicle"]
    monkeypatch.setattr(fmu_build, "CACHE", tmp_path / "own")
    sc = load(TINY)
    sc.params["train"]["speed_kmh"] = 300.0
    sc = Scenario(None, to_toml(sc.params), sc.params)
    execute(sc, "all", "cosim", tmp_path / "own.h5", workers=1, progress=False)
    case = next((tmp_path / "study").glob("*300*.h5"))

    def results(path):  # every statistic of the PEM and the MCM samples
        out = {}
        with h5py.File(path, "r") as f:
            for group in ("channels", "mcm"):
                f[group].visititems(lambda n, o: out.__setitem__(f"{group}/{n}", o[()])
                                    if isinstance(o, h5py.Dataset) else None)
        return out

    a, b = results(case), results(tmp_path / "own.h5")
    assert a.keys() == b.keys() and "mcm/motor_carbody_vertical_acc/sd" in b
    for n in b:
        np.testing.assert_array_equal(a[n], b[n], err_msg=n)
    assert b["channels/motor_carbody_vertical_acc/sd"].max() > 0


def test_the_masters_unit_key_leaves_out_only_the_speed():
    """units_key: the same for two speeds, another for any other change;
    never the whole-text key of units for other tools (build-fmus, ssd)."""
    import copy

    from railquake.master.user_vehicle import units_key, units_text

    base = load(TINY).params
    faster, longer = copy.deepcopy(base), copy.deepcopy(base)
    faster["train"]["speed_kmh"] = 350.0
    longer["bridge"]["span"] = 13.0
    assert units_key(faster) == units_key(base) != units_key(longer)
    assert units_key(base) != units_text(base) and "speed_kmh" not in units_key(base)
