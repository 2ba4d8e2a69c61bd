"""``railquake build-fmus``: the three units and the scenario's SSP in the
folder the user names, the same units (and cache keys) the master runs, and
a plain structure unit that carries its modal reduction."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from railquake.fmus import native
from railquake.fmus.build import build_all, fmu_layer
from railquake.master.cli import main
from railquake.master.scenario import load, to_toml

SMALL = """
[train]
n_trailers = 0
n_motor_cars = 1
[bridge]
n_spans = 2
[pem]
n_irregularity = 2
n_seismic = 2
"""


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("build_fmus")
    scenario = d / "small.toml"
    scenario.write_text(SMALL)
    out = d / "out"
    assert main(["build-fmus", "--scenario", str(scenario), "--out", str(out)]) == 0
    return scenario, out


def test_writes_the_units_and_the_ssp_into_the_folder(built):
    _, out = built
    names = sorted(p.name for p in out.iterdir())
    assert names == ["ExcitationGenerator.fmu", "SlabTrackBridge.fmu", "TrainVehicle.fmu",
                     "small.ssp"]


def test_same_units_as_the_master_uses(built):
    """build-fmus and run key the cache by the resolved scenario, so the
    master finds exactly the units build-fmus wrote."""
    scenario, out = built
    p = load(scenario).params
    for kind, path in build_all(to_toml(p), 1, None, p["train"]["vehicle_model"]).items():
        assert path.read_bytes() == (out / path.name).read_bytes(), kind


def test_plain_structure_unit_carries_its_modal_reduction(built, tmp_path):
    """Instantiated with an empty cache (a fresh machine), the structure unit
    reads its modal reduction from its resources: nothing is built."""
    _, out = built
    empty = tmp_path / "cache"
    empty.mkdir()
    code = textwrap.dedent(f"""
        from fmpy import simulate_fmu
        simulate_fmu({str(out / 'SlabTrackBridge.fmu')!r}, stop_time=0.002,
                     output_interval=0.001)
    """)
    env = {**os.environ, "RAILQUAKE_CACHE": str(empty)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not list(Path(empty).rglob("reduced-*.npz"))


def test_prints_the_fmi_layer_each_unit_carries(built, capsys):
    """Each unit's line names its FMI layer, as the FMU records it: our
    compiled layer where a compiler is (here and on CI), else the stock
    binary."""
    scenario, out = built
    assert main(["build-fmus", "--scenario", str(scenario), "--out", str(out)]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.endswith("]")]
    assert len(lines) == 3
    for line in lines:
        fmu = Path(line.split()[1])
        assert line.endswith(f"[{fmu_layer(fmu)}]")
        if native.compiler() is not None and native.platform_dir() is not None:
            assert fmu_layer(fmu).startswith(native.COMPILED + " ")
