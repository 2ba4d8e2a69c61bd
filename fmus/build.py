"""Build the three units into FMI 2.0 co-simulation FMUs with pythonfmu.

Each FMU carries the ``railquake.models`` and ``railquake.fmus`` packages,
a small JSON file with its lane count, the vehicle variant and the scenario
its variables and start values come from, and (the structure unit, with a
modal structure and one lane) the structure's modal reduction for that
scenario, so that instantiating it on a fresh machine takes seconds, not the
minutes of an eigen-solve.

Each carries our compiled FMI layer (fmus.native: values cross by buffer)
in place of pythonfmu's stock binary, or the stock binary where no compiler
is (one line says so); ``railquake_fmu.json`` records which (``fmi_layer``,
read back by ``fmu_layer``).

Built FMUs are kept in a cache (``~/.cache/railquake/fmus``, or
``$RAILQUAKE_CACHE/fmus``) under a key of the source code, the resolved
scenario text the unit is built with and carries (the master leaves out
``cosim.vehicle_fmu``, which no unit reads), the lane count, the variant
and the FMI layer (its C source, compiler and Python ABI), so a stale FMU
is never reused and ``railquake run`` and ``railquake build-fmus`` share
them; processes that
need the same unit at once build it once (a lock file beside it).  ``railquake
build-fmus`` (master.build_fmus) copies them out.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import tomllib
import zipfile
from contextlib import contextmanager
from pathlib import Path

from pythonfmu import FmuBuilder

from railquake.models.parameters import resolve
from railquake.models.system import CACHE, System

from . import native
from .base import CONFIG, reference_whitespace

ROOT = Path(__file__).resolve().parent.parent
UNITS = {"vehicle": ("railquake_vehicle.py", "TrainVehicle"),
         "structure": ("railquake_structure.py", "SlabTrackBridge"),
         "excitation": ("railquake_excitation.py", "ExcitationGenerator")}


def fmu_cache() -> Path:
    return CACHE / "fmus"


def source_hash() -> str:
    h = hashlib.sha256()
    for pkg in ("models", "fmus"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            h.update(f.relative_to(ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def unit_name(kind: str, variant: str = "ice3_23dof") -> str:
    """The FMU's model name (file name without .fmu)."""
    name = UNITS[kind][1]
    return name if kind != "vehicle" or variant == "ice3_23dof" else f"{name}_{variant}"


def fmi_layer(log=None) -> native.Layer:
    """The FMI layer units built now carry (compiled into the cache if
    needed; the stock binary with a one-line notice where it cannot be)."""
    return native.layer(fmu_cache().parent, log)


def fmu_layer(fmu) -> str:
    """The FMI layer an FMU carries, as its railquake_fmu.json records it."""
    with zipfile.ZipFile(fmu) as z:
        try:
            cfg = json.loads(z.read(f"resources/{CONFIG}"))
        except KeyError:
            return "unknown"
    return cfg.get("fmi_layer", native.STOCK)


def unit_path(kind: str, scenario_text: str, lanes: int, out_dir, variant: str,
              layer: native.Layer | None = None) -> Path:
    """Where the cache keeps the unit: a folder per key."""
    layer = layer or fmi_layer()
    cfg = json.dumps({"lanes": lanes, "scenario": scenario_text, "variant": variant,
                      "fmi_layer": layer.label}, sort_keys=True)
    key = hashlib.sha256((source_hash() + cfg).encode()).hexdigest()[:12]
    return Path(out_dir) / f"{kind}-{variant if kind == 'vehicle' else 'std'}-L{lanes}-{key}" \
        / f"{unit_name(kind, variant)}.fmu"


def build_unit(kind: str, scenario_text: str, lanes: int = 1, out_dir=None,
               variant: str = "ice3_23dof", log=None, key_text: str | None = None) -> Path:
    """Path of the FMU of ``kind`` in the cache ``out_dir`` (default
    fmu_cache()), built now if missing, stale or damaged.  ``key_text``:
    what the cache keys it by where that is not the scenario text it is
    built with (a master that sets some parameters itself, master.user_vehicle
    units_key)."""
    layer = fmi_layer(log)
    dest = unit_path(kind, key_text or scenario_text, lanes, out_dir or fmu_cache(), variant,
                     layer)
    if dest.exists() and check_fmu(dest) is None:
        return dest
    with _one_builder(dest):  # another process may be building it: wait, then look again
        if dest.exists():
            problem = check_fmu(dest)
            if problem is None:
                return dest
            if log:
                log(f"rebuilding {dest}: {problem}")
            dest.unlink()
        elif log:
            log(f"building {dest.name} ({lanes} lane{'s' if lanes > 1 else ''})")
        _build(kind, scenario_text, lanes, variant, dest, log, layer)
    return dest


@contextmanager
def _one_builder(dest: Path):
    """An exclusive lock on ``<unit>.fmu.lock`` beside the unit (fcntl.flock,
    released by the kernel however the builder ends): two runs or test
    workers that need the same unit build it once, and the unit and its
    recorded SHA-256 are always written by the same builder.  The lock file
    stays (removing it could let a third builder lock a new file while the
    second still holds the old one)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(dest.with_name(dest.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _build(kind: str, scenario_text: str, lanes: int, variant: str, dest: Path, log,
           layer: native.Layer) -> None:
    """Build the unit with pythonfmu, with our FMI layer in place of its
    binary, and put it at ``dest`` atomically."""
    script = ROOT / "fmus" / "units" / UNITS[kind][0]
    with tempfile.TemporaryDirectory(prefix="railquake_fmu_") as tmp:
        cfg = Path(tmp) / CONFIG
        cfg.write_text(json.dumps({"lanes": lanes, "scenario": scenario_text,
                                   "variant": variant, "fmi_layer": layer.label,
                                   "python": layer.python}))
        # the class our layer instantiates (pythonfmu writes slavemodule.txt)
        cls = Path(tmp) / "slaveclass.txt"
        cls.write_text(UNITS[kind][1] + "\n")
        # a plain unit (one lane, for other tools) carries the modal reduction;
        # the master's lane units find it in the cache (master.run.prepare_engine)
        extra = _reduced_structure(scenario_text, log) if kind == "structure" \
            and lanes == 1 else []
        built = FmuBuilder.build_FMU(script, dest=Path(tmp) / "out",
                                     project_files=[_bundle(Path(tmp)), cfg, cls, *extra],
                                     canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                                     needsExecutionTool=True)
        part = dest.with_name(dest.name + f".{Path(tmp).name}.part")
        _finish(Path(built), part, layer)
        _digest_path(dest).write_text(_digest(part) + "\n")
        part.replace(dest)  # atomic: a reader sees no file or a whole one


def _reduced_structure(scenario_text: str, log) -> list:
    """The modal reduction of the scenario's structure as a file for the
    unit's resources (built into the cache first if needed); none for the
    full FE structure."""
    p = resolve(tomllib.loads(scenario_text) if scenario_text.strip() else {})
    if p["solver"]["structure"] != "modal":
        return []
    structure = System(p, log).structure
    return [structure.cache_file] if structure.cache_file else []


def _digest_path(fmu: Path) -> Path:
    return fmu.with_name(fmu.name + ".sha256")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_fmu(fmu: Path) -> str | None:
    """Why a cached FMU cannot be used (None if it can): it must be a sound
    zip archive (every member's CRC) whose SHA-256 is the one recorded when
    it was built."""
    try:
        with zipfile.ZipFile(fmu) as z:
            bad = z.testzip()
        if bad is not None:
            return f"member {bad} is corrupt"
    except (zipfile.BadZipFile, OSError) as e:
        return f"not a readable zip archive ({e})"
    rec = _digest_path(fmu)
    if not rec.exists():
        return "no recorded SHA-256"
    if rec.read_text().strip() != _digest(fmu):
        return "its SHA-256 differs from the one recorded at build time"
    return None


def _bundle(tmp: Path) -> Path:
    """The ``railquake`` package as the FMU carries it: models and fmus (the
    master stays out), under the one namespace the installed package has."""
    pkg = tmp / "bundle" / "railquake"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text('"""railquake, as bundled in an FMU."""\n')
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    for sub in ("models", "fmus"):
        shutil.copytree(ROOT / sub, pkg / sub, ignore=skip)
    return pkg


def _finish(built: Path, out: Path, layer: native.Layer) -> None:
    """Copy the FMU pythonfmu built, with the whitespace of string start
    values in its modelDescription as character references (fmus.base) and
    our compiled layer as its binary for this platform."""
    ours = f"binaries/{native.platform_dir()}/"
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                data = reference_whitespace(data.decode("utf-8")).encode("utf-8")
            elif layer.library is not None and info.filename.startswith(ours) \
                    and info.filename.endswith(".so"):
                data = layer.library.read_bytes()
            dst.writestr(info, data, compress_type=info.compress_type)


def build_all(scenario_text: str, lanes: int = 1, out_dir=None,
              variant: str = "ice3_23dof", log=None, kinds=None,
              key_text: str | None = None) -> dict:
    """{kind: path} of the units ``kinds`` (default: all three, in UNITS
    order), each built now if needed (build_unit)."""
    return {kind: build_unit(kind, scenario_text, lanes, out_dir, variant, log, key_text)
            for kind in UNITS if kinds is None or kind in kinds}
