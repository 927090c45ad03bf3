"""BubbleCalculator against brute force, finite differences and invariants."""

import numpy as np
import pytest
from ase.calculators.fd import calculate_numerical_forces, calculate_numerical_stress
from conftest import dense_foam, rel_err
from reference import brute_contacts, brute_force

from ase_foam import BubbleCalculator, foam_from_positions, random_foam
from ase_foam.calculator import CoincidentBubblesError
from ase_foam.geometry import FoamInputError, MinimumImageError

CASES = [(3, 0.0, 250), (2, 0.0, 80), (3, 0.08, 250), (2, 0.1, 80)]


@pytest.mark.parametrize("dim,tilt,n", CASES)
def test_all_properties_match_brute_force(dim, tilt, n):
    atoms = dense_foam(n, dim, seed=3, tilt=tilt)
    atoms.calc = BubbleCalculator(epsilon=1.7)
    ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, dim, eps=1.7)
    assert ref["energy"] > 0
    assert abs(atoms.get_potential_energy() - ref["energy"]) <= 1e-12 * ref["energy"]
    assert rel_err(atoms.get_forces(), ref["forces"]) < 1e-12
    assert rel_err(atoms.get_potential_energies(), ref["energies"]) < 1e-12
    assert rel_err(atoms.get_stress(), ref["stress"]) < 1e-12
    assert rel_err(atoms.get_stresses(), ref["stresses"]) < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_paper_bubble_stress_is_volume_times_stresses(dim, foam3d, foam2d):
    atoms = foam3d if dim == 3 else foam2d
    atoms.calc = BubbleCalculator()
    ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, dim)
    volume = atoms.get_volume() if dim == 3 else atoms.cell.area(2)
    sigma = atoms.get_stresses() * volume  # the paper's sigma_i, Voigt
    full = np.stack([sigma[:, [0, 5, 4]], sigma[:, [5, 1, 3]], sigma[:, [4, 3, 2]]], axis=1)
    assert rel_err(full, ref["sigma"]) < 1e-12
    # repulsive contacts: the paper's sigma_i is compressive (negative trace)
    assert np.all(np.trace(full, axis1=1, axis2=2) <= 0)


@pytest.mark.parametrize("dim,tilt", [(3, 0.0), (2, 0.0), (3, 0.05)])
def test_forces_and_stress_match_ase_finite_differences(dim, tilt):
    atoms = dense_foam(250 if dim == 3 else 60, dim, phi=0.85, seed=4, tilt=tilt)
    atoms.calc = BubbleCalculator()
    f_num = calculate_numerical_forces(atoms, eps=1e-6)
    assert rel_err(atoms.get_forces(), f_num) < 1e-6
    # ASE divides by the 3D cell volume; with the nominal Lz = 1 of a 2D foam
    # that equals the area normalisation used by the calculator.
    s_num = calculate_numerical_stress(atoms, eps=1e-6, voigt=False)
    assert np.allclose(s_num, s_num.T, atol=1e-9)
    s = atoms.get_stress(voigt=False)
    assert rel_err(s, s_num) < 1e-6
    if dim == 2:
        assert np.allclose(s[2], 0) and np.allclose(s[:, 2], 0)


def test_2d_stress_is_per_area_whatever_the_nominal_height():
    atoms = dense_foam(60, 2, seed=5)
    atoms.calc = BubbleCalculator()
    s1 = atoms.get_stress()
    tall = atoms.copy()
    cell = tall.cell.array.copy()
    cell[2, 2] = 7.0
    tall.set_cell(cell)
    tall.calc = BubbleCalculator()
    assert rel_err(tall.get_stress(), s1) < 1e-14


@pytest.mark.parametrize("dim", [2, 3])
def test_invariants(dim, foam3d, foam2d):
    atoms = foam3d if dim == 3 else foam2d
    atoms.calc = BubbleCalculator()
    e = atoms.get_potential_energy()
    f = atoms.get_forces()
    scale = np.abs(f).max()
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * scale * len(atoms)
    assert abs(atoms.get_potential_energies().sum() - e) < 1e-12 * e
    assert rel_err(atoms.get_stresses().sum(axis=0), atoms.get_stress()) < 1e-12
    if dim == 2:
        assert np.all(f[:, 2] == 0)
    shifted = atoms.copy()
    shift = np.array([0.37, -1.91, 2.3 if dim == 3 else 0.0])
    shifted.positions += shift
    shifted.calc = BubbleCalculator()
    assert abs(shifted.get_potential_energy() - e) < 1e-12 * e
    assert rel_err(shifted.get_forces(), f) < 1e-10
    # a relabelling of the bubbles permutes forces and nothing else
    perm = np.random.default_rng(0).permutation(len(atoms))
    relabelled = atoms[perm]
    relabelled.calc = BubbleCalculator()
    assert abs(relabelled.get_potential_energy() - e) < 1e-12 * e
    assert rel_err(relabelled.get_forces(), f[perm]) < 1e-12


def test_unwrapped_positions_give_the_same_result(foam3d):
    atoms = foam3d
    atoms.calc = BubbleCalculator()
    e = atoms.get_potential_energy()
    f = atoms.get_forces()
    far = atoms.copy()
    L = np.diag(atoms.cell.array)
    jumps = np.random.default_rng(1).integers(-3, 4, size=(len(atoms), 3))
    far.positions += jumps * L
    far.calc = BubbleCalculator()
    assert abs(far.get_potential_energy() - e) < 1e-11 * e
    assert rel_err(far.get_forces(), f) < 1e-9


def test_verlet_buffer_reuse_and_rebuild_are_exact(foam3d):
    atoms = foam3d
    calc = BubbleCalculator(skin=0.4)
    atoms.calc = calc
    atoms.get_forces()
    builds = calc.nl.n_builds
    rng = np.random.default_rng(7)
    r_buf = calc.nl.r_buffer
    for amplitude, expect_rebuild in [(0.1 * r_buf, False), (2.0 * r_buf, True)]:
        step = rng.normal(size=atoms.positions.shape)
        step *= amplitude / np.linalg.norm(step, axis=1).max()
        atoms.positions += step
        atoms.arrays["radii"] *= 1.0 + 0.01 * amplitude * rng.random(len(atoms))
        f = atoms.get_forces()
        assert (calc.nl.n_builds > builds) == expect_rebuild
        builds = calc.nl.n_builds
        ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)
        assert rel_err(f, ref["forces"]) < 1e-12
        fresh = atoms.copy()
        fresh.calc = BubbleCalculator(skin=0.05)
        assert rel_err(fresh.get_forces(), f) < 1e-12


def test_changing_only_radii_triggers_recomputation(foam3d):
    atoms = foam3d
    atoms.calc = BubbleCalculator()
    e0 = atoms.get_potential_energy()
    calls = atoms.calc.n_kernel_calls
    assert atoms.get_potential_energy() == e0 and atoms.calc.n_kernel_calls == calls
    atoms.arrays["radii"] = atoms.arrays["radii"] * 1.01
    e1 = atoms.get_potential_energy()
    assert e1 > e0
    ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)
    assert abs(e1 - ref["energy"]) < 1e-12 * e1


def test_only_requested_properties_are_computed(foam3d):
    atoms = foam3d
    calc = BubbleCalculator()
    atoms.calc = calc
    atoms.get_potential_energy()
    atoms.get_forces()  # same pass as the energy: no second kernel call
    assert calc.n_kernel_calls == 1
    assert "stresses" not in calc.results and "stress" not in calc.results and "energies" not in calc.results
    atoms.get_stress()
    assert "stress" in calc.results and "stresses" not in calc.results


def test_epsilon_scales_energy_and_forces(foam2d):
    a1 = foam2d.copy()
    a1.calc = BubbleCalculator(epsilon=1.0)
    a3 = foam2d.copy()
    a3.calc = BubbleCalculator(epsilon=3.0)
    assert abs(a3.get_potential_energy() - 3 * a1.get_potential_energy()) < 1e-12 * a3.get_potential_energy()
    assert rel_err(a3.get_forces(), 3 * a1.get_forces()) < 1e-14


@pytest.mark.parametrize("dim", [2, 3])
def test_contacts_and_coordination_match_brute_force(dim, foam3d, foam2d):
    atoms = foam3d if dim == 3 else foam2d
    calc = BubbleCalculator()
    pairs, dist = calc.get_contacts(atoms)
    got = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(got) == len(pairs)  # each pair once
    assert got == brute_contacts(atoms.positions, atoms.arrays["radii"], atoms.cell.array, dim)
    z = calc.get_coordination(atoms)
    assert z.sum() == 2 * len(pairs)
    assert np.array_equal(calc.get_rattlers(atoms), z < dim + 1)
    assert np.all(dist < atoms.arrays["radii"][pairs].sum(axis=1))


@pytest.mark.parametrize("dim", [2, 3])
def test_hessian_against_finite_differences_of_forces(dim):
    atoms = dense_foam(250 if dim == 3 else 60, dim, phi=0.85, seed=9)
    calc = BubbleCalculator()
    atoms.calc = calc
    H = calc.get_hessian(atoms).toarray()
    n = len(atoms)
    assert H.shape == (dim * n, dim * n)
    assert np.allclose(H, H.T, atol=1e-13)
    h = 1e-6
    rng = np.random.default_rng(0)
    for dof in rng.choice(dim * n, size=12, replace=False):
        i, k = divmod(int(dof), dim)
        plus = atoms.copy()
        plus.positions[i, k] += h
        plus.calc = BubbleCalculator()
        minus = atoms.copy()
        minus.positions[i, k] -= h
        minus.calc = BubbleCalculator()
        col = -(plus.get_forces() - minus.get_forces())[:, :dim].ravel() / (2 * h)
        assert np.abs(H[:, dof] - col).max() < 1e-6 * max(np.abs(H).max(), 1)
    v = rng.normal(size=dim * n)
    assert rel_err(calc.hessian_vector_product(v, atoms), H @ v) < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_lambda_max_matches_dense_eigensolver(dim):
    atoms = dense_foam(250 if dim == 3 else 60, dim, phi=0.8, seed=11)
    calc = BubbleCalculator()
    lam = calc.get_lambda_max(atoms)
    dense = np.linalg.eigvalsh(calc.get_hessian(atoms).toarray()).max()
    assert abs(lam - dense) < 1e-7 * dense


def test_foam_without_contacts():
    grid = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2.0
    atoms = foam_from_positions(grid, np.full(64, 0.9), cell=[8.0, 8.0, 8.0])
    atoms.calc = BubbleCalculator()
    assert atoms.get_potential_energy() == 0.0
    assert np.all(atoms.get_forces() == 0.0)
    assert atoms.calc.get_lambda_max() == 0.0


def test_one_bubble_and_empty_foam():
    one = random_foam(1, phi=0.01, dim=3, seed=0)
    one.calc = BubbleCalculator()
    assert one.get_potential_energy() == 0.0
    assert np.all(one.get_stress() == 0.0)
    empty = one[[]]
    empty.calc = BubbleCalculator()
    assert empty.get_potential_energy() == 0.0
    assert empty.get_forces().shape == (0, 3)


# ----------------------------------------------------------------- bad input
def _foam():
    return dense_foam(250, 3, seed=0)


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda a: a.arrays.pop("radii"), "no bubble radii"),
        (lambda a: a.arrays["radii"].__setitem__(3, -0.2), "bubble 3 is -0.2"),
        (lambda a: a.arrays["radii"].__setitem__(5, 0.0), "bubble 5 is 0"),
        (lambda a: a.arrays["radii"].__setitem__(7, np.nan), "bubble 7 is nan"),
        (lambda a: a.arrays["radii"].__setitem__(8, np.inf), "bubble 8 is inf"),
        (lambda a: a.positions.__setitem__((4, 1), np.nan), "position of bubble 4"),
        (lambda a: a.positions.__setitem__((2, 0), np.inf), "position of bubble 2"),
        (lambda a: a.set_pbc((True, False, True)), "pbc="),
        (lambda a: a.set_pbc(False), "pbc="),
        (lambda a: a.set_cell(np.diag([5.0, 5.0, 0.0])), "volume"),
    ],
)
def test_bad_input_gets_a_clear_error(mutate, match):
    atoms = _foam()
    mutate(atoms)
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match=match):
        atoms.get_potential_energy()


def test_wrong_length_radii_is_refused():
    atoms = _foam()
    atoms.arrays["radii"] = atoms.arrays["radii"]  # keep
    calc = BubbleCalculator()
    atoms2 = atoms[:10]
    atoms2.arrays["radii"] = atoms.arrays["radii"][:10]
    atoms2.calc = calc
    atoms2.get_potential_energy()  # fine
    with pytest.raises(ValueError):
        atoms2.set_array("radii", np.ones(11))


def test_box_too_small_for_minimum_image_says_what_n_would_do():
    with pytest.raises(MinimumImageError, match=r"N >= \d+"):
        random_foam(20, phi=0.75, dim=3, seed=0)
    atoms = _foam()
    L = atoms.cell.lengths()[0]
    atoms.arrays["radii"][[3, 7]] = L / 3  # a_3 + a_7 = 2L/3, half a box apart: two images touch at once
    atoms.positions[7] = atoms.positions[3] + [L / 2, 0.0, 0.0]
    atoms.calc = BubbleCalculator()
    with pytest.raises(MinimumImageError, match="two periodic images"):
        atoms.get_potential_energy()


def test_coincident_bubbles_are_reported():
    atoms = _foam()
    atoms.positions[10] = atoms.positions[11]
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="coincident centres"):
        atoms.get_forces()


def test_2d_foam_off_plane_and_skewed_cells_are_refused():
    atoms = dense_foam(60, 2, seed=0)
    atoms.positions[3, 2] = 0.5
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="off the plane"):
        atoms.get_potential_energy()
    atoms = _foam()
    cell = atoms.cell.array.copy()
    cell[1, 0] = 0.9 * cell[0, 0]
    atoms.set_cell(cell)
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="too skewed"):
        atoms.get_potential_energy()


def test_bad_parameters():
    with pytest.raises(ValueError, match="epsilon"):
        BubbleCalculator(epsilon=-1)
    with pytest.raises(ValueError, match="skin"):
        BubbleCalculator(skin=0)


def test_radii_of_a_non_real_dtype_are_refused():
    atoms = _foam()
    atoms.arrays["radii"] = atoms.arrays["radii"].astype(complex)
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="real numbers"):
        atoms.get_potential_energy()


def test_a_2d_foam_given_a_3d_box_gets_a_hint():
    flat = dense_foam(60, 2, seed=1)
    flat.set_pbc(True)  # the nominal third vector (length 1) is now a real period
    flat.calc = BubbleCalculator()
    with pytest.raises(MinimumImageError, match="2D foam"):
        flat.get_potential_energy()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(n=0), "n="),
        (dict(n=10, phi=-0.5), "phi="),
        (dict(n=10, dim=4), "dim="),
        (dict(n=10, shape=0), "shape="),
        (dict(n=10, scale=-1), "scale="),
    ],
)
def test_random_foam_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        random_foam(**kwargs)


def test_repeated_calls_refill_the_calculators_copy_and_still_catch_bad_input():
    """The in-place copy and the positions-only validation give ASE's answers and ASE's errors."""
    from ase_foam.geometry import FoamInputError

    atoms = random_foam(200, phi=0.8, dim=3, seed=12)
    atoms.calc = BubbleCalculator()
    f0 = atoms.get_forces()
    snap = atoms.calc.atoms
    atoms.positions[3] += 0.05
    f1 = atoms.get_forces()
    assert atoms.calc.atoms is snap  # refilled, not rebuilt
    assert np.array_equal(atoms.calc.atoms.positions, atoms.positions)
    fresh = atoms.copy()
    fresh.calc = BubbleCalculator()
    assert np.array_equal(f1, fresh.get_forces()) and not np.array_equal(f0, f1)
    atoms.arrays["radii"][5] *= 1.1  # radii change: validated and used
    fresh.arrays["radii"][5] *= 1.1
    assert np.allclose(atoms.get_forces(), fresh.get_forces(), rtol=0, atol=1e-15)
    atoms.positions[7, 1] = np.nan
    with pytest.raises(FoamInputError, match="position of bubble 7"):
        atoms.get_forces()
    atoms.positions[7, 1] = 1.0
    atoms.arrays["radii"][2] = -1.0
    with pytest.raises(FoamInputError, match="radius of bubble 2"):
        atoms.get_forces()
    atoms.arrays["radii"][2] = 1.0
    del atoms[[0]]  # fewer bubbles: a new copy
    assert len(atoms.get_forces()) == 199 and len(atoms.calc.atoms) == 199


def test_scattered_input_is_computed_in_z_order_and_answered_in_the_users():
    """A large foam in random order (a file from another code) is sorted internally; results come back in its order."""
    from ase_foam.calculator import SORT_MIN_BUBBLES

    ordered = random_foam(SORT_MIN_BUBBLES + 1000, phi=0.8, seed=3)
    perm = np.random.default_rng(0).permutation(len(ordered))
    shuffled = ordered[perm]
    for a in (ordered, shuffled):
        a.calc = BubbleCalculator()
    props = ("forces", "energies", "stresses")
    ref = {p: ordered.calc.get_property(p, ordered) for p in props}
    got = {p: shuffled.calc.get_property(p, shuffled) for p in props}
    assert not ordered.calc._scattered and shuffled.calc._scattered
    for p in props:
        assert np.abs(got[p] - ref[p][perm]).max() <= 1e-13 * np.abs(ref[p]).max()
    assert shuffled.get_potential_energy() == pytest.approx(ordered.get_potential_energy(), rel=1e-13)
    assert np.allclose(shuffled.get_stress(), ordered.get_stress(), rtol=1e-12, atol=0)
    # moves keep the order until the list is rebuilt, then take a fresh one
    shuffled.positions += 1e-4
    ordered.positions += 1e-4
    assert np.abs(shuffled.get_forces() - ordered.get_forces()[perm]).max() <= 1e-13 * np.abs(ref["forces"]).max()
    # a coincident pair is named by the user's indices
    shuffled.positions[7] = shuffled.positions[11]
    with pytest.raises(CoincidentBubblesError, match=r"bubbles (7 and 11|11 and 7)"):
        shuffled.get_forces()


class _GeneralPathOnly(BubbleCalculator):
    """The calculator with its positions-only pass switched off: ASE's general path on every call."""

    def _positions_call(self, name, atoms):
        return None


@pytest.mark.parametrize(
    "dim, scattered, n", [(3, False, 300), (2, False, 300), (3, True, 300), (3, False, 40_000)],
    ids=["3D", "2D", "3D-scattered", "3D-blocks"],
)  # fmt: skip
def test_positions_only_calls_are_the_general_paths_bit_for_bit(dim, scattered, n, monkeypatch):
    """The one-pass call (positions moved, nothing else) gives the general path's results and sees every change.

    In row blocks (N = 40,000) the force loop makes the pass as it goes where
    the last step makes a rebuild unlikely: the 0.2 move after small ones is
    such a speculation that the pass then turns down (the loop runs again).
    """
    from ase_foam import calculator as calc_mod
    from ase_foam import kernels
    from ase_foam.geometry import FoamInputError
    from ase_foam.neighbors import n_blocks

    if scattered:  # sorted internally from a small N on, so that the test stays small
        monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 100)
        monkeypatch.setattr(calc_mod, "SORT_SPREAD", 2.0)
    outcomes = []  # (speculation allowed, the kernel's result stood, the list must be rebuilt) of each such call
    moved_energy_forces = kernels.moved_energy_forces

    def recorded(*args):
        energy, ran = moved_energy_forces(*args)
        res, r_buffer = args[-2], args[13]
        outcomes.append((args[-1], ran, bool(res[5]) and res[4] > r_buffer))
        return energy, ran

    monkeypatch.setattr(kernels, "moved_energy_forces", recorded)
    atoms = random_foam(n, phi=0.85, dim=dim, seed=4)
    if scattered:
        atoms = atoms[np.random.default_rng(2).permutation(len(atoms))]
    ref = atoms.copy()
    atoms.calc = BubbleCalculator()
    race = calc_mod._Race()
    race.choice = True  # speculate wherever it may (the machine's timing would pick one way)
    atoms.calc._speculation = {n_blocks(n): race}
    ref.calc = _GeneralPathOnly()
    rng = np.random.default_rng(5)
    passes = 0

    def same(**check):
        nonlocal passes
        calls = atoms.calc.n_kernel_calls
        took_pass = atoms.calc._moved is not None
        f, e = atoms.get_forces(), atoms.get_potential_energy()
        assert np.array_equal(f, ref.get_forces()) and e == ref.get_potential_energy()
        assert atoms.calc._scattered == scattered
        passes += took_pass and atoms.calc.n_kernel_calls == calls + 1
        for name, want in check.items():
            assert getattr(atoms.calc, name) == want

    def move(step, in_place=True):
        d = step * rng.standard_normal((len(atoms), 3))
        if dim == 2:
            d[:, 2] = 0.0
        if in_place:
            atoms.positions += d
        else:
            atoms.arrays["positions"] = atoms.positions + d  # a new array, as an optimiser may hand over
        ref.positions = atoms.positions

    same()
    for step in (1e-4, 1e-3, 0.2, 1e-4):  # small moves reuse the list, 0.2 rebuilds it
        move(step)
        same()
    move(1e-4, in_place=False)
    same()
    # the calculator's copy is the positions of the last call when read (held in sorted rows in between, in 3D)
    assert atoms.calc._stale is not None or not (scattered and dim == 3)
    assert np.array_equal(atoms.calc.atoms.positions, atoms.positions) and atoms.calc._stale is None
    calls = atoms.calc.n_kernel_calls
    assert np.array_equal(atoms.get_forces(), ref.get_forces()) and atoms.calc.n_kernel_calls == calls  # cached
    k = int(np.argmax(np.abs(atoms.get_forces()).sum(axis=1)))  # a bubble in contact
    before = atoms.get_forces()
    atoms.arrays["radii"][k] *= 1.05  # in place: the pass sees it and hands the call to the general path
    ref.arrays["radii"][k] *= 1.05
    same()
    assert not np.array_equal(atoms.get_forces(), before)
    move(1e-4)
    atoms.numbers[3] = 2
    ref.numbers[3] = 2
    same()
    move(1e-4)
    same()
    assert passes >= 6  # the pass did answer the plain moves
    atoms.positions[7, 0] = np.inf
    with pytest.raises(FoamInputError, match="position of bubble 7"):
        atoms.get_forces()
    atoms.positions[7, 0] = ref.positions[7, 0]
    same()
    if dim == 2:
        atoms.positions[4, 2] += 1.0
        with pytest.raises(FoamInputError, match="off the plane"):
            atoms.get_forces()
        atoms.positions[4, 2] = ref.positions[4, 2]
        same()
    left = atoms.positions[21].copy()
    atoms.positions[21] = atoms.positions[20]
    ref.positions = atoms.positions  # the same list builds: their order sets the forces' round-off
    for each in (atoms, ref):
        with pytest.raises(CoincidentBubblesError, match=r"bubbles (20 and 21|21 and 20)"):
            each.get_forces()
    atoms.positions[21] = left
    ref.positions = atoms.positions
    same()
    atoms.set_cell(atoms.cell * 1.01, scale_atoms=True)  # a new cell: the general path
    ref.set_cell(ref.cell * 1.01, scale_atoms=True)
    same()
    assert atoms.get_stress().shape == (6,) and np.array_equal(atoms.get_stress(), ref.get_stress())
    if n >= 2 * kernels.BLOCK_ROWS:  # speculations that stood, and one that a rebuild turned down
        assert (True, True, False) in outcomes and (True, False, True) in outcomes


def test_row_blocks_time_both_ways_of_a_call_and_keep_the_faster(monkeypatch):
    """In row blocks a positions-only call may speculate (the loop makes the pass as it goes) or make the pass
    first: the calculator times the two on alternate calls whose result stood, then keeps the faster; both give
    the same forces, bit for bit, and the choice is kept across full calculations."""
    from ase_foam import calculator as calc_mod
    from ase_foam import kernels

    clock = [0.0]
    slow_way = [True]
    ways = []
    moved_energy_forces = kernels.moved_energy_forces

    def timed(*args):  # a clock on which the slow way takes 3 units and the other 1
        out = moved_energy_forces(*args)
        clock[0] += 3.0 if args[-1] == slow_way[0] else 1.0
        ways.append(args[-1])
        return out

    monkeypatch.setattr(kernels, "moved_energy_forces", timed)
    monkeypatch.setattr(calc_mod, "perf_counter", lambda: clock[0])
    foam = random_foam(40_000, phi=0.85, dim=3, seed=4)
    rng = np.random.default_rng(0)
    steps = [1e-5 * rng.standard_normal((len(foam), 3)) for _ in range(14)]
    forces = {}
    for slow in (True, False):
        slow_way[0] = slow
        ways.clear()
        atoms = foam.copy()
        atoms.calc = BubbleCalculator()
        atoms.get_forces()
        forces[slow] = []
        for d in steps:
            atoms.positions += d
            forces[slow].append(atoms.get_forces())
        race = atoms.calc._speculation[kernels.n_blocks(len(atoms))]
        assert race.choice is (not slow)
        # the first step has no bound on the next one (no speculation); then each way in turn, then the faster
        assert ways[1:11] == [True, False] * 5 and set(ways[11:]) == {not slow}
        atoms.set_cell(atoms.cell * 1.001, scale_atoms=True)  # a full calculation: the choice stays
        atoms.get_forces()
        for d in steps[:2]:  # the first again without a bound on its step
            atoms.positions += d
            atoms.get_forces()
        assert ways[-1] is (not slow) and atoms.calc._speculation[kernels.n_blocks(len(atoms))] is race
    for a, b in zip(forces[True], forces[False], strict=True):
        assert np.array_equal(a, b)


def test_the_copy_held_in_sorted_rows_is_refilled_for_every_reader(monkeypatch):
    """After positions-only calls on a sorted 3D foam the copy's positions live in the kernels' rows: ASE's general
    path, a pickled or deep-copied calculator, and calc.atoms all see the positions of the last call."""
    import copy
    import pickle

    from ase_foam import calculator as calc_mod

    monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 100)
    monkeypatch.setattr(calc_mod, "SORT_SPREAD", 2.0)
    atoms = random_foam(300, phi=0.85, dim=3, seed=6)
    atoms = atoms[np.random.default_rng(3).permutation(len(atoms))]
    atoms.calc = BubbleCalculator()
    atoms.get_forces()
    assert atoms.calc._scattered
    for step in (1e-5, 2e-5):
        atoms.positions += step
        atoms.get_forces()
        assert atoms.calc._stale is not None  # held in the rows, not yet in the copy
    for clone in (pickle.loads(pickle.dumps(atoms.calc)), copy.deepcopy(atoms.calc)):
        assert np.array_equal(clone.atoms.positions, atoms.positions)
    assert atoms.calc.check_state(atoms) == []  # ASE's comparison reads the refilled copy
    assert atoms.calc._stale is None and np.array_equal(atoms.calc.atoms.positions, atoms.positions)
