"""The polydisperse cell list and Verlet buffer."""

import itertools
import math

import numpy as np
import pytest
from conftest import dense_foam

from ase_foam.build import morton_order, random_foam, weibull_radii
from ase_foam.geometry import box_of
from ase_foam.neighbors import _MOVED_FIELDS, VerletList, build_half_list, max_pair_excursion


def brute_pairs_within(pos, a, cell, dim, rb):
    shifts = np.array(list(itertools.product([-1, 0, 1], [-1, 0, 1], [-1, 0, 1] if dim == 3 else [0]))) @ cell
    out = set()
    for i, j in itertools.combinations(range(len(a)), 2):
        d = min(np.linalg.norm(pos[i] - pos[j] - sh) for sh in shifts)
        if d < a[i] + a[j] + rb:
            out.add((i, j))
    return out


@pytest.mark.parametrize(
    "dim,tilt,cell_size", [(3, 0.0, None), (2, 0.0, None), (3, 0.07, None), (3, 0.0, 0.25), (3, 0.0, 5.0)]
)
def test_list_is_complete_and_non_redundant(dim, tilt, cell_size):
    atoms = dense_foam(250 if dim == 3 else 80, dim, seed=5, tilt=tilt)
    pos, a = atoms.positions, atoms.arrays["radii"]
    nl = VerletList(skin=0.3, cell_size=cell_size)
    nl.build(pos, a, box_of(atoms))
    i, j = nl.pairs()
    # the larger bubble owns each pair (ties by index)
    assert np.all((a[j] < a[i]) | ((a[j] == a[i]) & (j < i)))
    listed = [tuple(sorted(p)) for p in zip(i.tolist(), j.tolist(), strict=True)]
    assert len(set(listed)) == len(listed)
    assert set(listed) == brute_pairs_within(pos, a, atoms.cell.array, dim, nl.r_buffer)


def test_list_grows_from_an_empty_buffer_without_overflow():
    atoms = dense_foam(250, 3, seed=6)
    box = box_of(atoms)
    offsets, partners, m = build_half_list(
        atoms.positions, atoms.arrays["radii"], box.H, box.Hinv, box.ortho, 3, 0.5, 0.6, np.empty(0, np.int32)
    )
    assert m == offsets[-1] and len(partners) >= m > 150
    assert np.all(np.diff(offsets) >= 0)


def test_equal_radii_ties_are_listed_once():
    atoms = random_foam(100, phi=0.8, dim=3, seed=2, radii=np.full(100, 0.5))
    nl = VerletList()
    nl.build(atoms.positions, atoms.arrays["radii"], box_of(atoms))
    i, j = nl.pairs()
    assert np.all(j < i)
    assert len(set(zip(i.tolist(), j.tolist(), strict=True))) == len(i)


def test_excursion_counts_signed_radius_growth():
    pos = np.zeros((3, 3))
    a = np.ones(3)
    moved = pos.copy()
    moved[0, 0] = 0.1
    grown = a.copy()
    grown[1] += 0.05
    grown[2] -= 0.5  # shrinking cannot cause a new contact
    assert max_pair_excursion(moved, grown, pos, a) == pytest.approx(0.15)
    nan_pos = moved.copy()
    nan_pos[2, 1] = np.nan
    assert max_pair_excursion(nan_pos, grown, pos, a) == np.inf


def test_memory_is_linear_in_n():
    sizes = []
    for n in (2000, 8000):
        atoms = random_foam(n, seed=0)
        nl = VerletList()
        nl.build(atoms.positions, atoms.arrays["radii"], box_of(atoms))
        sizes.append(nl.n_pairs / n)
    assert sizes[1] < 1.2 * sizes[0]


def test_weibull_and_morton_helpers():
    a = weibull_radii(20000, seed=1)
    # Weibull mean lambda * Gamma(1 + 1/k)
    from math import gamma

    assert abs(a.mean() - 0.73 * gamma(1 + 1 / 1.75)) < 0.01
    assert np.all(a > 0)
    frac = np.random.default_rng(0).random((500, 3))
    order = morton_order(frac, 3)
    assert sorted(order.tolist()) == list(range(500))


def test_dropping_bubbles_keeps_a_valid_list_without_a_rebuild():
    """After removals the list is filtered and renumbered in place; the physics equals a fresh build's."""
    from ase_foam import kernels, random_foam
    from ase_foam.geometry import box_of
    from ase_foam.neighbors import VerletList

    atoms = random_foam(600, phi=0.8, seed=12)
    box = box_of(atoms)
    pos = np.ascontiguousarray(atoms.positions)
    radii = atoms.arrays["radii"]
    nl = VerletList(skin=0.2)
    nl.build(pos, radii, box)
    keep = np.ones(len(radii), dtype=bool)
    keep[np.random.default_rng(3).choice(len(radii), 40, replace=False)] = False
    nl.drop(keep)
    fresh = VerletList(skin=0.2)
    fresh.build(pos[keep], radii[keep], box)
    status = np.full(2, -1, dtype=np.int64)
    f_drop, f_fresh = np.zeros((keep.sum(), 3)), np.zeros((keep.sum(), 3))
    args = (np.ascontiguousarray(pos[keep]), radii[keep], box.H, box.Hinv, box.ortho)
    e_drop = kernels.energy_forces(*args, nl.offsets, nl.partners, 1.0, f_drop, status)
    e_fresh = kernels.energy_forces(*args, fresh.offsets, fresh.partners, 1.0, f_fresh, status)
    assert e_drop == pytest.approx(e_fresh, rel=1e-13)
    assert np.allclose(f_drop, f_fresh, atol=1e-14)
    assert nl.ref_positions.shape == (keep.sum(), 3) and not nl.needs_rebuild(pos[keep], radii[keep], box)


def test_the_list_is_the_same_for_any_block_count_and_buffer():
    """The rows are searched in blocks (one thread each) and joined in order: the serial list, bit for bit."""
    atoms = random_foam(3000, phi=0.8, seed=8)
    box = box_of(atoms)
    pos, a = np.ascontiguousarray(atoms.positions), atoms.arrays["radii"]
    args = (pos, a, box.H, box.Hinv, box.ortho, 3, 0.3 * a.mean(), 3 * a.mean())
    o1, p1, m1 = build_half_list(*args, np.empty(0, dtype=np.int32), 1)
    for nblocks in (2, 5, 64):
        for buffer in (0, 100, m1):  # from an empty buffer, one that overflows in the blocks, one that fits
            o, p, m = build_half_list(*args, np.empty(buffer, dtype=np.int32), nblocks)
            assert m == m1 and np.array_equal(o, o1) and np.array_equal(p[:m], p1[:m1])


def test_moved_positions_bounds_the_excursion_and_computes_it_when_the_bound_reaches_the_buffer():
    """The excursion bound (last value + twice sqrt(3) times the largest step component) is never below the exact
    value; where it reaches the buffer the exact value is computed, and only that decides a rebuild."""
    from ase_foam.neighbors import moved_positions

    rng = np.random.default_rng(3)
    n = 50
    ref = rng.uniform(0.0, 10.0, (n, 3))
    a = rng.uniform(0.8, 1.2, n)
    snap = ref.copy()
    e, step = 0.05, 0.02
    snap[:2, 0] += e  # the two largest terms, e each
    before = max_pair_excursion(snap, a, ref, a)
    assert before == pytest.approx(2 * e)
    new = snap.copy()
    new[:2, 0] += step  # both move further out by the largest step, along x
    new[2:] += rng.uniform(-step, step, (n - 2, 3)) / 2
    exact = max_pair_excursion(new, a, ref, a)
    assert exact == pytest.approx(2 * (e + step))
    none = np.empty((0, 3))
    order = np.empty(0, dtype=np.int64)
    z = np.ones(n, dtype=np.int64)
    res = np.empty(_MOVED_FIELDS)
    bound = before + 2 * math.sqrt(3) * step
    for r_buffer, computed in ((2 * e + 1.5 * step, True), (2 * e + 3 * step, True), (bound * (1 + 1e-6), False)):
        s = snap.copy()
        moved_positions(new, s, none, order, a, ref, a, 3, a, a.copy(), z, z.copy(), before, r_buffer, res)
        assert np.array_equal(s, new) and res[0] == 1 and res[1] == 0 and res[6] == 0
        assert bool(res[5]) == computed
        if computed:
            assert res[4] == exact  # a rebuild is decided by res[4] > r_buffer: the exact test's decision
        else:
            assert exact <= res[4] == pytest.approx(bound) and res[4] <= r_buffer


@pytest.mark.parametrize("n", [7, 40_000])  # one block, and the blocks of n_blocks
def test_moved_positions_flags_changes_and_non_finite_positions(n):
    """The flat pass over 3N values: changed iff some value differs (-0.0 equals 0.0), not finite iff an inf or a
    NaN, the copy refilled, and the step bound sqrt(3) max_c |step_c| at or above the largest step."""
    from ase_foam.neighbors import moved_positions, n_blocks

    rng = np.random.default_rng(4)
    ref = rng.uniform(1.0, 10.0, (n, 3))
    a = rng.uniform(0.8, 1.2, n)
    z = np.ones(n, dtype=np.int64)
    none, order = np.empty((0, 3)), np.empty(0, dtype=np.int64)
    res = np.empty(_MOVED_FIELDS)

    def run(new, snap):
        s = snap.copy()
        moved_positions(new, s, none, order, a, ref, a, 3, a, a.copy(), z, z.copy(), 0.0, 1e9, res)
        assert np.array_equal(s, new, equal_nan=True)  # refilled whatever it holds
        return bool(res[0]), bool(res[1]), res[4]

    assert n < 100 or n_blocks(n) > 1
    assert run(ref, ref) == (False, False, 0.0)
    signed = ref.copy()
    signed[n // 2, 1] = -0.0
    zero = signed.copy()
    zero[n // 2, 1] = 0.0
    assert run(signed, zero)[:2] == (False, False)
    for value, flags in (
        (np.nan, (True, True)),
        (np.inf, (True, True)),
        (-np.inf, (True, True)),
        (5e-324, (True, False)),
    ):
        bad = ref.copy()
        bad[n - 1, 2] = value
        assert run(bad, ref)[:2] == flags, value
    new = ref + rng.uniform(-1e-3, 1e-3, (n, 3))
    changed, not_finite, bound = run(new, ref)  # from an excursion of 0: twice the step bound
    largest = math.sqrt(np.max(np.sum((new - ref) ** 2, axis=1)))
    assert changed and not not_finite
    assert 2 * largest <= bound <= 2 * math.sqrt(3) * largest * (1 + 1e-12)
    assert bound == pytest.approx(2 * math.sqrt(3) * np.max(np.abs(new - ref)), rel=1e-15)


BLOCKED_BUILD = """
import numpy as np
from ase_foam import random_foam
from ase_foam.geometry import box_of
from ase_foam.neighbors import build_half_list
base = random_foam(12000, phi=0.75, dim=3, seed=0)
box = box_of(base)
for n in range(4800, 6001, 200):
    pos = np.ascontiguousarray(base.positions[:n])
    radii = base.arrays["radii"][:n].copy()
    args = (pos, radii, box.H, box.Hinv, box.ortho, 3, 0.3 * radii.mean(), 3 * radii.mean())
    o1, p1, m1 = build_half_list(*args, np.empty(0, dtype=np.int32), 1)
    for nblocks in (2, 3):
        for start in (0, 1000):
            o2, p2, m2 = build_half_list(*args, np.empty(start, dtype=np.int32), nblocks)
            assert np.array_equal(o1, o2) and np.array_equal(p1[:m1], p2[:m2]), (n, nblocks, start)
print("ok")
"""


def test_blocked_build_stays_inside_its_buffer(tmp_path):
    """Blocks that outgrow their slices finish serially; the later blocks' entries must still fit when copied.

    Bounds-checked in a subprocess (numba does not check indices otherwise): at these sizes an unchecked
    copy wrote past the end of the partner buffer (found at N = 1e6 as a heap corruption).
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    import ase_foam

    env = dict(
        os.environ,
        NUMBA_BOUNDSCHECK="1",
        NUMBA_CACHE_DIR=str(tmp_path),
        NUMBA_NUM_THREADS="1",
        PYTHONPATH=str(Path(ase_foam.__file__).resolve().parents[1]),
    )
    res = subprocess.run([sys.executable, "-c", BLOCKED_BUILD], env=env, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-2000:]


def test_the_list_and_the_forces_do_not_depend_on_the_cell_size():
    """Each row is in ascending partner order: any cell size gives the same list, and the same forces bit for bit."""
    from ase_foam import kernels

    for dim, n in ((3, 400), (2, 300)):
        atoms = random_foam(n, phi=0.8, dim=dim, seed=4)
        box = box_of(atoms)
        pos = np.ascontiguousarray(atoms.positions)
        radii = atoms.arrays["radii"]
        got = []
        for cell in (None, 1.5, 3.0, 7.0):
            nl = VerletList(skin=0.2, cell_size=None if cell is None else cell * radii.mean())
            nl.build(pos, radii, box)
            rows = [nl.partners[nl.offsets[i] : nl.offsets[i + 1]] for i in range(n)]
            assert all(np.all(np.diff(r) > 0) for r in rows)
            forces = np.zeros((n, 3))
            status = np.full(2, -1, dtype=np.int64)
            e = kernels.energy_forces(
                pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, forces, status
            )
            got.append((nl.offsets.copy(), nl.partners[: nl.n_pairs].copy(), e, forces))
        for offsets, partners, e, forces in got[1:]:
            assert np.array_equal(offsets, got[0][0]) and np.array_equal(partners, got[0][1])
            assert e == got[0][2] and np.array_equal(forces, got[0][3])


@pytest.mark.parametrize("width", [1, 3, 4])
def test_take_and_put_rows_are_fancy_indexing(width):
    from ase_foam.neighbors import put_rows, take_rows

    rng = np.random.default_rng(4)
    src = rng.standard_normal((500, width))
    order = rng.permutation(500)
    out = np.empty_like(src)
    take_rows(src, order, out)
    np.testing.assert_array_equal(out, src[order])
    back = np.empty_like(src)
    put_rows(out, order, back)
    np.testing.assert_array_equal(back, src)


def test_the_l2_size_is_read_from_sysfs_and_defaults_where_it_cannot_be(tmp_path):
    from ase_foam.calculator import l2_cache_bytes

    for name, level, kind, size in [("index0", 1, "Data", "32K"), ("index1", 1, "Instruction", "32K"),
                                    ("index2", 2, "Unified", "512K"), ("index3", 3, "Unified", "32768K")]:  # fmt: skip
        d = tmp_path / name
        d.mkdir()
        (d / "level").write_text(f"{level}\n")
        (d / "type").write_text(f"{kind}\n")
        (d / "size").write_text(f"{size}\n")
    assert l2_cache_bytes(cache_dir=tmp_path) == 512 * 1024
    (tmp_path / "index2" / "size").write_text("2M\n")
    assert l2_cache_bytes(cache_dir=tmp_path) == 2 << 20
    assert l2_cache_bytes(default=123, cache_dir=tmp_path / "none") == 123
    (tmp_path / "index2" / "size").write_text("garbled\n")
    assert l2_cache_bytes(default=7, cache_dir=tmp_path) == 7


def test_excursion_after_moves_bounds_the_exact_excursion_and_is_exact_near_the_buffer():
    """The excursion grown by twice the largest step bounds the exact one; where the bound reaches the buffer the
    exact value comes back (so the rebuilds are those of the exact test), and a NaN step gives inf (a rebuild)."""
    from ase_foam.neighbors import excursion_after_moves

    rng = np.random.default_rng(11)
    ref = rng.uniform(0, 20, (500, 3))
    radii = rng.uniform(0.8, 1.2, 500)
    pos = ref + 1e-3 * rng.standard_normal((500, 3))
    exact0 = max_pair_excursion(pos, radii, ref, radii)
    step = 1e-4 * rng.standard_normal((500, 3))
    moved = pos + step
    max_step2 = float(np.max(np.sum(step**2, axis=1)))
    exact1 = max_pair_excursion(moved, radii, ref, radii)
    far = excursion_after_moves(exact0, max_step2, 1.0, moved, radii, ref, radii)
    assert far == exact0 + 2.0 * np.sqrt(max_step2) and far >= exact1
    near_buffer = exact0 + 2.0 * np.sqrt(max_step2)  # the bound just reaches it: the exact value
    assert excursion_after_moves(exact0, max_step2, near_buffer, moved, radii, ref, radii) == exact1
    assert excursion_after_moves(np.inf, max_step2, 1.0, moved, radii, ref, radii) == exact1
    nan_pos = moved.copy()
    nan_pos[3, 0] = np.nan
    assert excursion_after_moves(exact0, np.nan, 1.0, nan_pos, radii, ref, radii) == np.inf
