"""Static moduli by linear response (ase_foam.elasticity)."""

import numpy as np
import pytest
from ase import Atoms

from ase_foam import RADII, BubbleCalculator, FoamInputError
from ase_foam.elasticity import backbone, deform, finite_strain_moduli, static_moduli
from ase_foam.minimize import minimize
from ase_foam.protocols import relaxed_foam


def square_lattice(m: int = 6, spacing: float = 0.9, radius: float = 0.5) -> Atoms:
    """A 2D square crystal of equal bubbles: contacts along x and y only (diagonals too far)."""
    g = np.arange(m) * spacing
    x, y = np.meshgrid(g, g, indexing="ij")
    pos = np.column_stack([x.ravel(), y.ravel(), np.zeros(m * m)])
    L = m * spacing
    atoms = Atoms(["X"] * m * m, positions=pos, cell=np.diag([L, L, 1.0]), pbc=(True, True, False))
    atoms.set_array(RADII, np.full(m * m, radius))
    atoms.calc = BubbleCalculator()
    return atoms


def test_square_crystal_moduli_are_analytic():
    ell, s = 0.9, 1.0
    atoms = square_lattice(spacing=ell)
    m = static_moduli(atoms)
    v1 = -(1 - ell / s) / s  # V'(l)
    # a Bravais lattice deforms affinely: no non-affine correction
    assert m.G == pytest.approx(v1 / ell, rel=1e-12)
    assert m.G_affine == pytest.approx(v1 / ell, rel=1e-12)
    # B = -V dP/dV with P(l) = -V'(l)/l, V = N l^2
    assert m.B == pytest.approx(1 / (2 * s * ell), rel=1e-12)
    assert m.pressure == pytest.approx(-v1 / ell, rel=1e-12)
    assert m.n_rattlers == 0


def test_affine_shear_of_the_crystal_gives_the_analytic_stress():
    ell, s = 0.9, 1.0
    atoms = square_lattice(spacing=ell)
    for gamma in (0.01, 0.1, -0.2):
        sheared = deform(atoms, np.array([[0, 1.0], [0, 0]]), gamma)
        sheared.calc = BubbleCalculator()
        r = ell * np.sqrt(1 + gamma**2)  # the y bonds stretch; the x bonds do not change
        sxy = -(1 - r / s) / s * (ell * gamma / np.sqrt(1 + gamma**2)) / ell**2
        assert sheared.get_stress()[5] == pytest.approx(sxy, rel=1e-12)


@pytest.mark.parametrize("dim, n, phi", [(2, 100, 0.88), (3, 150, 0.85)])
def test_linear_response_equals_relaxed_finite_strain(dim, n, phi):
    atoms, _ = relaxed_foam(n, phi=phi, dim=dim, seed=3, fmax=1e-10)
    minimize(atoms, fmax=1e-12)
    m = static_moduli(atoms)
    f = finite_strain_moduli(atoms, strain=1e-5, fmax=1e-12)
    assert m.solver == "lu"
    assert 0 < m.G < m.G_affine and 0 < m.B < m.B_affine  # relaxation only softens
    assert abs(f.G - m.G) < 1e-6 * abs(m.G)
    assert abs(f.B - m.B) < 1e-6 * abs(m.B)


def test_rattlers_are_removed_iteratively():
    # a chain 0-1-2 hanging off a triangle-rich cluster: z = 1, 2 -> both go, in two sweeps
    i = np.array([0, 1, 3, 3, 3, 4, 4, 5, 2])
    j = np.array([1, 2, 4, 5, 6, 5, 6, 6, 3])
    alive = backbone(7, i, j, dim=2)
    assert alive.tolist() == [False, False, False, True, True, True, True]


def test_not_a_minimum_is_refused():
    atoms = square_lattice()
    atoms.positions[0, 0] += 0.05
    atoms.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="minimum"):
        static_moduli(atoms)
    assert np.isfinite(static_moduli(atoms, check_fmax=None).G)


def test_unjammed_foam_has_zero_moduli():
    atoms = square_lattice(spacing=1.1)  # no overlaps at all
    m = static_moduli(atoms)
    assert m.G == 0.0 and m.B == 0.0 and m.n_backbone == 0


def test_dynamic_moduli_leave_out_a_contact_at_zero_force():
    """A rattler just touching a neighbour (zero force: a one-sided contact, which an oscillation opens) counts
    as free; kept, its stiffness would move G*."""
    from ase_foam.elasticity import dynamic_moduli

    atoms, _ = relaxed_foam(100, phi=0.88, dim=2, seed=3, fmax=1e-10)
    minimize(atoms, fmax=1e-12)
    z = atoms.calc.get_coordination()
    r = int(np.flatnonzero(z == 0)[0])  # a rattler, touching no one
    radii = atoms.arrays["radii"]
    d = atoms.get_distances(r, np.arange(len(atoms)), mic=True, vector=True)
    gap = np.linalg.norm(d, axis=1) - (radii + radii[r])
    gap[r] = np.inf
    k = int(np.argmin(gap))
    touching = atoms.copy()
    touching.positions[r] += d[k] / np.linalg.norm(d[k]) * (gap[k] + 1e-13 * (radii[r] + radii[k]))
    touching.calc = BubbleCalculator()
    pairs, _ = touching.calc.get_contacts(touching)
    assert sorted(pairs[(pairs == r).any(axis=1)].ravel().tolist()) == sorted([r, k])  # one contact, at ~0 force
    free = dynamic_moduli(atoms, 3.0, 0.1)
    assert dynamic_moduli(touching, 3.0, 0.1) == pytest.approx(free, rel=1e-12)
    kept = dynamic_moduli(touching, 3.0, 0.1, marginal_force=0.0)
    assert abs(kept / free - 1) > 1e-5
    with pytest.raises(ValueError, match="marginal_force"):
        dynamic_moduli(atoms, 3.0, 0.1, marginal_force=-1.0)
