"""Bubbles large enough to touch through two periodic images: exact until they do, then the paper's stop."""

import numpy as np
import pytest
from reference import brute_force

from ase_foam import BubbleCalculator, random_foam
from ase_foam.dynamics import QuasistaticRipening, RipeningDynamics
from ase_foam.geometry import MinimumImageError, box_of
from ase_foam.neighbors import max_image_contacts
from ase_foam.protocols import relaxed_foam


def grown_pair(separation: float, radius_fraction: float = 0.27, seed: int = 0):
    """A foam in which two bubbles have a_i + a_j > L/2, at a given separation along x."""
    atoms = random_foam(300, phi=0.6, seed=seed)
    L = atoms.cell.lengths()[0]
    a = atoms.arrays["radii"]
    a[:2] = radius_fraction * L
    atoms.positions[0] = [0.3 * L, 0.5 * L, 0.5 * L]
    atoms.positions[1] = atoms.positions[0] + [separation * L, 0.0, 0.0]
    return atoms, L


def contacts(atoms) -> int:
    box = box_of(atoms)
    a = atoms.arrays["radii"]
    return max_image_contacts(atoms.positions, a, box.H, box.Hinv, box.ortho, 3, box.min_height / 2, a.max())


def test_a_pair_beyond_half_the_box_but_in_one_contact_is_exact():
    atoms, L = grown_pair(0.3)  # a_i + a_j = 0.54 L > L/2, one image at 0.3 L, the next at 0.7 L
    assert atoms.arrays["radii"][:2].sum() > L / 2
    assert contacts(atoms) == 1
    atoms.calc = BubbleCalculator()
    ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)  # every image summed
    assert atoms.get_potential_energy() == pytest.approx(ref["energy"], rel=1e-12)
    assert np.allclose(atoms.get_forces(), ref["forces"], atol=1e-12)
    assert np.allclose(atoms.get_stress(), ref["stress"], atol=1e-14)
    assert np.allclose(atoms.get_stresses(), ref["stresses"], atol=1e-14)


def test_a_pair_touching_through_two_images_is_refused():
    atoms, L = grown_pair(0.5)  # both images at 0.5 L < a_i + a_j = 0.54 L
    assert contacts(atoms) == 2
    atoms.calc = BubbleCalculator()
    with pytest.raises(MinimumImageError, match="two periodic images"):
        atoms.get_potential_energy()


def test_the_position_free_rule_is_still_there_for_radii_alone():
    from ase_foam.geometry import check_minimum_image

    atoms, L = grown_pair(0.3)
    with pytest.raises(MinimumImageError, match="half the box height"):
        check_minimum_image(atoms.arrays["radii"], box_of(atoms))


@pytest.fixture(scope="module")
def small2d():
    atoms, _ = relaxed_foam(120, dim=2, seed=5, phi=0.85)
    return atoms


def _run_to_end(atoms, stop_rule):
    atoms = atoms.copy()
    atoms.calc = BubbleCalculator()
    dyn = RipeningDynamics(atoms, xi=0.05, alpha=20.0, stop_rule=stop_rule)  # violent ripening
    dyn.run_until(500.0)
    return dyn, atoms


def test_runs_end_at_multiple_contacts_later_than_the_radii_rule(small2d):
    strict, _ = _run_to_end(small2d, "radii")
    paper, atoms = _run_to_end(small2d, "contacts")
    assert strict.stop_reason == "spanning"
    assert paper.stop_reason == "multiple_contacts"
    assert paper.get_time() > strict.get_time()
    box = box_of(atoms)
    a = atoms.arrays["radii"]
    assert max_image_contacts(atoms.positions, a, box.H, box.Hinv, box.ortho, 2, box.min_height / 2, a.max()) >= 2


def test_quasistatic_ripening_uses_the_same_rule(small2d):
    ends = {}
    for rule in ("radii", "contacts"):
        atoms = small2d.copy()
        atoms.calc = BubbleCalculator()
        qr = QuasistaticRipening(atoms, dt=0.05, alpha=20.0, stop_rule=rule)
        qr.run(5000)
        ends[rule] = (qr.stop_reason, qr.get_time())
    assert ends["radii"][0] == "spanning" and ends["contacts"][0] == "multiple_contacts"
    assert ends["contacts"][1] >= ends["radii"][1]


def test_inherent_structures_mark_a_frame_with_multiple_contacts_and_go_on():
    from ase_foam.protocols import inherent_structures

    fine, _ = grown_pair(0.3, seed=1)
    double, _ = grown_pair(0.5, seed=1)
    for k, frame in enumerate((fine, double, fine.copy())):
        frame.info["time"] = float(k)
    out = inherent_structures([fine, double, fine.copy()], fmax=1e-8)
    assert out["multiple_contacts"].tolist() == [False, True, False]
    assert np.isnan(out["U_IS"][1]) and np.isnan(out["z_IS"][1])
    assert np.all(np.isfinite(out["U_IS"][[0, 2]])) and out["U_IS"][0] == out["U_IS"][2]


@pytest.mark.parametrize("minimizer", ["fire", "fire+cg"])
def test_a_quench_that_reaches_multiple_contacts_stops_with_the_error(minimizer):
    """The loops check the two-image rule while they run: minimum-image forces past it are not the model's."""
    from ase_foam.protocols import relax

    # a_i + a_j = 0.54 L at 0.44 L: one contact, whose repulsion pushes the pair past 0.46 L, where the
    # other image touches too
    atoms, L = grown_pair(0.44, radius_fraction=0.27, seed=2)
    atoms.calc = BubbleCalculator()
    assert contacts(atoms) == 1
    with pytest.raises(MinimumImageError, match="two periodic images"):
        relax(atoms, fmax=1e-10, steps=200_000, minimizer=minimizer)
    assert contacts(atoms) >= 2  # stopped where it happened, not after millions of wrong steps
