"""Bubble removal inside the integrators' loops: contacts through the list, dead bubbles left in place."""

import numpy as np
import pytest

from ase_foam import BubbleCalculator, random_foam
from ase_foam import dynamics as dynamics_module
from ase_foam.dynamics import RipeningDynamics
from ase_foam.geometry import box_of, sphere_volume
from ase_foam.neighbors import VerletList
from ase_foam.protocols import relaxed_foam
from ase_foam.ripening import (
    largest_buffer_excursion,
    list_owners,
    radii_from_volumes,
    remove_vanished,
    remove_vanished_listed,
)


@pytest.fixture(scope="module")
def foam2d():
    atoms, _ = relaxed_foam(120, dim=2, seed=22)
    return atoms


def _distances(box, pos):
    """Every pair's minimum-image distance, brute force (orthorhombic box; in 2D z = 0 against a length of 1)."""
    d = pos[:, None, :] - pos[None, :, :]
    lengths = np.diag(box.H)
    d -= lengths * np.rint(d / lengths)
    return np.linalg.norm(d, axis=2)


def _vanishing_state(dim, seed, moved=0.0):
    """A dense foam, its list, and a few bubbles with contacts driven to a small negative volume."""
    atoms = random_foam(400 if dim == 3 else 200, phi=0.8, dim=dim, seed=seed)
    box = box_of(atoms)
    pos = np.ascontiguousarray(atoms.positions)
    radii = atoms.arrays["radii"].copy()
    nl = VerletList(skin=0.2)
    nl.build(pos, radii, box)
    rng = np.random.default_rng(seed)
    pos = pos + rng.normal(scale=moved, size=pos.shape) * (np.arange(3) < dim)
    vol = sphere_volume(radii, dim)
    atoms.calc = BubbleCalculator()
    touching = np.flatnonzero(atoms.calc.get_coordination(atoms) > 0)  # none a rattler
    # and no two touching each other, so that none is left a rattler by another's removal (that case,
    # whose shares are one factor on every volume, not each contact's, is tested on its own below)
    overlaps = _distances(box, atoms.positions) < radii[:, None] + radii[None, :]
    gone = []
    for k in rng.permutation(touching):
        if not overlaps[k, gone].any():
            gone.append(k)
        if len(gone) == 5:
            break
    gone = np.array(gone)
    vol[gone] = -1e-8 * vol[gone]  # the overshoot of one step: tiny
    return box, pos, radii, vol, nl, gone


def _with_rattlers(box, pos, radii, vol, gone, count):
    """``count`` of the vanishing bubbles replaced by rattlers: bubbles whose centre no other covers, shrunk to
    a = 1e-7 at the last state, so that they touch nothing."""
    gap = _distances(box, pos) - radii[None, :]
    np.fill_diagonal(gap, np.inf)
    free = np.setdiff1d(np.flatnonzero(gap.min(axis=1) > 1e-6), gone)
    radii, vol, gone = radii.copy(), vol.copy(), gone.copy()
    vol[gone[:count]] = -vol[gone[:count]]  # back to live
    gone[:count] = free[:count]
    radii[gone[:count]] = 1e-7
    vol[gone[:count]] = -1e-8 * vol[gone[:count]]
    return radii, vol, gone


def _remove_both(box, pos, radii, vol, nl, dim=3):
    brute, listed = vol.copy(), vol.copy()
    rec_b = np.zeros(16, dtype=np.int64)
    rec_l = np.zeros(16, dtype=np.int64)
    info = np.zeros((16, 3))
    nb = remove_vanished(brute, pos, radii, box.H, box.Hinv, box.ortho, rec_b, 0)
    a, inv = radii.copy(), 1.0 / radii
    owners = list_owners(nl.offsets, nl.partners)
    args = (nl.offsets, nl.partners, *owners, nl.ref_positions, nl.ref_radii, nl._r_buffer, np.nan)
    nlst, d_radii, everyone = remove_vanished_listed(
        listed, pos, radii, a, inv, dim, box.H, box.Hinv, box.ortho, *args, rec_l, info, 0, 2.5, 7
    )
    # the scan of the list instead of its transpose finds the same contacts
    scanned = vol.copy()
    no_owners = (np.empty(0, dtype=np.int64), nl.partners[:0])
    args = (nl.offsets, nl.partners, *no_owners, nl.ref_positions, nl.ref_radii, nl._r_buffer, np.nan)
    remove_vanished_listed(
        scanned, pos, radii, radii.copy(), 1.0 / radii, dim, box.H, box.Hinv, box.ortho, *args,
        np.zeros(16, dtype=np.int64), np.zeros((16, 3)), 0, 2.5, 7,
    )  # fmt: skip
    assert np.array_equal(scanned, listed)
    if not everyone:  # the radii of the volumes that changed, and their sum, follow
        hit = (listed > 0) & (listed != vol)
        full = np.empty_like(radii)
        radii_from_volumes(listed, full, dim)  # what a recompute of every radius gives
        a_ref = full[hit]
        assert hit.any() and np.array_equal(a[hit], a_ref) and np.array_equal(inv[hit], 1.0 / a_ref)
        assert np.array_equal(a[~hit & (listed > 0)], radii[~hit & (listed > 0)])
        assert d_radii == pytest.approx((a[hit] - radii[hit]).sum(), rel=1e-12)
    return brute, listed, rec_b[:nb], rec_l[:nlst], info[:nlst]


@pytest.mark.parametrize("dim", [3, 2])
@pytest.mark.parametrize("moved", [0.0, 0.02, 0.5])  # inside the buffer, at its edge, far past it (fallback)
def test_listed_removal_equals_the_search_of_every_bubble(dim, moved):
    box, pos, radii, vol, nl, gone = _vanishing_state(dim, seed=3, moved=moved)
    brute, listed, rec_b, rec_l, info = _remove_both(box, pos, radii, vol, nl, dim)
    assert np.array_equal(brute, listed)  # same contacts, same summation order
    assert np.array_equal(rec_b, rec_l) and sorted(rec_l) == sorted(gone)
    assert np.all(info[:, 0] == 2.5) and np.all(info[:, 2] == 7)
    assert np.array_equal(info[:, 1], radii[rec_l])
    assert np.all(listed[gone] == 0.0)
    live = vol > 0
    assert listed[live].sum() == pytest.approx(vol.sum(), rel=1e-14)  # the residuals are taken, not lost


@pytest.mark.parametrize("dim", [3, 2])
def test_rattlers_of_one_step_share_their_residuals_with_all_in_one_pass(dim):
    box, pos, radii, vol, nl, gone = _vanishing_state(dim, seed=5)
    radii, vol, gone = _with_rattlers(box, pos, radii, vol, gone, 3)  # three of them touch nothing
    brute, listed, rec_b, rec_l, _ = _remove_both(box, pos, radii, vol, nl, dim)
    assert np.array_equal(rec_b, rec_l)
    assert np.all(listed[gone] == 0.0)
    live = listed > 0
    # the rattlers' factors applied together: the sequential volumes to round-off, the total exact
    assert np.abs(listed[live] / brute[live] - 1).max() < 1e-14
    assert listed.sum() == pytest.approx(vol[vol > 0].sum() + vol[vol <= 0].sum(), rel=1e-14)


def test_the_listed_search_uses_the_list():
    """Guard that the fast path runs: with every pair taken out of the list, the contacts are not found."""
    box, pos, radii, vol, nl, gone = _vanishing_state(3, seed=4)
    _, listed, *_ = _remove_both(box, pos, radii, vol, nl)
    nl.offsets[:] = 0  # every row empty
    brute, empty, *_ = _remove_both(box, pos, radii, vol, nl)
    assert np.array_equal(listed, brute) and not np.array_equal(empty, brute)


def _run(atoms, integrator, t_end, observe, **kw):
    a = atoms.copy()
    a.calc = BubbleCalculator()
    dyn = RipeningDynamics(a, xi=0.05, alpha=0.5, integrator=integrator, stability="ignore", **kw)
    if observe:
        dyn.attach(lambda: None, interval=1)  # back to Python (and a compaction) after every step
    dyn.run_until(t_end)
    return a, dyn


@pytest.mark.parametrize("integrator", ["euler", "bs23", "ros2"])
def test_a_run_is_the_same_whether_or_not_python_sees_every_step(foam2d, integrator):
    a, dyn = _run(foam2d, integrator, 3.0, observe=False)
    b, obs = _run(foam2d, integrator, 3.0, observe=True)
    assert len(dyn.removals) >= 3
    assert dyn.removals == obs.removals
    assert np.array_equal(a.get_tags(), b.get_tags())
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.arrays["radii"], b.arrays["radii"])
    assert np.all(a.arrays["radii"] > 0) and len(a) == len(foam2d) - len(dyn.removals)
    v0 = sphere_volume(foam2d.arrays["radii"], 2).sum()
    assert dyn.vol.sum() == pytest.approx(v0, rel=1e-13)


def test_every_per_bubble_array_of_the_atoms_keeps_its_bubble_through_removals(foam2d):
    a = foam2d.copy()
    a.calc = BubbleCalculator()
    ids = a.get_tags()
    a.arrays["flag"] = ids % 3 == 0  # a user's arrays of other kinds: bool, int32, text, rows of two
    a.arrays["code"] = (7 * ids).astype(np.int32)
    a.arrays["label"] = np.array([f"b{t}" for t in ids])
    a.arrays["pair"] = np.stack([ids, -ids], axis=1).astype(float)
    dyn = RipeningDynamics(a, xi=0.05, alpha=0.5)
    dyn.attach(lambda: None, interval=5)
    dyn.run_until(3.0)
    assert len(dyn.removals) >= 3 and len(a) == len(foam2d) - len(dyn.removals)
    left = a.get_tags()
    assert np.array_equal(a.arrays["flag"], left % 3 == 0)
    assert a.arrays["code"].dtype == np.int32 and np.array_equal(a.arrays["code"], 7 * left)
    assert a.arrays["label"].tolist() == [f"b{t}" for t in left]
    assert np.array_equal(a.arrays["pair"], np.stack([left, -left], axis=1))
    by_id = {int(t): k for k, t in enumerate(foam2d.get_tags())}
    assert np.array_equal(a.numbers, foam2d.numbers[[by_id[int(t)] for t in left]])


def test_a_full_removal_record_is_drained_without_loss(foam2d, monkeypatch):
    a, dyn = _run(foam2d, "euler", 3.0, observe=False)
    monkeypatch.setattr(dynamics_module, "REMOVAL_RECORDS", 2)  # back to Python after every removal
    b, small = _run(foam2d, "euler", 3.0, observe=False)
    assert len(small.removed) == 2 and len(dyn.removals) >= 3
    assert small.removals == dyn.removals
    assert np.array_equal(a.positions, b.positions)


def test_too_few_bubbles_stops_in_the_loop(foam2d):
    n = len(foam2d)
    a, dyn = _run(foam2d, "euler", 3.0, observe=False, min_bubbles=n - 2)
    assert dyn.stop_reason == "too_few" and dyn.terminated
    assert len(a) < n - 2 and len(dyn.removals) >= 3


def test_list_owners_is_the_transpose_of_the_list():
    box, pos, radii, vol, nl, gone = _vanishing_state(3, seed=6)
    start, rows = list_owners(nl.offsets, nl.partners)
    i, j = nl.pairs()
    expected = sorted(zip(j.tolist(), i.tolist(), strict=True))
    got = [(k, int(r)) for k in range(len(radii)) for r in rows[start[k] : start[k + 1]]]
    assert got == expected  # every (partner, owner) once, owners ascending


def test_cube_root_is_within_one_ulp_of_the_exact_root():
    """The radii's cube root (plain arithmetic, vectorisable) against an extended-precision reference."""
    from numba import njit

    from ase_foam.ripening import cube_root

    @njit
    def roots(x):
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            out[i] = cube_root(x[i])
        return out

    rng = np.random.default_rng(0)
    x = np.concatenate([np.exp(rng.uniform(-690, 690, 200_000)), 2.0 ** np.arange(-1000, 1000), [1.0, 8.0, 27.0]])
    got = roots(x)
    ref = np.cbrt(x).astype(np.longdouble)  # numpy's libm root, refined by one Newton step in 80-bit precision
    ref -= (ref**3 - x.astype(np.longdouble)) / (3 * ref**2)
    err = np.abs(got.astype(np.longdouble) - ref) / np.spacing(got).astype(np.longdouble)
    assert float(err.max()) <= 1.0
    assert np.array_equal(roots(np.array([1.0, 8.0, 27.0, 2.0**-300 * 8])), [1.0, 2.0, 3.0, 2.0**-100 * 2])


@pytest.mark.parametrize("dim", [3, 2])
def test_removal_among_the_steps_candidates_is_the_scans(dim):
    """The Euler loop hands over the bubbles that vanished in its step and the live volume it summed: the
    same removals and volumes as the scan of every bubble, with the rattlers' factor applied by the caller."""
    from ase_foam.ripening import remove_candidates, scale_live

    box, pos, radii, vol, nl, gone = _vanishing_state(dim, seed=5)
    radii, vol, gone = _with_rattlers(box, pos, radii, vol, gone, 2)  # two rattlers, three with contacts
    vol[gone] *= 3e7  # overshoots of 30% of a volume: the contacts' shares weigh in the live volume
    scanned = vol.copy()
    rec_s, info_s = np.zeros(16, dtype=np.int64), np.zeros((16, 3))
    owners = list_owners(nl.offsets, nl.partners)
    args = (nl.offsets, nl.partners, *owners, nl.ref_positions, nl.ref_radii, nl._r_buffer)
    geometry = (dim, box.H, box.Hinv, box.ortho)
    ns, _, _ = remove_vanished_listed(
        scanned, pos, radii, radii.copy(), 1.0 / radii, *geometry, *args, np.nan, rec_s, info_s, 0, 1.0, 3
    )

    def among(candidates, e_max=np.inf, e_bound=True):
        listed = vol.copy()
        rec, info = np.zeros(16, dtype=np.int64), np.zeros((16, 3))
        cands = np.sort(candidates).astype(np.int64)
        m, _, everyone, factor = remove_candidates(
            listed, pos, radii, radii.copy(), 1.0 / radii, *geometry, *args, e_max, e_bound, cands, len(cands),
            vol[vol > 0].sum(), rec, info, 0, 1.0, 3,
        )  # fmt: skip
        assert everyone and factor < 1.0  # the rattlers' residuals are negative
        scale_live(listed, factor)
        return listed, rec[:m]

    listed, rec = among(gone)
    assert np.array_equal(rec, rec_s[:ns]) and sorted(rec) == sorted(gone)
    live = listed > 0
    assert np.array_equal(live, scanned > 0)
    assert np.abs(listed[live] / scanned[live] - 1).max() < 1e-15
    # the Euler loop's bound on the largest excursion term: exact where it fails (every bubble here)
    exact = largest_buffer_excursion(pos, radii, nl.ref_positions, nl.ref_radii)
    for bound in (exact, exact + 1e-3, 2.0 * nl.r_buffer):
        assert np.array_equal(among(gone, bound, True)[0], listed)
    # only the candidates are looked at: a vanished bubble left out stays
    listed, rec = among(gone[1:])
    assert sorted(rec) == sorted(gone[1:]) and listed[gone[0]] < 0.0


def test_euler_excursion_bounds_hold_and_are_tight():
    """The Euler loop's bounds on the Verlet-buffer excursion after a step are never below the exact values,
    and are reached when the two largest terms move straight out by the largest step and grow the most."""
    from ase_foam.integrators import _bounds_after_step
    from ase_foam.neighbors import excursion_rows

    rng = np.random.default_rng(4)
    n = 60
    ref = rng.uniform(0.0, 10.0, (n, 3))
    ref_rad = rng.uniform(0.8, 1.2, n)
    pos = ref + rng.normal(scale=0.02, size=(n, 3))
    rad = ref_rad + rng.normal(scale=0.01, size=n)
    for trial in range(200):
        d = rng.normal(scale=0.01, size=(n, 3))
        da = rng.normal(scale=0.005, size=n)
        if trial == 0:  # the tight case
            top = np.argsort([-excursion_rows(pos, rad, ref, ref_rad, i, i + 1)[0] for i in range(n)])[:2]
            d = rng.uniform(-0.002, 0.002, (n, 3))  # every other step shorter, every other growth smaller
            da = -np.abs(da)
            out = (pos[top] - ref[top]) / np.linalg.norm(pos[top] - ref[top], axis=1)[:, None]
            d[top] = 0.01 * out
            da[top] = 0.005
        e1, e2, _ = excursion_rows(pos, rad, ref, ref_rad, 0, n)
        max_d2 = float((d**2).sum(axis=1).max())
        e_top, excursion, e_removal = _bounds_after_step(e1, e1 + e2, max_d2, float(da.max()))
        pos, before, rad = pos + d, rad, rad + da
        n1, n2, _ = excursion_rows(pos, rad, ref, ref_rad, 0, n)
        b1, _, _ = excursion_rows(pos, before, ref, ref_rad, 0, n)
        slack = 1e-12
        assert n1 <= e_top + slack and n1 + n2 <= excursion + slack and b1 <= e_removal + slack
        if trial == 0:
            assert n1 == pytest.approx(e_top, abs=1e-12) and n1 + n2 == pytest.approx(excursion, abs=1e-12)


@pytest.mark.parametrize("dim", [3, 2])
def test_rattlers_factor_scales_the_radii_to_round_off(dim):
    """A step whose only foam-wide change is the rattlers' factor scales the radii by f^(1/3) (f^(1/2) in 2D)
    and 1/a by its inverse instead of taking the roots again: the same volumes, the radii and 1/a within a few
    ulp of the roots', no radius grows, the vanished stay at a = 1/a = 0, <a> to round-off."""
    from ase_foam.integrators import N_PART, _shrunk_radii
    from ase_foam.kernels import n_blocks

    rng = np.random.default_rng(8)
    for n in (500, 40000):  # one block, and several
        vol = rng.weibull(2.0, n) ** dim + 1e-9
        vol[::37] = 0.0
        part = np.zeros((n_blocks(n), N_PART))
        radii, inv_a = np.zeros(n), np.zeros(n)
        _shrunk_radii(vol, radii, inv_a, dim, 1.0, True, part)  # radii and 1/a from the volumes
        for factor in (1.0 - 1e-14, 1.0 - 3e-9, 0.5):
            scaled = [vol.copy(), radii.copy(), inv_a.copy()]
            rooted = [vol.copy(), radii.copy(), inv_a.copy()]
            mean_s = _shrunk_radii(*scaled, dim, factor, False, part)
            mean_r = _shrunk_radii(*rooted, dim, factor, True, part)
            assert np.array_equal(scaled[0], rooted[0])
            live = rooted[0] > 0.0
            for k in (1, 2):
                ulps = np.abs(scaled[k] - rooted[k])[live] / np.spacing(rooted[k][live])
                assert ulps.max() <= 4.0
                assert np.all(scaled[k][~live] == 0.0)
            assert np.all(scaled[1] <= radii)
            assert abs(mean_s / mean_r - 1.0) < 1e-15


def test_kept_rows_move_in_place_as_fancy_indexing():
    """A removal's compaction of the loop's own arrays: ``a[live]`` in ``a``'s own memory, any dtype and width."""
    from ase_foam.neighbors import kept_rows

    rng = np.random.default_rng(5)
    n = 40
    for a in (rng.standard_normal((n, 3)), rng.standard_normal(n), rng.integers(0, 1000, n)):
        for live in (np.flatnonzero(rng.random(n) > 0.4), np.arange(n), np.array([n - 1]), np.arange(0)):
            ref = a[live].copy()
            buf = a.copy()
            out = kept_rows(buf, live)
            assert np.array_equal(out, ref) and out.dtype == a.dtype
            assert out.base is buf or out is buf or len(live) == 0  # no new array
    strided = rng.standard_normal((n, 6))[:, ::2]  # not C-contiguous: a copy, as fancy indexing
    live = np.arange(0, n, 3)
    assert np.array_equal(kept_rows(strided, live), strided[live])


def test_each_integrator_keeps_the_stage_slopes_it_uses():
    """Euler keeps one stage slope, the others those of their stages and solves (n_stages)."""
    from ase_foam import BubbleCalculator, random_foam
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.integrators import n_stages

    assert {m: n_stages(m) for m in ("euler", "heun", "rk4", "bs23", "ros1", "ros2")} == {
        "euler": 1, "heun": 2, "rk4": 4, "bs23": 4, "ros1": 2, "ros2": 4,
    }  # fmt: skip
    atoms = random_foam(30, phi=0.8, dim=2, seed=1)
    atoms.calc = BubbleCalculator()
    dyn = RipeningDynamics(atoms, xi=1.0, integrator="euler", stability="ignore")
    assert dyn.kp.shape == (1, 30, 3) and dyn.kv.shape == (1, 30)


def test_stage_slopes_compact_in_place_as_fancy_indexing():
    """A removal shrinks the integrators' (4, n, width) stage slopes in their flat buffer: the kept rows of
    every stage, in order, as numpy's fancy indexing gives them (the dynamics' _compact)."""
    from ase_foam.neighbors import compact_stages

    rng = np.random.default_rng(3)
    n = 50
    for width in (3, 1):
        flat = rng.standard_normal(4 * n * width)
        ref = flat.reshape(4, n, width).copy()
        for live in (np.arange(n), np.flatnonzero(rng.random(n) > 0.3), np.array([0, n - 1]), np.array([n - 1])):
            buf = flat.copy()
            compact_stages(buf, 4, n, live, width)
            m = len(live)
            assert np.array_equal(buf[: 4 * m * width].reshape(4, m, width), ref[:, live])
