"""The running-safety estimate sees a response only at the instants its
pseudo responses were kept (safety.output_every solver steps apart; by
default as often as MCM's extremes, whatever run.output_every): the loss of a crest between them,
1 - cos(pi nu0 dt) at worst (models.safety.sampled_peak_loss), with nu0 the
channel's mean frequency from the PEM bins (models.safety.mean_frequency),
checked against closed forms (a flat band's second moment; a sinusoid's
crest sampled at every offset) and against a narrow-band Gaussian process
sampled finely and coarsely; the note (models.validity.output_step) fires
where the loss is real and not where it is not, and the summary and the
report print it."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from railquake.master import report
from railquake.master.run import execute
from railquake.master.scenario import Scenario, load, to_toml
from railquake.master.summary import safety_lines, safety_rows
from railquake.models import safety, validity
from railquake.models.safety import Barrier, Criterion

DATA = Path(__file__).resolve().parent / "data"


def test_mean_frequency_is_the_second_moments_closed_form():
    # one bin: its own frequency, at any weight over the instants
    assert np.isclose(safety.mean_frequency(np.array([2 * np.pi * 45.0]),
                                            np.array([[1.0, 3.0, 0.5]])), 45.0, rtol=1e-14)
    # a flat band [f1, f2] (midpoint bins): nu0^2 = (f1^2 + f1 f2 + f2^2) / 3
    f1, f2, n = 10.0, 50.0, 2000
    f = f1 + (np.arange(n) + 0.5) * (f2 - f1) / n
    got = safety.mean_frequency(2 * np.pi * f, np.ones((n, 4)))
    assert np.isclose(got, np.sqrt((f1 * f1 + f1 * f2 + f2 * f2) / 3), rtol=1e-6)
    assert safety.mean_frequency(2 * np.pi * f, np.zeros((n, 4))) == 0.0


def test_a_sinusoids_crest_sampled_at_every_offset():
    """The worst sampled crest of cos(2 pi f t) over the instants' offset is
    1 - cos(pi f dt) of it; the mean, 1 - sin(x) / x (x = pi f dt), is what a
    random offset loses on one crest."""
    for f, dt in ((45.0, 0.005), (45.0, 0.001), (1.5, 0.005), (90.0, 0.005)):
        offsets = np.linspace(0.0, dt, 20001)[:-1]
        k = np.arange(-int(1 / (f * dt)) - 2, int(1 / (f * dt)) + 3)
        t = offsets[:, None] + k[None, :] * dt
        near = np.abs(t) <= 0.5 / f  # the instants of this crest's half period around it
        seen = np.where(near, np.cos(2 * np.pi * f * t), -np.inf).max(axis=1)
        x = np.pi * f * dt
        assert np.isclose(1 - seen.min(), safety.sampled_peak_loss(f, dt), rtol=1e-6), (f, dt)
        assert np.isclose(1 - seen.mean(), 1 - np.sin(x) / x, rtol=1e-4), (f, dt)
    assert safety.sampled_peak_loss(100.0, 0.005) == 1.0  # at Nyquist: the crest may be missed


def narrow_band(t: np.ndarray, f_lo=43.0, f_hi=47.0, n=41) -> tuple:
    """Pseudo responses of a stationary narrow-band Gaussian process of unit
    variance (flat PSD on [f_lo, f_hi] Hz, n bins) at the instants t: the
    basis (2 n, n_t) of models.safety.p_exceed_gauss, and (w, contributions)."""
    w = 2 * np.pi * np.linspace(f_lo, f_hi, n)
    a = np.sqrt(np.full(n, 1.0 / n))[:, None]
    basis = np.concatenate([a * np.cos(w[:, None] * t), a * np.sin(w[:, None] * t)])
    return basis, w, np.full((n, len(t)), 1.0 / n)


def test_a_narrow_band_process_sampled_coarsely_loses_what_the_bound_says():
    """Paths of a 43-47 Hz Gaussian process on 0.1 ms instants (the
    continuous reference) and on every k-th of them: each path's sampled
    maximum is below its continuous one by at most the bound at the band's
    top frequency, on average by less than the bound at nu0; the sampled
    exceedance probability of a 3-sigma barrier is low at 5 ms, where the
    note fires, and the loss is under the 2 % at 1 ms, where it does not."""
    dt_fine, duration = 1e-4, 0.5
    t = np.linspace(0.0, duration, int(round(duration / dt_fine)) + 1)
    basis, w, contrib = narrow_band(t)
    nu0 = safety.mean_frequency(w, contrib)
    assert 43.0 < nu0 < 47.0
    z = np.random.default_rng(7).standard_normal((basis.shape[0], 2000))
    x = basis.T @ z  # (n_t, paths)
    top = x.max(axis=0)
    crit = Criterion("x_exceeds", 3.0, "-", "test", (Barrier("x", 3.0, None),))
    p_fine, _ = safety.p_exceed_gauss({"x": (np.zeros(len(t)), basis)}, crit)
    for dt, fires in ((0.005, True), (0.001, False)):
        k = int(round(dt / dt_fine))
        loss = 1 - x[::k].max(axis=0) / top
        assert loss.min() >= 0.0
        assert loss.max() <= safety.sampled_peak_loss(47.0, dt) * (1 + 1e-9), dt
        assert loss.mean() <= safety.sampled_peak_loss(nu0, dt), dt
        note = validity.output_step({"x_exceeds": nu0}, 1e-3, int(round(dt / 1e-3)))
        assert bool(note) is fires, (dt, note)
        # the same draws on the stored instants (p_exceed_gauss's seed): fewer hits
        p_k, _ = safety.p_exceed_gauss({"x": (np.zeros(len(t[::k])), basis[:, ::k])}, crit)
        missed = (p_fine - p_k) * 4000  # paths that exceed between the stored instants only
        if fires:
            assert loss.mean() > validity.OUTPUT_STEP_TOLERANCE
            assert missed > 3 * np.sqrt(missed) and missed > 0.05 * p_fine * 4000, missed
        else:
            assert loss.max() < validity.OUTPUT_STEP_TOLERANCE
            assert 0 <= missed < 0.05 * p_fine * 4000, missed


def test_the_note_names_the_criterion_the_step_and_what_to_set():
    nu0 = {"trailer_wheel_load_reduction": 44.7, "trailer_carbody_vertical_acc": 1.3}
    note = validity.output_step(nu0, 0.001, 5)
    assert len(note) == 1
    loss = safety.sampled_peak_loss(44.7, 0.005)
    for words in ("trailer_wheel_load_reduction", "44.7 Hz", "5 ms", f"{100 * loss:.2g} %",
                  "safety.output_every = 0"):
        assert words in note[0], (words, note)
    assert "carbody" not in note[0]
    assert validity.output_step(nu0, 0.001, 1) == []
    # the co-simulation cannot store finer than its communication step
    assert "safety.output_every = 0 (2 ms" in validity.output_step(nu0, 0.001, 6, 2)[0]
    assert "reduce solver.dt" in validity.output_step(nu0, 0.004, 1)[0]


def tiny(**safety_keys) -> Scenario:
    p = load(DATA / "tiny.toml").params
    p["safety"].update(safety_keys)
    return Scenario(None, to_toml(p), p)


def test_the_summary_and_the_report_print_the_note(tmp_path):
    """tiny.toml with the pseudo responses kept every 4 ms (safety.output_every
    = 2): the note names exactly the criteria whose loss is above 2 %; none
    when the step is fine."""
    out = execute(tiny(output_every=2), "pem", "monolithic", tmp_path / "tiny.h5",
                  workers=1, progress=False)
    with h5py.File(out) as f:
        rows = safety_rows(f)
        section = "\n".join(report._safety_section(f))
    above = [r["criterion"] for r in rows if r["peak_loss"] > validity.OUTPUT_STEP_TOLERANCE]
    below = [r["criterion"] for r in rows if r["peak_loss"] <= validity.OUTPUT_STEP_TOLERANCE]
    assert above and below  # the wheel-on-track band, and the carbody
    notes = [line for line in safety_lines(out) if "note:" in line]
    assert len(notes) == 1 and section.count("**Note:**") == 1, notes
    assert all(n in notes[0] for n in above[:3]) and not any(n in notes[0] for n in below)
    for r in rows:  # the stored loss is the bound at the stored instants
        assert np.isclose(r["peak_loss"], safety.sampled_peak_loss(r["nu0_hz"], 0.004))
    with h5py.File(out, "r+") as f:
        f["safety"].attrs["solver_dt"] = 1e-5  # as if stored every 20 us
    assert not [line for line in safety_lines(out) if "note:" in line]


def test_by_default_the_estimate_sees_every_step_whatever_the_output_step(tmp_path):
    """tiny.toml stores every 2nd step (run.output_every = 2); by default the
    criteria's pseudo responses are kept at every step, bit for bit those of
    a run that stores every step, so the estimates are the same; kept every
    2nd step they differ, and the note asks for safety.output_every = 0."""
    runs = {}
    for name, every, keep in (("default", 2, 0), ("every", 1, 0), ("coarse", 2, 2)):
        p = load(DATA / "tiny.toml").params
        p["run"]["output_every"], p["safety"]["output_every"] = every, keep
        out = execute(Scenario(None, to_toml(p), p), "pem", "monolithic",
                      tmp_path / f"{name}.h5", workers=1, progress=False)
        with h5py.File(out) as f:
            runs[name] = (f["raw/basis_time"][:], f["raw/pem_basis"][:],
                          {r["criterion"]: r["estimate"] for r in safety_rows(f)},
                          [n for n in safety_lines(out) if "note:" in n])
    t_def, b_def, est_def, notes_def = runs["default"]
    t_all, b_all, est_all, notes_all = runs["every"]
    assert np.allclose(np.diff(t_def), 0.002) and np.array_equal(t_def, t_all)
    assert np.array_equal(b_def, b_all) and est_def == est_all
    # tiny's 2 ms solver step is itself coarse for its 45 Hz band: only that is said
    assert notes_def == notes_all and "safety.output_every = 0" not in notes_def[0]
    t_c, b_c, est_c, notes_c = runs["coarse"]
    assert np.allclose(np.diff(t_c), 0.004) and np.array_equal(b_c, b_def[:, :, ::2])
    assert "safety.output_every = 0" in notes_c[0] and est_c != est_def
