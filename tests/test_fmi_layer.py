"""Our units' compiled FMI 2.0 layer (fmus/native): the built units carry it
where a compiler is (so CI runs it, not the fallback), values cross it
exactly, a Python exception in a slave is fmi2Error with the slave's message
and the host carries on, a state blob from elsewhere cannot run code, a unit
loaded into another Python says so in one line, and the stock binary of the
fallback still works."""
from __future__ import annotations

import ctypes
import io
import os
import pickle
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

import pythonfmu
from railquake.fmus import base, native
from railquake.fmus.build import build_unit, fmu_layer
from railquake.master.fmu_unit import FmuUnit
from railquake.master.scenario import from_dict, to_toml

SMALL = {"train": {"n_trailers": 0, "n_motor_cars": 1}, "bridge": {"n_spans": 2},
         "pem": {"n_irregularity": 2, "n_seismic": 2}}
LANES = 110  # the vehicle then has 9240 Real inputs: more than one slice of 8192
STOCK_SO = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" \
    / "libpythonfmu-export.so"
HAVE_COMPILER = native.compiler() is not None and native.platform_dir() is not None \
    and (Path(sysconfig.get_paths()["include"]) / "Python.h").exists()


def _text():
    return to_toml(from_dict(SMALL).params)


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """The vehicle and excitation units as the build makes them here."""
    out = tmp_path_factory.mktemp("fmus")
    return {k: build_unit(k, _text(), LANES, out) for k in ("vehicle", "excitation")}


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    """The same units built with the fallback forced."""
    out = tmp_path_factory.mktemp("fmus_stock")
    mp = pytest.MonkeyPatch()
    mp.setenv(native.ENV, "stock")
    try:
        return {k: build_unit(k, _text(), LANES, out) for k in ("vehicle", "excitation")}
    finally:
        mp.undo()


def _binary(fmu) -> bytes:
    with zipfile.ZipFile(fmu) as z:
        (name,) = [n for n in z.namelist() if n.startswith("binaries/linux64/")]
        return z.read(name)


def test_built_units_carry_the_compiled_layer(compiled):
    """Where a compiler is (this machine, CI), the units' binary is our
    layer, and the FMU says so; no compiler: the stock binary, said too."""
    for fmu in compiled.values():
        recorded = fmu_layer(fmu)
        if not HAVE_COMPILER:
            assert recorded == native.STOCK
            continue
        assert recorded == native.COMPILED + " " + native.key(native.compiler())
        assert _binary(fmu) != STOCK_SO.read_bytes()
        assert b"get_real_into" in _binary(fmu)  # the buffer path's method name
    if HAVE_COMPILER:
        u = FmuUnit(compiled["excitation"], "e")
        try:
            assert u.file.ident == "ExcitationGenerator"
        finally:
            u.close()


def test_fallback_carries_the_stock_binary_and_works(stock, compiled, capsys):
    """RAILQUAKE_FMI_LAYER=stock: pythonfmu's binary, recorded as such, one
    line about it, and the unit gives the same values as with our layer."""
    for fmu in stock.values():
        assert fmu_layer(fmu) == native.STOCK
        assert _binary(fmu) == STOCK_SO.read_bytes()
    native._NOTICED.clear()
    os.environ[native.ENV] = "stock"
    try:
        native.layer(Path("/nonexistent"))
        native.layer(Path("/nonexistent"))
    finally:
        del os.environ[native.ENV]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stock binary" in err[0] and native.ENV in err[0]
    got = {}
    for label, fmus in (("stock", stock), ("compiled", compiled)):
        u = FmuUnit(fmus["excitation"], label)
        try:
            u.set_values({f"mode[{l}]": 2 for l in range(LANES)})  # MCM samples
            u.do("enterInitializationMode")
            u.do("exitInitializationMode")
            out = u.block(u.names("output", "Real"))
            rows = []
            for k in range(3):
                u.do("doStep", 0.01 * k, 0.01)
                rows.append(u.get(out).copy())
            got[label] = np.array(rows)
        finally:
            u.close()
    assert np.abs(got["stock"]).max() > 0  # the samples are not all zero
    assert np.array_equal(got["stock"], got["compiled"])


def _bits(n, rng):
    """n doubles of random bit patterns (NaNs, infinities, subnormals, -0)."""
    x = rng.integers(0, 2**63, n, dtype=np.uint64) * np.uint64(2) \
        + rng.integers(0, 2, n, dtype=np.uint64)
    x[:4] = np.array([0.0, -0.0, np.inf, 5e-324]).view(np.uint64)
    return x.view(np.float64)


def test_a_block_of_values_round_trips_exactly(compiled):
    """Real inputs set in one call, in a shuffled order, read back bit for bit
    in calls of several lengths (0, 1, a slice, all); Integers at their range
    ends."""
    u = FmuUnit(compiled["vehicle"], "v")
    rng = np.random.default_rng(7)
    try:
        names = u.names("input", "Real")
        assert len(names) > 8192  # more than one of the master's slices
        order = rng.permutation(len(names))
        b = u.block([names[i] for i in order])
        vals = _bits(len(names), rng)
        u.set(b, vals)
        back = u.block(names)
        got = u.get(back)
        want = np.empty_like(vals)
        want[order] = vals
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
        for n in (0, 1, 8192):
            part = u.block(names[:n])
            assert np.array_equal(u.get(part).view(np.uint64), want[:n].view(np.uint64))
        ints = [n for n in u.names("parameter", "Integer")]
        vr = (ctypes.c_uint32 * len(ints))(*[u.vars[n].valueReference for n in ints])
        ext = np.resize(np.array([2**31 - 1, -2**31, 0, -1], dtype=np.int32), len(ints))
        u.fmu.setInteger(list(vr), ext.tolist())
        assert u.fmu.getInteger(list(vr)) == ext.tolist()
        # a run of references (it crosses as a slice) past the last Real is
        # an error, not a short read
        last = max(v.valueReference for v in u.variables if v.type == "Real")
        for refs in ([last, last + 1], [last + 1]):
            with pytest.raises(FMICallException):
                u.fmu.getReal(refs)
            with pytest.raises(FMICallException):
                u.fmu.setReal(refs, [0.0] * len(refs))
    finally:
        u.close()


def test_an_exception_in_the_slave_is_fmi2Error_with_its_message(compiled):
    """A slave that raises: fmi2Error (not fatal, not an abort), the slave's
    message through the logger, and the process, the instance's peers and a
    new instance carry on."""
    bad = FmuUnit(compiled["excitation"], "bad")
    good = FmuUnit(compiled["excitation"], "good")
    try:
        # an unreadable scenario: the model's build raises in initialization
        bad.set_values({"scenario": "[train\nspeed_kmh = "})
        with pytest.raises(FMICallException) as e:
            bad.fmu.enterInitializationMode()
        fmi2Error = 3
        if HAVE_COMPILER:
            assert e.value.status == fmi2Error
            assert any("ExcitationGenerator" in m and "TOML" in m for m in bad.messages), \
                bad.messages
        else:
            assert e.value.status in (fmi2Error, 4)
        # a value reference the unit does not have: the buffer path raises
        n_real = sum(v.type == "Real" for v in bad.variables)
        vr = (ctypes.c_uint32 * 1)(n_real + 10**6)
        val = (ctypes.c_double * 1)()
        assert _raw(bad, "fmi2GetReal", vr, 1, val) >= fmi2Error
        if HAVE_COMPILER:
            assert "IndexError" in bad.messages[-1], bad.messages
        good.do("enterInitializationMode")
        good.do("exitInitializationMode")
        good.do("doStep", 0.0, 0.01)
    finally:
        bad.close()
        good.close()
    again = FmuUnit(compiled["excitation"], "again")
    again.close()


def _raw(u, fname, *args) -> int:
    """An FMI function's status without fmpy's exception."""
    return getattr(u.fmu.dll, fname)(u.fmu.component, *args)


class _Payload:
    def __reduce__(self):
        return (Path.touch, (Path(os.environ["RQ_PWNED"]),))


def test_a_state_blob_from_elsewhere_cannot_run_code(compiled, tmp_path, monkeypatch):
    """fmi2DeSerializeFMUstate of a pickle that would create a file when
    unpickled, and of our format with an array of Python objects inside:
    refused (fmi2Error, logged), nothing created; our own blob restores."""
    target = tmp_path / "pwned"
    monkeypatch.setenv("RQ_PWNED", str(target))
    pickled = pickle.dumps({"r": _Payload()})
    arr = io.BytesIO()
    np.save(arr, np.array([_Payload()], dtype=object), allow_pickle=True)
    npz = io.BytesIO()
    np.savez(npz, tree=np.frombuffer(b'{"$a": "a0"}', dtype=np.uint8),
             a0=np.array([_Payload()], dtype=object))
    with_objects = base.STATE_MAGIC + npz.getvalue()
    u = FmuUnit(compiled["excitation"], "e")
    try:
        u.do("enterInitializationMode")
        u.do("exitInitializationMode")
        for blob in (pickled, with_objects):
            with pytest.raises(FMICallException) as e:
                u.fmu.deSerializeFMUstate(blob)
            assert e.value.status == 3 if HAVE_COMPILER else e.value.status >= 3
        assert not target.exists()
        if HAVE_COMPILER:
            assert "not a railquake FMU state" in " ".join(u.messages)
        state = u.fmu.getFMUstate()
        restored = u.fmu.deSerializeFMUstate(u.fmu.serializeFMUstate(state))
        u.fmu.setFMUstate(restored)
    finally:
        u.close()
    with pytest.raises(ValueError):
        base.state_from_bytes(pickled)


def test_state_serialization_keeps_the_tree():
    """The data format: nested tuples, dicts with non-string keys, None,
    flags and arrays of several dtypes come back equal, arrays bit for bit."""
    rng = np.random.default_rng(3)
    st = {"r": rng.normal(size=7), "i": np.arange(3, dtype=np.int64), "s": ["a\nb", ""],
          "phase": "running", "inputs": (True, False),
          "extra": ((1.5, rng.normal(size=(2, 3)), None), {"$x": 1, 7: (0.25, "z")},
                    {"y": np.array([np.nan, -0.0])}, [np.float64(2.0), np.int64(4)])}
    back = base.state_from_bytes(base.state_to_bytes(st))

    def same(a, b):
        if isinstance(a, np.ndarray):
            return a.dtype == b.dtype and a.shape == b.shape and \
                a.tobytes() == b.tobytes()
        if isinstance(a, (tuple, list)):
            return type(a) is type(b) and len(a) == len(b) and all(map(same, a, b))
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        return a == b and type(a) is type(b) or (isinstance(a, np.generic) and a == b)

    assert same(st, back)


def _other_python():
    """A CPython of another minor version on this machine, if any (one that
    runs: a pyenv shim of a version that is not selected does not)."""
    mine = f"{sys.version_info[0]}.{sys.version_info[1]}"
    pyenv = Path.home() / ".pyenv" / "versions"
    for v in ("3.12", "3.13", "3.10", "3.11"):
        if v == mine:
            continue
        found = sorted(pyenv.glob(f"{v}.*/bin/python{v}")) if pyenv.exists() else []
        for exe in [*map(str, found), shutil.which(f"python{v}")]:
            if exe and subprocess.run([exe, "-c", "pass"], capture_output=True).returncode == 0:
                return exe
    return None


HOST = r"""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                          ctypes.c_char_p, ctypes.c_char_p)
lines = []
logger = LOGGER(lambda env, name, status, cat, msg: lines.append((status, msg.decode())))
class CB(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("finished", ctypes.c_void_p), ("env", ctypes.c_void_p)]
cb = CB(logger, None, None, None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
c = lib.fmi2Instantiate(b"x", 1, b"guid", sys.argv[2].encode(), ctypes.byref(cb), 0, 0)
print("NULL" if c is None else "INSTANCE")
for status, msg in lines:
    print(status, msg)
"""


@pytest.mark.skipif(not HAVE_COMPILER, reason="no compiler: the units carry the stock binary")
def test_another_python_gets_one_clear_line_not_a_crash(compiled, tmp_path):
    """The layer loaded into a process of another Python version: NULL from
    fmi2Instantiate and one logged line naming both versions."""
    exe = _other_python()
    if exe is None:
        pytest.skip("no CPython of another version on this machine")
    with zipfile.ZipFile(compiled["excitation"]) as z:
        z.extractall(tmp_path)
    (lib,) = (tmp_path / "binaries" / "linux64").glob("*.so")
    out = subprocess.run([exe, "-c", HOST, str(lib), (tmp_path / "resources").as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    mine = f"{sys.version_info[0]}.{sys.version_info[1]}"
    assert lines[0] == "NULL"
    assert len(lines) == 2, lines
    assert lines[1].startswith("3 ") and f"compiled for CPython {mine}" in lines[1]
