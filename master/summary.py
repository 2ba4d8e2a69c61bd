"""One table per results file: per channel the extreme mean value, the
largest SD, the Eq. 30 estimates and the dominant frequencies, all taken in
the analysis window (models/analysis.py) the file records."""
from __future__ import annotations

import h5py
import numpy as np

from railquake.models import safety, validity


def summary_rows(path) -> list:
    rows = []
    with h5py.File(path, "r") as f:
        for name in f["raw"].attrs["channels"]:
            g = f["channels"][name]
            a = g.attrs
            row = {"channel": name, "units": a["units"],
                   "mv_max": float(a["mean_max"]), "mv_min": float(a["mean_min"])}
            if "sd" in g:
                row.update(sd_max=float(a["sd_max"]),
                           max_estimate=float(a["max_estimate"]),
                           min_estimate=float(a["min_estimate"]),
                           dvf_hz=[float(x) for x in a["dominant_hz"]])
            if "mcm" in f and name in f["mcm"]:
                m = f["mcm"][name]
                row.update(mcm_max=float(np.max(m["max"][:])),
                           mcm_min=float(np.min(m["min"][:])),
                           mcm_sd_max=float(m.attrs["sd_max"]) if "sd_max" in m.attrs
                           else float(np.max(m["sd"][:])))
            rows.append(row)
    return rows


def _ground_motion(c: float) -> str:
    """The ground motion a file was run with (seismic.apparent_velocity)."""
    if not np.isfinite(c):
        return "uniform ground motion"
    return f"wave passage at {c:g} m/s"


def print_summary(path, wall: float | None = None) -> None:
    rows = summary_rows(path)
    with h5py.File(path, "r") as f:
        a = f.attrs
        head = (f"{path}: method {a['method']}, engine {a['engine']}, seismic "
                f"formulation {a.get('seismic_formulation', 'paper')}, "
                + _ground_motion(a.get("seismic_apparent_velocity", np.inf)))
        if "window_start" in a:
            head += (f"; statistics over t = {a['window_start']:.3g} .. "
                     f"{a['window_end']:.3g} s (analysis window)")
    if wall is not None:
        head += f", {wall:.1f} s"
    print(head)
    cols = [("channel", 34, "s"), ("units", 8, "s"), ("mv_max", 11, "g"),
            ("mv_min", 11, "g"), ("sd_max", 10, "g"), ("max_estimate", 12, "g"),
            ("min_estimate", 12, "g"), ("mcm_max", 11, "g"), ("mcm_min", 11, "g")]
    print(" ".join(f"{c:>{w}}" if c != "channel" else f"{c:<{w}}" for c, w, _ in cols)
          + "  DVF (Hz)")
    for r in rows:
        cells = []
        for c, w, fmt in cols:
            v = r.get(c, "")
            if v == "":
                cells.append(" " * w)
            elif fmt == "s":
                cells.append(f"{v:<{w}}" if c == "channel" else f"{v:>{w}}")
            else:
                cells.append(f"{v:>{w}.4g}")
        dvf = ", ".join(f"{x:.2f}" for x in r.get("dvf_hz", []))
        print(" ".join(cells) + "  " + dvf)
    for line in batch_time_lines(path) + validity_lines(path) + safety_lines(path):
        print(line)


def batch_times(path) -> dict:
    """Engine seconds of a file's PEM and MCM batches (``/raw/batch_seconds``),
    with what they computed; empty for a file written before it was kept."""
    with h5py.File(path, "r") as f:
        if "raw/batch_seconds" not in f:
            return {}
        sec = f["raw/batch_seconds"][:]
        pem, mcm = f["raw/batch_pem_lanes"][:], f["raw/batch_samples"][:]
        engine = str(f.attrs.get("engine", ""))
    return {"pem": float(sec[pem > 0].sum()), "mcm": float(sec[mcm > 0].sum()),
            "pairs": int(pem.sum() // 2), "samples": int(mcm.sum()), "engine": engine}


def batch_time_lines(path) -> list:
    """The summary's line on the engine time of the batches."""
    t = batch_times(path)
    parts = []
    if t.get("pairs"):
        parts.append(f"PEM {t['pem']:.1f} s for {t['pairs']} pseudo-excitations")
    if t.get("samples"):
        parts.append(f"MCM {t['mcm']:.1f} s for {t['samples']} samples "
                     f"({t['mcm'] / t['samples']:.2f} s per sample)")
    return [f"engine time of the batches: {'; '.join(parts)}"] if parts else []


def validity_notes(f) -> list:
    """The file's validity notes (root attribute ``validity``)."""
    return [str(n) for n in f.attrs.get("validity", []) if str(n)]


def validity_lines(path) -> list:
    with h5py.File(path, "r") as f:
        if "valid" not in f.attrs:
            return []
        notes = validity_notes(f)
    if not notes:
        return ["validity: nothing in the results contradicts the model's assumptions"]
    return ["validity: NOT VALID where noted:"] + [f"  - {n}" for n in notes]


def safety_rows(f) -> list:
    """Per criterion: name, limit, unit, the estimate (Gaussian sampling of
    the PEM pseudo responses, with its sampling error), the first-passage
    approximations with what they are against it (models.safety.kind), the
    MCM share with its error, and the source."""
    if "safety" not in f:
        return []
    rows = []
    for name, g in f["safety"].items():
        a = g.attrs
        get = lambda k: float(a[k]) if k in a else None  # noqa: E731
        est, se = get("p_exceed_gauss"), get("p_exceed_gauss_se")
        fp = {m: get(f"p_exceed_{m}") for m in safety.FIRST_PASSAGE if f"p_exceed_{m}" in a}
        if not fp and "p_exceed" in a:  # a file written before both were kept
            fp = {str(a.get("first_passage", "first passage")): get("p_exceed")}
        mcm = get("p_exceed_mcm")
        mcm_se = get("p_exceed_mcm_se")
        if mcm is not None and mcm_se is None:
            mcm_se = safety.share_error(mcm, int(a["n_samples"]))
        rows.append({"criterion": name, "limit": float(a["limit"]), "unit": str(a["unit"]),
                     "estimate": est, "estimate_se": se,
                     "first_passage": {m: (p, safety.kind(p, est, se)) for m, p in fp.items()},
                     "p_exceed": get("p_exceed"), "p_exceed_gauss": est,
                     "p_exceed_mcm": mcm, "p_exceed_mcm_se": mcm_se,
                     "n_samples": int(a["n_samples"]) if "n_samples" in a else 0,
                     "source": str(a["source"]), "nu0_hz": get("nu0_hz"),
                     "peak_loss": get("peak_loss")})
    return rows


def safety_notes(f) -> list:
    """The note on the output step (models.validity.output_step) when the
    crests of a criterion's channels may fall between the kept instants
    the Gaussian sampling sees; none for a file written before nu0 was kept."""
    if "safety" not in f or "output_every" not in f["safety"].attrs:
        return []
    a = f["safety"].attrs
    nu0 = {r["criterion"]: r["nu0_hz"] for r in safety_rows(f) if r["nu0_hz"] is not None}
    return validity.output_step(nu0, float(a["solver_dt"]), int(a["output_every"]),
                                int(a["output_every_min"]))


SAFETY_HEAD = ("running safety: probability of exceeding each limit at least once in the "
               "analysis window.  Estimate: Gaussian sampling of the PEM pseudo responses "
               "(right for the linear Gaussian response, +- its sampling error); first "
               "passage: approximations, labelled against it; MCM: share of samples "
               "(the independent check)")


def safety_cells(r: dict) -> tuple:
    """(estimate, approximations, MCM) as text."""
    est = ("estimate n/a" if r["estimate"] is None
           else f"estimate {r['estimate']:.3f} +- {r['estimate_se']:.3f}")
    fp = "; ".join(f"{m.capitalize()} {p:.3f} ({k})" for m, (p, k) in
                   r["first_passage"].items())
    mcm = ("" if r["p_exceed_mcm"] is None else
           f"MCM {r['p_exceed_mcm']:.3f} +- {r['p_exceed_mcm_se']:.3f} "
           f"({r['n_samples']} samples)")
    return est, fp, mcm


def safety_lines(path) -> list:
    with h5py.File(path, "r") as f:
        rows, notes = safety_rows(f), safety_notes(f)
    if not rows:
        return []
    out = [SAFETY_HEAD]
    for r in rows:
        est, fp, mcm = safety_cells(r)
        out.append(f"  {r['criterion']:<36} limit {r['limit']:.4g} {r['unit']:<6} {est}"
                   + (f" | {mcm}" if mcm else "") + (f" | {fp}" if fp else ""))
    return out + [f"  note: {n}" for n in notes]
