"""Where a run's own answer says the model does not hold, in words a user
understands; stored as the root attributes ``valid`` and ``validity``
(docs/results.md) and shown by the summary and the report.

* **Wheel unloading.** The linear model keeps every wheel on the rail.  A
  wheel-load decrement (P0 - P) / P0 reaching 1 means the vertical wheel
  force reaches zero: the wheel would lift, which the model cannot follow,
  so the responses beyond that are not valid.  Checked on the Eq. 30
  maximum (PEM) and on the MCM samples' maxima.
* **Time resolution.** Newmark's average acceleration rule shortens no
  period but lengthens it by about (pi^2 / 12) (dt / T)^2 (Bathe 1996,
  Sec. 9.4): below 10 steps per period of the highest excitation frequency
  (seismic.f_max, and v * irregularity.wavenumber_max for the track) the
  error passes 1 % and the response there is under-resolved.  In the
  co-simulation the units exchange their coupling forces once per
  cosim.step, which is checked the same way.
* **Seismic frequency grid.** An even (``pem.seismic_grid = "linear"``)
  grid whose bins are wider than the half-power bandwidth 2 zeta f of a
  structure mode the ground excites (models.modes.seismic_resonances)
  misestimates that mode's response: for a resonance of that width the
  sum over bins is off by up to 9 % of its variance when the bin is as
  wide as the bandwidth, and by more for wider bins (the issue-12 case:
  2.5 Hz bins, 0.4 Hz bandwidth, SDs 23-32 % low).  The cars' modes on
  rigid track are not checked: their 0.4 Hz sway modes are narrower than
  the 200 bins that are converged (docs/verification.md), so they carry
  little of the response.
* **Output step of the running-safety estimate.**  The Gaussian sampling
  of the pseudo responses (models.safety.p_exceed_gauss) sees a response
  only at the instants they were kept, safety.output_every solver steps
  apart (by default as often as MCM's extremes); a crest between two of
  them is missed.  Per criterion the loss of a crest
  is taken from the channel's mean frequency nu0 (models.safety.
  mean_frequency, from the PEM bins): a sinusoid of frequency nu0 sampled
  dt apart loses at worst 1 - cos(pi nu0 dt) of its crest
  (models.safety.sampled_peak_loss).  Above the same 2 % as the grids the
  summary and the report say which criterion, by how much, and what to set
  (``output_step``); it is a note on that estimate, not on the model, so
  it does not make a file not valid.
* **Irregularity frequency grid.** Fired by the estimated error of a
  channel's variance, not by the bins' widths: the PEM variance of a
  source is a midpoint sum S_h over its bins, which are even (spacing h)
  in some variable (Omega, ln Omega, or the adaptive grid's stretched
  variable), so the window-mean contributions c_j are the integrand's
  values at even spacing times h.  Every other bin is the same rule with
  spacing 2 h, two of them (the even and the odd bins, 2 sum c_2i and
  2 sum c_2i+1), each at |D| / 2 from S_h, D their difference.  The
  midpoint rule's error falls as h^2 where the integrand is resolved, so
  Richardson's estimate of the error of S_h is |S_h - S_2h| / (2^2 - 1)
  = |D| / 6 (grid_error; GRID_ORDER; D less the offset of the two rules
  where the integrand slopes across the band).  Where the integrand is
  not resolved the estimate is a size, not a bound: by Poisson's summation
  the sum takes the integrand's part at the lag 2 pi / h (in the grid's
  variable; the ripple of the axles' interference, e^{i Omega tau}, tau a
  distance between axles, is such a part) for part of the integral, and
  the half grids see the lags down to half that, not that one; so a grid
  whose error comes from lags the half grids resolve is noted, one whose
  error comes from a lag between the two may not be, and which channel is
  worst is rough (docs/verification.md, measured against converged runs).
  A channel whose estimated error is above GRID_TOLERANCE of its
  window-mean variance (all sources) gets the note, with the source and
  the size.
"""
from __future__ import annotations

import numpy as np

from .excitation.grids import common_time_grid, structure_resonances
from .parameters import GROUND_SOURCES, TRACK_SOURCES
from .safety import sampled_peak_loss

STEPS_PER_PERIOD = 10
GRID_TOLERANCE = 0.02  # estimated error of a channel's variance that gets a note
GRID_ORDER = 2  # the midpoint rule's order: its error falls as h^2 on a resolved integrand
OUTPUT_STEP_TOLERANCE = GRID_TOLERANCE  # loss of a crest between kept instants


def excitation_top_hz(p: dict) -> list:
    """(frequency Hz, what) of the highest frequency of each enabled source."""
    out = []
    if p["irregularity"]["enabled"]:
        v = p["train"]["speed_kmh"] / 3.6
        out.append((v * p["irregularity"]["wavenumber_max"],
                    "the track irregularities (v x irregularity.wavenumber_max)"))
    if p["seismic"]["enabled"]:
        out.append((p["seismic"]["f_max"], "the earthquake (seismic.f_max)"))
    return out


def resolution(p: dict, engine: str) -> list:
    steps = [("solver.dt", p["solver"]["dt"])]
    if engine == "cosim" and p["cosim"]["step"] > p["solver"]["dt"]:
        steps.append(("cosim.step", p["cosim"]["step"]))
    notes = []
    for key, h in steps:
        for f, what in excitation_top_hz(p):
            n = 1.0 / (f * h)
            if n < STEPS_PER_PERIOD:
                notes.append(f"time step too coarse: {key} = {h:g} s gives {n:.1f} steps per "
                             f"period of the {f:.3g} Hz of {what}, fewer than "
                             f"{STEPS_PER_PERIOD}; responses near that frequency are "
                             f"under-resolved: reduce {key}")
    return notes


def seismic_grid(p: dict) -> list:
    """A linear ground-motion grid coarser than a structure mode's
    half-power bandwidth (the paper's combined form: its common grid)."""
    pem, sm = p["pem"], p["seismic"]
    if (not sm["enabled"] or not set(pem["sources"]) & set(GROUND_SOURCES)
            or (pem["combine"] != "paper" and pem["seismic_grid"] != "linear")):
        return []
    if pem["combine"] == "paper":  # its common grid, whatever pem.seismic_grid says
        key, other = "pem.n_irregularity", 'pem.combine = "independent"'
        w, dw = common_time_grid(p, p["train"]["speed_kmh"] / 3.6)
        band = (w[-1] + dw[-1] / 2 - (w[0] - dw[0] / 2)) / (2 * np.pi)
    else:
        key, other, band = "pem.n_seismic", 'pem.seismic_grid = "adaptive"', sm["f_max"]
    n = pem[key.split(".")[1]]
    width = band / n
    coarse = sorted((2 * z * f, f) for f, z in structure_resonances(p) if width > 2 * z * f)
    if not coarse:
        return []
    bw, f = coarse[0]
    more = f" (and {len(coarse) - 1} more)" if len(coarse) > 1 else ""
    return [f"seismic grid too coarse: {key} = {n} gives {width:.4g} Hz bins, wider than "
            f"the {bw:.4g} Hz half-power bandwidth of the {f:.3g} Hz structure mode the "
            f"ground excites{more}; its response is misestimated (by up to 9 % of its "
            f"variance at equal widths, more for wider bins): use {key} >= "
            f"{int(np.ceil(band / bw))} or {other}"]


def grid_error(contrib: np.ndarray) -> np.ndarray:
    """Estimated error of the sum over the last axis of ``contrib`` (the
    window-mean variance contributions of one source's bins, in bin order,
    the bins even in their grid's variable): Richardson's |S_h - S_2h| /
    (2^GRID_ORDER - 1) = |D| / (2 (2^GRID_ORDER - 1)), with
    D = 2 sum c_2i - 2 sum c_2i+1 + (c_last - c_0) n / (n - 1) the
    difference of the two rules of every other bin less the bias of their
    offset for an integrand that slopes across the band (D = 0 for an
    integrand linear in the grid's variable; an odd last bin is left out)."""
    c = np.asarray(contrib, float)
    n = c.shape[-1] - c.shape[-1] % 2
    if n < 4:
        return np.abs(c).sum(axis=-1)  # too few bins to tell: all of it is in doubt
    c = c[..., :n]
    d = (2 * c[..., 0::2].sum(axis=-1) - 2 * c[..., 1::2].sum(axis=-1)
         + (c[..., -1] - c[..., 0]) * n / (n - 1))
    return np.abs(d) / (2 * (2 ** GRID_ORDER - 1))


def grid_errors(sources: dict) -> list:
    """Per channel: (estimated relative error of its window-mean variance,
    the track source most of it comes from), or None where it has no
    variance; [] without track sources.  sources: source -> (w rad/s, dw
    rad/s, window-mean contributions (n_channels, n_bins)), every PEM source
    of the run (the others count in the variance)."""
    track = {s: v for s, v in sources.items() if s in TRACK_SOURCES}
    if not track:
        return []
    total = sum(np.asarray(c, float).sum(axis=-1) for _, _, c in sources.values())
    err = {s: grid_error(c) for s, (_, _, c) in track.items()}
    est = sum(err.values())
    out = []
    for i in range(len(total)):
        if total[i] <= 0:
            out.append(None)
            continue
        worst = max(err, key=lambda s: err[s][i])
        out.append((float(est[i] / total[i]), worst))
    return out


def irregularity_grid(p: dict, stats: dict) -> list:
    """Channels whose variance's estimated grid error (stats[name]
    ["grid_error"], relative, from grid_errors) is above GRID_TOLERANCE: the
    three largest estimates, with the source each comes from."""
    bad = sorted(((s["grid_error"], name, s.get("grid_error_source", ""))
                  for name, s in stats.items()
                  if s.get("grid_error", 0.0) > GRID_TOLERANCE), reverse=True)
    if not bad:
        return []
    pem = p["pem"]
    worst = ", ".join(f"{name} by about {100 * e:.2g} % ({src} bins)" for e, name, src in bad[:3])
    more = f" and {len(bad) - 3} more channels above {100 * GRID_TOLERANCE:g} %" \
        if len(bad) > 3 else ""
    better = ' or set pem.grid = "adaptive"' if pem["grid"] != "adaptive" else ""
    return [f"irregularity grid too coarse (pem.n_irregularity = {pem['n_irregularity']}, "
            f"pem.grid = \"{pem['grid']}\"): the estimated error of the variance of {worst}"
            f"{more}; the estimate is rough per channel (docs/verification.md): raise "
            f"pem.n_irregularity{better}"]


def output_step(nu0_hz: dict, solver_dt: float, every: int, every_min: int = 1) -> list:
    """The note on the running-safety estimate when the crests of a
    criterion's channels may fall between the kept instants: nu0_hz
    {criterion: mean frequency (Hz)}, the instants ``every`` steps of
    ``solver_dt`` apart, ``every_min`` the smallest safety.output_every the
    engine allows.  The three largest losses, one line; [] if none is above
    OUTPUT_STEP_TOLERANCE."""
    dt = every * solver_dt
    bad = sorted(((sampled_peak_loss(f, dt), name, f) for name, f in nu0_hz.items()
                  if sampled_peak_loss(f, dt) > OUTPUT_STEP_TOLERANCE), reverse=True)
    if not bad:
        return []
    worst = ", ".join(f"{name} (nu0 = {f:.3g} Hz: up to {100 * loss:.2g} % low)"
                      for loss, name, f in bad[:3])
    more = f" and {len(bad) - 3} more criteria" if len(bad) > 3 else ""
    fine = every_min * solver_dt
    then = max(sampled_peak_loss(f, fine) for _, _, f in bad)
    fix = (f"set safety.output_every = 0 ({1e3 * fine:.3g} ms: up to "
           f"{100 * then:.2g} %)" if every_min < every else "")
    if then > OUTPUT_STEP_TOLERANCE:
        fix += (" and " if fix else "") + "reduce solver.dt"
    return [f"output step too coarse for the running-safety estimate: the kept instants "
            f"are {1e3 * dt:.3g} ms apart (safety.output_every = {every}), and the crests of "
            f"{worst}{more} can fall between them (1 - cos(pi nu0 dt), a sinusoid's at "
            f"worst), so the Gaussian-sampling estimate may be low there; {fix}"]


def unloading(stats: dict) -> list:
    """stats: channel -> {"max_estimate": ..., "mcm_max": ...} (either may be
    missing) for the wheel-load decrement channels."""
    notes = []
    for name, s in stats.items():
        if not name.endswith("wheel_load_decrement"):
            continue
        for key, what in (("max_estimate", "its Eq. 30 maximum"),
                          ("mcm_max", "the largest MCM sample")):
            v = s.get(key)
            if v is not None and np.isfinite(v) and v >= 1.0:
                notes.append(f"wheel lift: {name} reaches {v:.3g} ({what}), so the "
                             "vertical wheel force reaches zero and the wheel would leave "
                             "the rail; the model keeps every wheel on the rail, so its "
                             "results are not valid there")
                break
    return notes


def check(p: dict, engine: str, stats: dict) -> list:
    """All notes (empty: nothing contradicts the model's assumptions)."""
    return (resolution(p, engine) + seismic_grid(p) + irregularity_grid(p, stats)
            + unloading(stats))
