"""Threads: the force loops' blocks depend on N only, so every result is bit-identical for any thread count."""

import numba
import numpy as np
import pytest

from ase_foam import BubbleCalculator, kernels, random_foam
from ase_foam.dynamics import RipeningDynamics
from ase_foam.geometry import box_of
from ase_foam.neighbors import VerletList
from ase_foam.optimize import FIRE
from ase_foam.threads import using_threads

N_BLOCKED = 2 * kernels.BLOCK_ROWS + 500  # the smallest foams that run in two blocks


@pytest.fixture(scope="module")
def big_foam():
    atoms = random_foam(N_BLOCKED, phi=0.8, dim=3, seed=9)
    assert kernels.n_blocks(len(atoms)) == 2
    return atoms


@pytest.fixture(scope="module")
def listed(big_foam):
    box = box_of(big_foam)
    pos = np.ascontiguousarray(big_foam.positions)
    radii = big_foam.arrays["radii"]
    nl = VerletList(skin=0.3)
    nl.build(pos, radii, box)
    return pos, radii, box, nl


def _forces(listed, threads, nblocks=None):
    pos, radii, box, nl = listed
    n = len(radii)
    f = np.zeros((n, 3))
    status = np.full(2, -1, dtype=np.int64)
    args = (pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f, status)
    with using_threads(threads):
        e = kernels.energy_forces(*args) if nblocks is None else kernels.energy_forces_blocks(*args, nblocks)
    return e, f


def _flux(listed, threads, nblocks=None):
    pos, radii, box, nl = listed
    n = len(radii)
    f, q = np.zeros((n, 3)), np.zeros(n)
    status = np.full(2, -1, dtype=np.int64)
    args = (pos, radii, 1.0 / radii, box.H, box.Hinv, box.ortho, 3, nl.offsets, nl.partners, 1.0, f, q, status, 1.0)
    with using_threads(threads):
        e = kernels.forces_flux(*args) if nblocks is None else kernels.forces_flux_blocks(*args, nblocks)
    return e, f, q


def test_block_counts_depend_on_n_only():
    assert kernels.n_blocks(1000) == 1 and kernels.n_blocks(2 * kernels.BLOCK_ROWS - 1) == 1
    assert kernels.n_blocks(4 * kernels.BLOCK_ROWS) == 4
    assert kernels.n_blocks(10**9) == kernels.MAX_BLOCKS


def test_forces_are_bit_identical_on_one_and_two_threads(listed):
    e1, f1 = _forces(listed, 1)
    e2, f2 = _forces(listed, 2)
    assert e1 == e2 and np.array_equal(f1, f2)
    # and the blocks sum what the serial loop sums, to round-off
    e0, f0 = _forces(listed, 1, nblocks=1)
    assert e1 == pytest.approx(e0, rel=1e-13)
    assert np.abs(f1 - f0).max() <= 1e-13 * np.abs(f0).max()
    assert np.abs(f1.sum(axis=0)).max() <= 1e-12 * np.abs(f1).max()  # Newton's third law across blocks


def test_fluxes_are_bit_identical_on_one_and_two_threads(listed):
    e1, f1, q1 = _flux(listed, 1)
    e2, f2, q2 = _flux(listed, 2)
    assert e1 == e2 and np.array_equal(f1, f2) and np.array_equal(q1, q2)
    _, f0, q0 = _flux(listed, 1, nblocks=1)
    assert np.abs(q1 - q0).max() <= 1e-13 * np.abs(q0).max()
    assert abs(q1.sum()) <= 1e-12 * np.abs(q1).sum()  # antisymmetric across blocks too
    for nblocks in (3, 7):  # blocks of any size give the same physics
        _, fb, qb = _flux(listed, 2, nblocks=nblocks)
        assert np.abs(fb - f0).max() <= 1e-13 * np.abs(f0).max()


def _copy(atoms, threads):
    a = atoms.copy()
    a.calc = BubbleCalculator(threads=threads)
    return a


def test_calculator_fire_and_dynamics_do_not_depend_on_threads(big_foam):
    one, two = _copy(big_foam, 1), _copy(big_foam, 2)
    assert np.array_equal(one.get_forces(), two.get_forces())
    FIRE(one).run(fmax=1e-12, steps=60)
    FIRE(two).run(fmax=1e-12, steps=60)
    assert np.array_equal(one.positions, two.positions)
    for a in (one, two):
        RipeningDynamics(a, xi=0.01, dt=1e-3, alpha=0.5, stability="ignore").run(40)
    assert np.array_equal(one.positions, two.positions)
    assert np.array_equal(one.arrays["radii"], two.arrays["radii"])


def test_threads_are_validated():
    with pytest.raises(ValueError, match="threads=0"):
        BubbleCalculator(threads=0)
    with pytest.raises(ValueError, match="pool has"):
        BubbleCalculator(threads=numba.config.NUMBA_NUM_THREADS + 1)


def test_blocked_vector_updates_match_numpy():
    """FIRE's blocked updates (ase_foam.vectors) against numpy: exact where element-wise or maxima, round-off for sums."""
    from ase_foam.vectors import axpby_blocks, dot_blocks, max_norm_blocks

    rng = np.random.default_rng(4)
    n = N_BLOCKED
    a, b = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    for nblocks in (2, 5):
        assert dot_blocks(a, b, nblocks) == pytest.approx(float(np.sum(a * b)), rel=1e-12)
        assert max_norm_blocks(a, nblocks) == np.sqrt(np.max(np.sum(a**2, axis=1)))
        y = a.copy()
        axpby_blocks(y, 0.7, 0.3, b, nblocks)
        assert np.array_equal(y, 0.7 * a + 0.3 * b)


def test_fires_fused_passes_match_numpy_in_one_block_and_in_blocks():
    """force_sums, kick and mix_move (FIRE's step in three passes) against numpy, one block and blocks: maxima
    (the largest step) and element-wise updates exact, sums to round-off (in one block BLAS's own, exactly)."""
    from ase_foam.vectors import force_sums, kick, mix_move

    rng = np.random.default_rng(5)
    n = N_BLOCKED
    f, v = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    pos = rng.uniform(0, 30, (n, 3))
    for nblocks in (1, 4):
        out = np.empty(4)
        force_sums(f, v, nblocks, out)
        want = [
            np.max(np.sum(f**2, axis=1)),
            np.dot(f.ravel(), v.ravel()),
            f.ravel() @ f.ravel(),
            v.ravel() @ v.ravel(),
        ]
        assert out[0] == want[0]
        assert out[1:] == pytest.approx(want[1:], rel=1e-12)
        if nblocks == 1:
            assert np.array_equal(out[1:], want[1:])
        w = v.copy()
        vv = kick(w, f, 0.3, nblocks)
        assert np.array_equal(w, v + 0.3 * f) and vv == pytest.approx(float(np.sum(w * w)), rel=1e-12)
        for mix, kick_dt, maxstep in ((True, 0.0, 0.0), (False, 0.02, 0.0), (True, 0.02, 0.05)):
            w, moved = v.copy(), pos.copy()
            max_step2 = mix_move(moved, w, f, 0.9, 0.4, kick_dt, 0.02, maxstep, nblocks, mix)
            vel = 0.9 * v + 0.4 * f if mix else v.copy()
            if kick_dt:
                vel = vel + kick_dt * f
            assert np.array_equal(w, vel)
            step = 0.02 * vel
            if maxstep > 0:
                d = np.linalg.norm(step, axis=1, keepdims=True)
                step = np.where(d > maxstep, step * (maxstep / d), step)
            assert np.allclose(moved, pos + step, rtol=0, atol=1e-15)
            assert max_step2 == np.max(np.sum(step**2, axis=1))
        w, moved = v.copy(), pos.copy()
        w[7, 1] = np.nan
        assert np.isnan(mix_move(moved, w, f, 1.0, 0.0, 0.0, 0.02, 0.0, nblocks, False))


def test_blocked_fire_follows_the_generic_numpy_path(big_foam):
    """The fast FIRE in blocks and ASE-style FIRE in numpy take the same steps, to round-off."""
    fast, generic = _copy(big_foam, 2), _copy(big_foam, 2)
    FIRE(fast).run(fmax=1e-12, steps=40)
    FIRE(generic, fast=False).run(fmax=1e-12, steps=40)
    scale = float(np.mean(big_foam.arrays["radii"]))
    assert np.abs(fast.positions - generic.positions).max() <= 1e-9 * scale
    assert fast.get_potential_energy() == pytest.approx(generic.get_potential_energy(), rel=1e-9)


def test_positions_only_calls_in_blocks_are_the_general_paths(big_foam):
    """The calculator's one-pass call runs in blocks from N = 2 * BLOCK_ROWS on: the general path's results still."""
    from test_calculator import _GeneralPathOnly

    fast, ref = big_foam.copy(), big_foam.copy()
    fast.calc = BubbleCalculator(threads=2)
    ref.calc = _GeneralPathOnly(threads=1)
    rng = np.random.default_rng(8)
    assert np.array_equal(fast.get_forces(), ref.get_forces())
    for step in (1e-4, 0.2, 1e-4):  # 0.2 rebuilds the list
        d = step * rng.standard_normal((len(fast), 3))
        fast.positions += d
        ref.positions += d
        calls = fast.calc.n_kernel_calls
        assert fast.calc._moved is not None
        assert np.array_equal(fast.get_forces(), ref.get_forces())
        assert fast.get_potential_energy() == ref.get_potential_energy()
        assert fast.calc.n_kernel_calls == calls + 1 and fast.calc._moved is not None
    half = len(fast) // 2  # a bubble in contact in the second block: the blocks' flags merge
    k = half + int(np.argmax(np.abs(fast.get_forces()[half:]).sum(axis=1)))
    before = fast.get_forces()
    fast.arrays["radii"][k] *= 1.1  # a radius changed in place
    ref.arrays["radii"][k] *= 1.1
    assert np.array_equal(fast.get_forces(), ref.get_forces()) and not np.array_equal(fast.get_forces(), before)


def test_blocked_euler_with_removals_follows_the_generic_path(big_foam, monkeypatch):
    """The fused Euler loop in two blocks (vanished bubbles and live volume from its bubble pass) against the
    generic explicit path run with Euler's tableau (its own rate law, scan for vanished bubbles, radius pass)."""
    from ase_foam import integrators

    def run(generic):
        a = _copy(big_foam, 2)
        if generic:
            monkeypatch.setitem(integrators.METHODS, "euler", integrators.HEUN)
        dyn = RipeningDynamics(a, xi=0.01, dt=1e-3, alpha=0.5, stability="ignore")
        dyn.run(40)
        monkeypatch.undo()
        return a, dyn

    fused, dyn = run(False)
    generic, ref = run(True)
    ids = [r[1] for r in dyn.removals]
    assert len(ids) > 100 and min(ids) < len(big_foam) // 2 < max(ids)  # in both blocks
    assert [r[:2] for r in dyn.removals] == [r[:2] for r in ref.removals]
    np.testing.assert_allclose([r[2] for r in dyn.removals], [r[2] for r in ref.removals], rtol=0, atol=1e-12)
    assert np.abs(fused.positions - generic.positions).max() < 1e-12
    np.testing.assert_allclose(fused.arrays["radii"], generic.arrays["radii"], rtol=1e-10)
    assert dyn.vol.sum() == pytest.approx(ref.vol.sum(), rel=1e-13)
    # the fused loop decides its rebuilds on bounds, made exact near the buffer: the exact test's rebuilds
    assert dyn.n_rebuilds == ref.n_rebuilds > 1


def test_kept_spill_room_gives_the_same_bits(listed):
    """A caller's spill buffers (kept across calls, so that their pages are not faulted again) give the
    fresh buffers' forces and fluxes to the bit; too small or of the wrong width, the kernels take fresh ones."""
    pos, radii, box, nl = listed
    n = len(radii)
    e_ref, f_ref = _forces(listed, 2)
    _, ff_ref, q_ref = _flux(listed, 2)
    m = nl.offsets[n]
    status = np.full(2, -1, dtype=np.int64)
    for room in (m, m // 100, 0):
        for columns in (3, 4):
            spill = kernels.spill_buffers(room, columns)
            spill[1][:] = np.nan  # what a kept buffer holds from before must not matter
            f = np.zeros((n, 3))
            e = kernels.energy_forces(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f,
                                      status, spill)  # fmt: skip
            assert e == e_ref and np.array_equal(f, f_ref)
            f, q = np.zeros((n, 3)), np.zeros(n)
            kernels.forces_flux(pos, radii, 1.0 / radii, box.H, box.Hinv, box.ortho, 3, nl.offsets, nl.partners,
                                1.0, f, q, status, 1.0, spill)  # fmt: skip
            assert np.array_equal(f, ff_ref) and np.array_equal(q, q_ref)
    grown = kernels.spill_for(nl.offsets, kernels.spill_buffers(0, 4))
    assert grown[0].shape[0] >= m and grown[1].shape == (grown[0].shape[0], 4)
    kept = kernels.spill_for(nl.offsets, grown)
    assert all(np.shares_memory(a, b) for a, b in zip(kept, grown, strict=True))
