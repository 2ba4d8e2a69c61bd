"""The reduced structure (modes below the cutoff + residual shapes at the
contacts, models/reduced.py) against the full FE model it comes from."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from railquake.master.scenario import from_dict
from railquake.models import excitation as ex
from railquake.models.monolithic import Monolithic
from railquake.models.system import System

# The SD check below was measured on the log irregularity grid (A20's
# figures); on the adaptive grid, which puts bins in the wheel-on-track band
# (40-50 Hz) where one residual shape per contact is least accurate, the same
# check gives 3.76 % (wheel-rail vertical force) and 2.61 % (pier top
# vertical): an open accuracy item of the reduction (docs/assumptions.md A20),
# not a tolerance to widen.
SMALL = {"train": {"n_trailers": 0, "n_motor_cars": 1}, "bridge": {"n_spans": 2},
         "approach": {"margin": 5.0},
         "pem": {"n_irregularity": 3, "n_seismic": 3, "grid": "log"}}


@pytest.fixture(scope="module")
def systems():
    out = {}
    for model in ("full", "modal"):
        p = from_dict({**SMALL, "solver": {"structure": model}}).params
        out[model] = System(p)
    return out


def contact_x(sys_):
    """Axle positions with the car on the first span."""
    lay = sys_.full.layout
    return sys_.contacts.x0 + (lay.bridge_start + 8.0 - sys_.contacts.x0[0])


def test_modes_are_mass_normalised_and_below_the_cutoff(systems):
    red = systems["modal"].structure
    cutoff = systems["modal"].p["solver"]["modal_cutoff"]
    assert red.frequencies_hz.max() < cutoff and red.n_modes > 5
    M, C, K = red.matrices(contact_x(systems["modal"]))
    for A in (M, C, K):
        assert np.allclose(A, A.T, rtol=0, atol=1e-9 * np.abs(A).max())
    assert np.linalg.eigvalsh(K).min() > 0 and np.linalg.eigvalsh(M).min() > 0


def test_static_flexibility_at_the_contacts_is_exact(systems):
    """Modes + residual reproduce the full model's static flexibility at the
    contacts exactly (the residual is K^-1 minus the modal part) for contacts
    within the residual band; beyond it (other bogies) the residual coupling
    is dropped, an error below 1e-3 of the largest flexibility."""
    full, red = systems["full"].full, systems["modal"].structure
    x = contact_x(systems["full"])
    H_full = full.contact_ops(x).L.toarray()  # (2 n_c, n_dof)
    flex_full = H_full @ spla.splu(full.K.tocsc()).solve(H_full.T)
    ops = red.contact_ops(x)
    H = np.vstack([ops.Hz, ops.Hy])
    M, C, K = red.matrices(x)
    flex_red = H @ np.linalg.solve(K, H.T)
    err, scale = np.abs(flex_red - flex_full), np.abs(flex_full).max()
    xc = np.repeat(x, 2)
    near = np.abs(np.tile(xc, 2)[:, None] - np.tile(xc, 2)[None, :]) <= \
        systems["modal"].p["solver"]["residual_band"] - 1.0
    assert err[near].max() <= 1e-9 * scale
    assert err.max() <= 1e-3 * scale


@pytest.mark.parametrize("f_hz,tol", [(5.0, 0.005), (20.0, 0.006), (40.0, 0.02),
                                      (60.0, 0.04)])
def test_receptance_at_a_contact(systems, f_hz, tol):
    """Dynamic receptance of the structure at a wheel contact, against the full
    FE model: the documented accuracy of one residual shape per contact
    (docs/assumptions.md A20, measured on this 2-span case: 0.3 % at 20 Hz,
    1.2 % at 40 Hz, 2.7 % at 60 Hz)."""
    full, red = systems["full"].full, systems["modal"].structure
    x = contact_x(systems["full"])
    w = 2 * np.pi * f_hz
    c = 2  # vertical contact of the 2nd axle, left rail
    e = full.contact_ops(x).Hz[c].toarray().ravel()
    A = (full.K - w**2 * full.M + 1j * w * full.C).tocsc()
    r_full = e @ spla.spsolve(A, e.astype(complex))
    M, C, K = red.matrices(x)
    er = red.contact_ops(x).Hz[c]
    r_red = er @ np.linalg.solve(K - w**2 * M + 1j * w * C, er.astype(complex))
    assert abs(r_red - r_full) <= tol * abs(r_full)


@pytest.mark.slow
def test_pem_sd_of_the_report_channels(systems):
    """PEM SDs over a short run (0.8 s, the car entering the bridge), every
    source: the carbody and bridge channels within 2 % and every channel
    within 3 % of the full FE model (measured with the defaults of A20,
    modes below 100 Hz and one residual shape per contact row: at most 1.5 %,
    at the wheel-rail force; docs/assumptions.md A20)."""
    res = {}
    for model, sys_ in systems.items():
        p = sys_.p
        pem, _ = ex.pem_plan(p, sys_.train.speed)
        gen = ex.LaneSet(pem=pem).excitation(p, sys_.train.speed)
        r = Monolithic(sys_).run(gen, np.zeros(len(pem)), out_every=5, t_end=0.8)
        res[model] = (r.names, np.sqrt((r.values[:, :, 0::2] ** 2
                                        + r.values[:, :, 1::2] ** 2).sum(axis=2)))
    names, full = res["full"]
    red = res["modal"][1]
    errs = {n: np.abs(red[i] - full[i]).max() / full[i].max() for i, n in enumerate(names)}
    for n, e in sorted(errs.items(), key=lambda kv: kv[1]):
        print(f"modal vs full PEM SD: {n:36s} {100 * e:6.2f} %")
    for name, err in errs.items():
        tight = "carbody" in name or name.startswith(("girder", "pier"))
        assert err < (0.02 if tight else 0.03), (name, err)


def test_the_reduced_step_solves_the_assembled_system(systems):
    """The monolithic step on a reduced structure (the Schur complement on the
    structure, written in place, models.coupled_solver._ReducedStep) gives the
    same accelerations as the assembled coupled system M + c1 C + c2 K, to
    round-off, for lanes of arbitrary states."""
    mono = Monolithic(systems["modal"])
    assert mono._reduced is not None
    sc, n = mono.scheme, mono.nv + mono.ns
    rng = np.random.default_rng(1)
    for t in (0.31, 0.318):  # two instants: the second reuses the first's rows
        up, vp, f = (rng.standard_normal((n, 3)) for _ in range(3))
        M, C, K, _ = mono.matrices(t)
        ref = np.linalg.solve(M + sc.c1 * C + sc.c2 * K, f - C @ vp - K @ up)
        got = mono._reduced.solve(t, f, up, vp)
        assert np.abs(got - ref).max() <= 1e-10 * np.abs(ref).max()


def test_contact_rows_reused_between_instants_equal_fresh_ones(systems):
    """An instant's contact operators and moving blocks, built from the last
    instant's gathered data (the contacts moved less than an element), equal
    those of a structure that computes them from nothing."""
    sys_ = systems["modal"]
    red, con = sys_.structure, sys_.contacts
    p = sys_.p
    t_a, t_b = 0.3, 0.3 + p["solver"]["dt"]
    red._cache.clear()
    red.contact_ops(con.axle_x(t_a))
    reused = red.contact_ops(con.axle_x(t_b)), red.parts(con.axle_x(t_b), con.speed)
    red._cache.clear()
    red._last = None
    fresh = red.contact_ops(con.axle_x(t_b)), red.parts(con.axle_x(t_b), con.speed)
    for a, b in zip((reused[0].L, reused[0].L1, reused[0].Hz2, *reused[1]),
                    (fresh[0].L, fresh[0].L1, fresh[0].Hz2, *fresh[1])):
        assert np.array_equal(a, b)


def test_sliced_modes_are_the_lowest_eigenpairs(systems):
    """The modes found slice by slice of the spectrum (models.reduced._modes,
    forced here into several slices) are exactly the eigenvalues below the
    cutoff of one shift-invert call for all of them: none missed, none twice."""
    from railquake.models import reduced

    full = systems["modal"].full
    cutoff = systems["modal"].p["solver"]["modal_cutoff"]
    w2, phi = reduced._modes(full, cutoff, None, per_slice=12)
    ref = np.sort(spla.eigsh(full.K.tocsc(), k=len(w2) + 6, M=full.M.tocsc(), sigma=0.0,
                             which="LM")[0])
    ref = ref[ref < (2 * np.pi * cutoff) ** 2]
    # the same values to the eigensolver's accuracy (1e-9 here); the two spans
    # make pairs closer than that, so "none twice" is the M-orthonormality of
    # the modes found (a mode found twice would give a unit off-diagonal)
    assert len(w2) == len(ref) > 24
    assert np.allclose(w2, ref, rtol=1e-7, atol=0)
    G = phi.T @ (full.M @ phi)
    assert np.abs(G - np.eye(len(w2))).max() < 1e-8


# ---------------------------------------------------------------- the cache
def _reduce(sys_, cache_dir, log=None):
    from railquake.models.reduced import ReducedStructure

    s = sys_.p["solver"]
    return ReducedStructure(sys_.full, sys_.full.observation, sys_.axles.n_contacts,
                            s["modal_cutoff"], s["residual_band"], cache_dir, log,
                            s["residual_order"])


@pytest.fixture(scope="module")
def cached(systems, tmp_path_factory):
    """A reduction written into an empty cache folder (its file and arrays)."""
    d = tmp_path_factory.mktemp("reduced_cache")
    red = _reduce(systems["modal"], d)
    return red.cache_file, red


def _same(a, b):
    M1, C1, K1 = a.matrices(contact_x_of(a))
    M2, C2, K2 = b.matrices(contact_x_of(a))
    return all(np.array_equal(x, y) for x, y in ((M1, M2), (C1, C2), (K1, K2))) and \
        np.array_equal(a.PhiP, b.PhiP) and np.array_equal(a.PhiJ, b.PhiJ)


def contact_x_of(red):
    lay = red.layout
    return lay.bridge_start + 8.0 - np.array([0.0, 2.5, 17.5, 20.0])


def test_cache_file_is_arrays_read_without_pickle(cached):
    """The cache holds plain arrays (every member loads with
    allow_pickle=False) and gives back the reduction it stored, bit for bit."""
    path, red = cached
    assert path.suffix == ".npz" and path.exists()
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    again = _reduce_from(path, red)
    assert again.cache_file == path and _same(red, again)


def _reduce_from(path, red, log=None):
    from railquake.models.reduced import ReducedStructure

    p = red.full
    return ReducedStructure(p, p.observation, red.n_rows // 2, _CUT, red.band_m, path.parent,
                            log, red.order)


_CUT = None


@pytest.fixture(autouse=True, scope="module")
def _cutoff(systems):
    global _CUT
    _CUT = systems["modal"].p["solver"]["modal_cutoff"]


def test_an_old_pickle_is_never_read(cached, tmp_path):
    """A pickle in the cache folder under the old name (reduced-<key>.pkl)
    whose unpickling would run code is ignored: no code runs."""
    import pickle

    path, red = cached
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    d = tmp_path / "cache"
    d.mkdir()
    (d / path.with_suffix(".pkl").name).write_bytes(pickle.dumps(Evil()))
    (d / path.name).write_bytes(path.read_bytes())
    again = _reduce_from(d / path.name, red)
    assert not marker.exists() and again.cache_file.suffix == ".npz" and _same(red, again)


@pytest.mark.parametrize("damage", ["truncated", "flipped", "other_key", "not_zip",
                                    "pickled_member"])
def test_a_damaged_entry_is_rebuilt_with_a_notice(cached, tmp_path, damage):
    """A truncated file, a changed array (its recorded SHA-256), one of
    another structure (its key), garbage and an object array are each rebuilt,
    with one line saying why."""
    from railquake.models import reduced

    path, red = cached
    d = tmp_path / "cache"
    d.mkdir()
    bad = d / path.name
    data = path.read_bytes()
    if damage == "truncated":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "not_zip":
        bad.write_bytes(b"\x80\x04garbage")
    else:
        with np.load(path, allow_pickle=False) as z:
            members = {k: z[k] for k in z.files}
        if damage == "flipped":
            members["w2"] = members["w2"].copy()
            members["w2"][0] *= 1.0 + 1e-12
        elif damage == "other_key":
            members["key"] = np.array("0" * 64)
        else:
            members["w2"] = np.array([{"x": 1}], dtype=object)
        np.savez(bad, **members)
        bad = bad if bad.exists() else bad.with_suffix(".npz")
    lines = []
    again = _reduce_from(bad, red, log=lines.append)
    rebuilt = [ln for ln in lines if "rebuilding" in ln]
    assert len(rebuilt) == 1 and str(bad) in rebuilt[0] and "\n" not in rebuilt[0]
    # built again (the eigensolver's start vector is random: the same modes
    # to its accuracy, their signs free)
    assert np.allclose(again.w2, red.w2, rtol=1e-9, atol=0)
    reduced.load(bad, reduced._key(red.full, red.full.observation, _CUT, red.band_m,
                                   red.order))  # the file itself is sound again


def test_a_reduction_read_from_a_folder_since_removed_is_found_again(systems, tmp_path):
    """The process keeps the last structure (models.system).  One whose
    reduction was read from a unit's resources folder (read_dirs) that is
    gone since, the host having freed the unit, is made again from the cache:
    fmus.build copies the kept reduction's file into the next one-lane unit
    it builds, and found none (CI, 2026-12-21: a worker that had run a
    one-lane structure unit in process, then built one)."""
    from railquake.models import system
    from railquake.models.system import StructureSystem

    sys_ = systems["modal"]
    cached_file = sys_.structure.cache_file
    resources = tmp_path / "resources"
    resources.mkdir()
    shutil.copy(cached_file, resources / cached_file.name)
    system._SHARED.clear()
    first = StructureSystem(sys_.p, sys_.axles, read_dirs=(resources,)).structure
    assert first.cache_file == resources / cached_file.name
    shutil.rmtree(resources)
    again = StructureSystem(sys_.p, sys_.axles).structure
    assert again.cache_file == cached_file and again.cache_file.exists()
    assert _same(first, again)
