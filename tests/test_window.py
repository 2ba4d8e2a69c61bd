"""The analysis window (models/analysis.py): on an irregularity-only quick
case the statistics are those of the forced random response, not of the
start transient: every vehicle channel's sd_max is within 5 % of its largest
SD in the second half of the run, and the carbodies' dominant frequencies
are the cars' own (0.7-1.3 Hz).  Without the window neither holds."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from railquake.master.run import execute
from railquake.master.scenario import Scenario, load, to_toml
from railquake.models import random_vibration as rv

ROOT = Path(__file__).resolve().parent.parent
CARBODY = [f"{car}_carbody_{d}_acc" for car in ("motor", "trailer")
           for d in ("vertical", "lateral")]


@pytest.fixture(scope="module")
def irregularity_only(tmp_path_factory):
    p = load(ROOT / "scenarios" / "quick.toml").params
    p["seismic"]["enabled"] = False
    p["pem"].update(n_irregularity=16, grid="log")  # the transient, not the grid
    p["run"]["lanes"] = 130  # one batch: the mean lane and 64 pseudo-excitation pairs
    out = tmp_path_factory.mktemp("window") / "irr.h5"
    execute(Scenario(None, to_toml(p), p), "pem", "monolithic", out, workers=1,
            progress=False)
    return out


def _vehicle_channels(f):
    return [n for n in f["raw"].attrs["channels"] if n.startswith(("motor", "trailer"))]


def test_window_is_stored(irregularity_only):
    with h5py.File(irregularity_only, "r") as f:
        t = f["time"]
        assert t.attrs["window_start"] == pytest.approx(0.6)  # fade_in 0.1 + run_in 0.5
        assert t.attrs["window_end"] == pytest.approx(f.attrs["duration"])
        assert f.attrs["window_start"] == t.attrs["window_start"]
        assert "run_in" in f.attrs["window_rule"]
        for n in _vehicle_channels(f):
            assert f[f"channels/{n}"].attrs["t_sd_max"] >= 0.6


def test_sd_max_is_the_steady_response(irregularity_only):
    with h5py.File(irregularity_only, "r") as f:
        t = f["time"][:]
        half = t >= t[-1] / 2
        ratio, ratio_from_0 = {}, {}
        for n in _vehicle_channels(f):
            g = f[f"channels/{n}"]
            ratio[n] = g.attrs["sd_max"] / g["sd"][half].max()
            ratio_from_0[n] = g["sd"][:].max() / g["sd"][half].max()
    assert all(0.999 <= r <= 1.05 for r in ratio.values()), ratio
    # the test can fail: from t = 0 the transient dominates (up to 2x)
    assert max(ratio_from_0.values()) > 1.3, ratio_from_0


def test_carbody_dominant_frequencies_are_the_cars_own(irregularity_only):
    with h5py.File(irregularity_only, "r") as f:
        fh = f["frequency_hz"][:]
        for n in CARBODY:
            g = f[f"channels/{n}"]
            assert 0.7 <= g.attrs["dominant_hz"][0] <= 1.3, (n, g.attrs["dominant_hz"])
        # from t = 0, the lowest grid frequency (0.4 Hz) of the transient wins
        g = f["channels/trailer_carbody_vertical_acc"]
        assert rv.dominant_frequencies(fh, g["psd/total"][:])[0] < 0.5


def test_a_dvf_on_a_frequency_the_grid_holds_twice_does_not_hang_on_round_off():
    """The common grid holds a frequency twice where two sources' bins meet:
    a slope through it is no peak, whichever copy round-off makes larger
    (found comparing the FMUs with the monolithic engine: one listed a DVF
    there, the other not, with the PSD equal to 1e-7)."""
    f = np.array([1.0, 2.0, 3.0, 3.0 * (1 + 1e-12), 4.0, 5.0])
    base = np.array([0.1, 1.0, 0.6, 0.6, 0.3, 0.5])
    for eps in (1e-9, -1e-9):
        s = base.copy()
        s[3] += eps
        assert rv.dominant_frequencies(f, s) == [2.0, 5.0]
