"""The HDF5 results file, written batch by batch (layout: docs/results.md).

While a run is going the file holds raw per-batch data under ``/raw`` and a
``done`` flag per batch; ``finalize`` turns it into the documented statistics
and only then sets the root attribute ``complete = True``.  A run writes to
``<out>.partial`` and renames it to ``--out`` only when it is complete, so a
failing run never damages an existing results file; ``<out>.lock`` keeps a
second run off the same ``--out``.  A file from another scenario, method or
engine is refused by ``--resume``.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
from threadpoolctl import threadpool_limits

from railquake.fmus.build import fmi_layer
from railquake.models import analysis, safety, validity

from .errors import InputError
from .outpath import file_out

VERSION = "0.4.0"  # 0.2: analysis window, safety, validity; 0.3: MCM samples from the
# PSDs on their own harmonics (mcm.sampler), the safety estimates by kind; 0.4: the
# safety channels' pseudo responses at every step (safety.output_every)
VERSIONS = {"0.1.0": "before the analysis window",
            "0.2.0": "MCM samples on the PEM's bins",
            "0.3.0": "the safety estimate at the stored instants only"}  # what it lacks


def run_key(scenario_text: str, method: str, engine: str) -> str:
    """The identity of a run: what it computes, not where (``run.dask`` is
    left out, so a run started on the local pool resumes on a cluster)."""
    h = hashlib.sha256()
    for part in (without_dask(scenario_text), method, engine, VERSION):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def without_dask(text: str) -> str:
    """The scenario text without its ``dask`` key of [run] (or ``run.dask``)."""
    out, table = [], ""
    for line in text.splitlines(keepends=True):
        head = re.match(r"\s*\[\s*([^\]]+?)\s*\]", line)
        if head:
            table = head.group(1)
        if (table == "run" and re.match(r"\s*dask\s*=", line)) or \
                (not table and re.match(r"\s*run\s*\.\s*dask\s*=", line)):
            continue
        out.append(line)
    return "".join(out)


class OutputError(InputError):
    """An --out that cannot be used (a folder, not writable, held by another
    run, or a --resume file that is not ours); exit code 2."""


class ResumeError(OutputError):
    """--resume on a file from a different run or not a results file."""


# ------------------------------------------------------------------ --out
def partial_path(out: Path) -> Path:
    """Where a run writes until it is complete: next to --out (same file
    system, so the final os.replace is atomic)."""
    return out.with_name(out.name + ".partial")


def check_out(out: Path) -> None:
    """Refuse an --out that is not a new path or a railquake results file,
    or whose partial or lock file next to it is not a regular file
    (master.outpath): a run replaces only a results file."""
    file_out(out, out, siblings=(".partial", ".lock"), replaces=REPLACES)


def not_results(path: Path) -> str | None:
    """None for an HDF5 file a railquake run wrote (it carries a run key; of
    any results version, complete or not), else what the file is."""
    try:
        with h5py.File(path, "r") as f:
            ours = "run_key" in f.attrs
    except OSError as e:
        return unreadable(path, e)
    return None if ours else "an HDF5 file without a run key, not a railquake results file"


REPLACES = ("a railquake results file", not_results)  # what check_out lets a run replace


class OutputLock:
    """An exclusive lock on ``<out>.lock`` (fcntl.flock: released by the
    kernel when the process ends, however it ends), so that a second run on
    the same --out is refused instead of deleting the first one's file."""

    def __init__(self, out: Path, what: str | None = None):
        self.path = out.with_name(out.name + ".lock")
        self.what = what or str(out)  # what the lock keeps, for the message
        self.fd = None

    def __enter__(self):
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OutputError(f"--out: cannot create the lock file {self.path}: "
                              f"{e.strerror}") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            raise OutputError(f"another railquake run (pid {other}) is writing "
                              f"{self.what}; wait for it or choose another --out") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, str(os.getpid()).encode(), 0)
        return self

    def __exit__(self, *exc):
        os.unlink(self.path)  # before the unlock: a waiting run then makes a new one
        os.close(self.fd)


def lock_holder(out: Path) -> str | None:
    """The pid in ``<out>.lock`` when a live process holds that lock (a run
    writing ``out``); None when none does (no lock file, or one that a killed
    run left: the kernel released its lock)."""
    path = Path(out).with_name(Path(out).name.removesuffix(".partial") + ".lock")
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except BlockingIOError:
        return os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
    finally:
        os.close(fd)


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def unreadable(path: Path, error: OSError, ours: bool = False) -> str:
    """Why HDF5 could not open a file, as it is: in use by a live run,
    damaged (an HDF5 file that does not open: truncated, overwritten), or
    not an HDF5 file at all.  ``ours``: this process holds its lock."""
    pid = None if ours else lock_holder(path)
    if pid is not None:
        return f"in use: a railquake run (pid {pid}) is writing this file"
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(HDF5_SIGNATURE))
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    if head == HDF5_SIGNATURE:
        return f"damaged: an HDF5 file that does not open (truncated or overwritten; {first})"
    return "not an HDF5 file, so not a railquake results file"


def resume_source(out: Path, key: str) -> Path | None:
    """The file a --resume continues: the partial file, else --out itself
    (copied to the partial file, so --out stays untouched until the end);
    None when there is neither.  Refuses a file of another run."""
    part = partial_path(out)
    src = part if part.exists() else out if out.exists() else None
    if src is None:
        return None
    try:
        with h5py.File(src, "r") as f:
            theirs = f.attrs.get("run_key")
    except OSError as e:
        raise ResumeError(f"--resume: {src} is not a readable HDF5 results file "
                          f"({unreadable(src, e, ours=True)}); rerun without --resume to "
                          "start again") from None
    if theirs is None:
        raise ResumeError(f"--resume: {src} is not a railquake results file; rerun "
                          "without --resume")
    if version(src) != VERSION:
        raise ResumeError(f"--resume: {src} was written by results version "
                          f"{version(src) or 'unknown'} ({VERSIONS.get(version(src), 'another')}"
                          f"), this railquake writes {VERSION}; rerun without --resume")
    if theirs != key:
        raise ResumeError(f"{src} is from a different scenario, method or engine; rerun "
                          "without --resume to overwrite it")
    if src == out:
        shutil.copyfile(out, part)
    return part


def refuse_discarding(out: Path) -> None:
    """A run without --resume makes ``<out>.partial`` anew; refuse it when
    that file holds batches an interrupted run finished (hours, on the
    paper case), so that forgetting --resume loses nothing.  A partial file
    that does not open, or has no finished batch, holds nothing to keep."""
    part = partial_path(out)
    if not part.exists():
        return
    try:
        with h5py.File(part, "r") as f:
            done = f["raw/done"][:] if "run_key" in f.attrs and "raw/done" in f else []
    except OSError:
        return
    if any(done):
        raise OutputError(f"--out: {part} keeps {int(sum(done))} of {len(done)} finished "
                          "batches of an interrupted run; continue it with --resume, or "
                          "delete it to start again")


def version(path: Path) -> str:
    """The results version a file was written by ('' if it has none)."""
    with h5py.File(path, "r") as f:
        return str(f.attrs.get("version", ""))


class ResultsFile:
    """The file a run writes (the partial file next to --out): created new,
    or reopened to resume (``resume``: the caller checked its run key)."""

    def __init__(self, path, plan, scenario, method: str, engine: str, resume: bool):
        self.path = Path(path)
        self.plan = plan
        self.key = run_key(scenario.text, method, engine)
        if resume:
            self.f = h5py.File(self.path, "a")
        else:
            self.f = h5py.File(self.path, "w")
            self._create(scenario, method, engine)

    # ---------------------------------------------------------------- layout
    def _create(self, scenario, method, engine) -> None:
        f, plan = self.f, self.plan
        f.attrs.update(scenario=scenario.text, scenario_name=scenario.name, method=method,
                       engine=engine, version=VERSION, complete=False, run_key=self.key,
                       kappa=plan.kappa, duration=plan.duration, n_samples=plan.n_samples,
                       n_pairs=plan.n_pairs, window_start=plan.window.start,
                       window_end=plan.window.end, window_rule=analysis.WINDOW_RULE)
        # the FMI layer our units ran on (fmus.native), or none without FMUs
        f.attrs["fmi_layer"] = "none" if engine == "monolithic" else fmi_layer().label
        f.attrs["seismic_formulation"] = scenario.params["seismic"]["formulation"]
        # m/s, inf: uniform ground motion (wave passage, docs/assumptions.md A26)
        f.attrs["seismic_apparent_velocity"] = float(
            scenario.params["seismic"]["apparent_velocity"])
        t = f.create_dataset("time", data=plan.time)
        t.attrs.update(units="s", window_start=plan.window.start, window_end=plan.window.end)
        raw = f.create_group("raw")
        raw.attrs["channels"] = plan.names
        raw.attrs["units"] = plan.units
        if plan.n_pairs:  # which source, frequency and bin width each PEM row is
            rows = np.zeros(plan.n_pairs, dtype=[("source", "S12"), ("w", "f8"), ("dw", "f8")])
            for src, (idx, w, dw) in plan.pem_bins.items():
                rows["source"][idx], rows["w"][idx], rows["dw"][idx] = src.encode(), w, dw
            raw.create_dataset("pem_rows", data=rows)
        raw.create_dataset("done", data=np.zeros(len(plan.batches), bool))
        self._batch_log(raw)
        n_ch, n_t = len(plan.names), len(plan.time)
        if plan.n_pairs:
            raw.create_dataset("pem_contrib", (n_ch, plan.n_pairs, n_t), "f8",
                               chunks=(1, min(plan.n_pairs, 64), n_t))
        if plan.basis:  # at their own instants (safety.output_every, from the window on)
            raw.attrs["basis_channels"] = [plan.names[c] for c in plan.basis]
            n_f = len(plan.basis_time)
            bt = raw.create_dataset("basis_time", data=plan.basis_time)
            bt.attrs.update(units="s", solver_steps=plan.basis_every)
            raw.create_dataset("pem_basis", (len(plan.basis), 2 * plan.n_pairs, n_f), "f4",
                               chunks=(1, min(2 * plan.n_pairs, 128), n_f))
            raw.create_dataset("basis_mean", (len(plan.basis), n_f), "f8")
        if plan.n_samples:
            raw.create_dataset("mcm_series", (n_ch, plan.n_samples, n_t), "f4",
                               chunks=(1, min(plan.n_samples, 64), n_t))
            raw.create_dataset("mcm_max", (n_ch, plan.n_samples), "f8")
            raw.create_dataset("mcm_min", (n_ch, plan.n_samples), "f8")
        raw.create_dataset("mean", (n_ch, n_t), "f8")
        raw.create_dataset("mean_max", (n_ch,), "f8")
        raw.create_dataset("mean_min", (n_ch,), "f8")
        f.flush()

    def _batch_log(self, raw) -> None:
        """Per batch: its PEM lanes, MCM samples and the seconds its engine
        run took in the worker (0 until done), for the CPU time of each
        method (docs/results.md)."""
        b = self.plan.batches
        raw.create_dataset("batch_pem_lanes", data=np.array([len(x.pem) for x in b], "i8"))
        raw.create_dataset("batch_samples",
                           data=np.array([x.samples[1] - x.samples[0] for x in b], "i8"))
        raw.create_dataset("batch_seconds", data=np.zeros(len(b)))

    def done_count(self) -> int:
        return int(self.f["raw/done"][:].sum())

    def pending(self) -> list:
        done = self.f["raw/done"][:]
        return [i for i in range(len(self.plan.batches)) if not done[i]]

    def write(self, index: int, out: dict) -> None:
        """Store one finished batch (master.batch.run_batch) and flag it done."""
        raw = self.f["raw"]
        if "mean" in out:
            raw["mean"][:] = out["mean"]
            raw["mean_max"][:] = out["mean_max"]
            raw["mean_min"][:] = out["mean_min"]
        if "basis_mean" in out:
            raw["basis_mean"][:] = out["basis_mean"]
        if "pem" in out:
            a, b = out["pairs"]
            raw["pem_contrib"][:, a:b, :] = out["pem"]
            if "basis" in out:
                raw["pem_basis"][:, 2 * a:2 * b, :] = out["basis"]
        if "mcm" in out:
            a, b = out["samples"]
            raw["mcm_series"][:, a:b, :] = out["mcm"]
            raw["mcm_max"][:, a:b] = out["mcm_max"]
            raw["mcm_min"][:, a:b] = out["mcm_min"]
        if "batch_seconds" in raw:  # (absent in files begun before it existed)
            raw["batch_seconds"][index] = out.get("wall", 0.0)
        raw["done"][index] = True
        self.f.flush()

    # ---------------------------------------------------------------- final
    def finalize(self, threads: int = 1) -> None:
        """Write the statistics models.analysis computes from /raw; the
        Gaussian sampling of the safety criteria (matrix products) with
        ``threads`` BLAS threads (the run's workers, done by now)."""
        f, plan = self.f, self.plan
        raw = f["raw"]
        mean = raw["mean"][:]
        f.require_dataset("frequency_hz", data=plan.freq_hz, shape=plan.freq_hz.shape,
                          dtype="f8").attrs["units"] = "Hz"
        chans = f.require_group("channels")
        for c, (name, unit) in enumerate(zip(plan.names, plan.units)):
            g = chans.require_group(name)
            g.attrs["units"] = unit
            g.attrs["frame"] = plan.frames[c] if plan.frames else "relative"
            _put(g, "mean", mean[c])
            g.attrs["mean_max"] = float(raw["mean_max"][c])
            g.attrs["mean_min"] = float(raw["mean_min"][c])
            if plan.n_pairs:
                self._pem_channel(g, c, mean[c])
            if plan.n_samples:
                self._mcm_channel(f.require_group(f"mcm/{name}"), c)
        with threadpool_limits(threads):  # 1.9 x on 2 cores for quick's products
            self._safety()
        self._validity()
        f.attrs["complete"] = True
        f.flush()

    def _safety(self) -> None:
        """/safety/<criterion>: the PEM probability of exceeding the limit in
        the window (models.safety) and, with MCM, the share of samples that do."""
        f, plan = self.f, self.plan
        if not plan.criteria or not (plan.n_pairs or plan.n_samples):
            return
        model = plan.params["safety"]["first_passage"]
        m = plan.window.mask(plan.time)
        w_all, dw_all = np.zeros(plan.n_pairs), np.zeros(plan.n_pairs)
        for rows, w, dw in plan.pem_bins.values():
            w_all[rows], dw_all[rows] = w, dw
        root = f.require_group("safety")
        root.attrs.update(first_passage=model, window_start=plan.window.start,
                          window_end=plan.window.end)
        # the kept instants the Gaussian sampling sees (models.validity.output_step)
        pr = plan.params
        every_min = (int(round(pr["cosim"]["step"] / pr["solver"]["dt"]))
                     if f.attrs["engine"] == "cosim" else 1)
        root.attrs.update(solver_dt=pr["solver"]["dt"], output_every=plan.basis_every,
                          output_every_min=every_min)
        step = plan.basis_every * pr["solver"]["dt"]
        mb = plan.window.mask(plan.basis_time) if plan.basis else None
        for crit in plan.criteria:
            g = root.require_group(crit.name)
            chans = [b.channel for b in crit.barriers]
            idx = [plan.names.index(ch) for ch in chans]
            g.attrs.update(limit=crit.limit, unit=crit.unit, source=crit.source,
                           channels=chans, first_passage=model)
            if plan.n_pairs:
                data = {ch: (f["raw/mean"][c][m], w_all, f["raw/pem_contrib"][c][:, m])
                        for ch, c in zip(chans, idx)}
                g.attrs["p_exceed"] = safety.p_exceed(plan.time[m], data, crit, model)
                for fp in safety.FIRST_PASSAGE:  # both approximations, labelled in the report
                    g.attrs[f"p_exceed_{fp}"] = safety.p_exceed(plan.time[m], data, crit, fp)
                basis = {ch: (f["raw/basis_mean"][plan.basis.index(c)][mb],
                              f["raw/pem_basis"][plan.basis.index(c)][:, mb])
                         for ch, c in zip(chans, idx)}
                pg, se = safety.p_exceed_gauss(basis, crit, time=plan.basis_time[mb],
                                               dw=dw_all)
                g.attrs.update(p_exceed_gauss=pg, p_exceed_gauss_se=se)
                nu0 = max(safety.mean_frequency(w, c) for _, w, c in data.values())
                g.attrs.update(nu0_hz=nu0, peak_loss=safety.sampled_peak_loss(nu0, step))
            if plan.n_samples:
                ext = {ch: (f["raw/mcm_max"][c], f["raw/mcm_min"][c])
                       for ch, c in zip(chans, idx)}
                hit = safety.mcm_exceeded(ext, crit)
                g.attrs["p_exceed_mcm"] = float(hit.mean())
                g.attrs["p_exceed_mcm_se"] = safety.share_error(float(hit.mean()), len(hit))
                g.attrs["n_samples"] = len(hit)

    def _validity(self) -> None:
        """Root attributes ``valid`` and ``validity`` (models.validity)."""
        f = self.f
        stats = {}
        for name, g in f["channels"].items():
            s = stats[name] = {}
            if "max_estimate" in g.attrs:
                s["max_estimate"] = float(g.attrs["max_estimate"])
            if "mcm" in f and name in f["mcm"]:
                s["mcm_max"] = float(f["mcm"][name]["max"][:].max())
        plan = self.plan
        if plan.n_pairs:  # the irregularity grids' estimated error (models.validity)
            m = plan.window.mask(plan.time)
            cbar = np.stack([f["raw/pem_contrib"][c][:, m].mean(axis=1)
                             for c in range(len(plan.names))])
            bins = {src: (w, dw, cbar[:, rows]) for src, (rows, w, dw) in plan.pem_bins.items()}
            for name, e in zip(plan.names, validity.grid_errors(bins)):
                if e is not None and name in stats:
                    stats[name].update(grid_error=e[0], grid_error_source=e[1])
        notes = validity.check(self.plan.params, f.attrs["engine"], stats)
        f.attrs["valid"] = not notes
        f.attrs.create("validity", np.array(notes, dtype=h5py.string_dtype()))

    def _pem_channel(self, g, c: int, mean: np.ndarray) -> None:
        plan = self.plan
        contrib = self.f["raw/pem_contrib"][c]  # (n_pairs, n_t)
        sources = {("combined" if src == "all" else src): (w, dw, contrib[rows])
                   for src, (rows, w, dw) in plan.pem_bins.items()}
        st = analysis.pem_channel(mean, sources, plan.freq_hz, plan.time, plan.window,
                                  plan.kappa, g.attrs["mean_max"], g.attrs["mean_min"])
        psd_g = g.require_group("psd")
        psd_g.attrs["units"] = f"({g.attrs['units']})^2 s/rad"
        for label, psd in st["psd"].items():
            _put(psd_g, label, psd.astype("f4"))
            _put(g, f"var/{label}", st["var"][label])
        _put(psd_g, "total", st["total"].astype("f4"))
        _put(g, "sd", st["sd"])
        for k, v in st["attrs"].items():
            g.attrs[k] = v

    def _mcm_channel(self, g, c: int) -> None:
        plan = self.plan
        series = self.f["raw/mcm_series"][c].astype("f8")  # (n_samples, n_t)
        st = analysis.mcm_channel(series, self.f["raw/mcm_max"][c], self.f["raw/mcm_min"][c],
                                  plan.time, plan.window)
        g.attrs["units"] = plan.units[c]
        g.attrs["sd_max"] = st.pop("sd_max")
        for k, v in st.items():
            _put(g, k, v)

    def close(self) -> None:
        self.f.close()

    def bytes_to_come(self) -> int:
        """What the run will still write: the raw datasets' full size less
        what is stored of them already (a resumed file has its finished
        batches), and finalize's statistics: per channel a PSD map (f4, the
        report's frequencies by the output instants) per PEM source and their
        total, and a few series (f8) per instant; 5 % and 1 MB on top."""
        plan, sizes = self.plan, []

        def visit(_name, obj):
            if isinstance(obj, h5py.Dataset):
                sizes.append(max(0, obj.size * obj.dtype.itemsize - obj.id.get_storage_size()))

        self.f["raw"].visititems(visit)
        n_ch, n_t = len(plan.names), len(plan.time)
        labels = len(plan.pem_bins) if plan.n_pairs else 0
        maps = (labels + 1) * len(plan.freq_hz) * 4 if labels else 0
        final = n_ch * n_t * (maps + (labels + 16) * 8)
        return int(1.05 * (sum(sizes) + final)) + 2**20

    def check_space(self) -> int:
        """Refuse, before any batch runs, a file system without room for the
        results (a run that fills the disk fails at its end, after the work,
        and HDF5 does not recover from a failed write); else the bytes the
        run will still write."""
        need = self.bytes_to_come()
        free = shutil.disk_usage(self.path.parent).free
        if free < need:
            out = self.path.with_name(self.path.name.removesuffix(".partial"))
            raise OutputError(f"--out {out}: its file system has {free / 2**20:.0f} MB free, "
                              f"the results need about {need / 2**20:.0f} MB; free some space "
                              "or choose another --out")
        return need

    def close_failed(self) -> None:
        """Close after a failure, which may be the file's own (the disk full):
        a close whose flush fails raises, so it is tried again, and the
        caller goes on to remove a partial file without finished batches and
        to print its one line (the file is remembered: _UNCLEAN)."""
        for attempt in range(3):
            try:
                self.f.close()
                return
            except Exception:  # noqa: BLE001 - HDF5's errors on a failed flush vary
                if attempt == 0:
                    _UNCLEAN.append(self.path)


# Files whose close failed in this process (close_failed): freeing their
# objects crashes HDF5, so master.cli.entry ends such a process without
# Python's final clean-up (measured: a segmentation fault after the one
# line, on a tmpfs filled mid-run).
_UNCLEAN: list = []


def left_unclean() -> bool:
    """Whether an HDF5 file's close failed in this process."""
    return bool(_UNCLEAN)


def _put(group, name: str, data) -> None:
    if name in group:
        del group[name]
    group.create_dataset(name, data=data)

