"""Sheared foams: Lees-Edwards cell, sheared dynamics, quasistatic shear, lock-in (ase_foam.shear)."""

import numpy as np
import pytest

from ase_foam import BubbleCalculator, FoamInputError, io
from ase_foam import integrators as I  # noqa: N812
from ase_foam import shear as S
from ase_foam.dynamics import RipeningDynamics
from ase_foam.elasticity import dynamic_moduli, static_moduli
from ase_foam.minimize import minimize
from ase_foam.protocols import relaxed_foam
from ase_foam.shear import OscillatoryShear, QuasistaticShear, SteadyShear, StressRecorder, lock_in, shear_atoms


@pytest.fixture(scope="module")
def jammed2d():
    atoms, _ = relaxed_foam(100, phi=0.88, dim=2, seed=3, fmax=1e-10)
    minimize(atoms, fmax=1e-12)
    return atoms


def test_numba_indices_match_the_integrators():
    assert (S._P_XI, S._P_ALPHA, S._P_BMF, S._P_EPS, S._P_RIPEN, S._P_MAXDISP) == (
        I.P_XI, I.P_ALPHA, I.P_BMF, I.P_EPS, I.P_RIPEN, I.P_MAXDISP,
    )  # fmt: skip
    assert (S._F_T, S._F_DT, S._F_ENERGY, S._F_MEANA) == (I.F_T, I.F_DT, I.F_ENERGY, I.F_MEANA)
    assert (S._C_EVALS, S._C_BUILDS, S._C_ACCEPTED, S._C_HAVEK1) == (I.C_EVALS, I.C_BUILDS, I.C_ACCEPTED, I.C_HAVEK1)
    assert (S._RUNNING, S._REMOVAL, S._SPANNING, S._DIVERGED, S._COINCIDENT) == (
        I.RUNNING, I.REMOVAL, I.SPANNING, I.DIVERGED, I.COINCIDENT,
    )  # fmt: skip


@pytest.mark.parametrize("dim", [2, 3])
def test_remap_conserves_energy_and_forces(dim, jammed2d):
    from conftest import dense_foam

    atoms = jammed2d.copy() if dim == 2 else dense_foam(200, 3, phi=0.7, seed=4)
    shear_atoms(atoms, 0.45)  # tilt 0.45 L_x, just below the remap
    lx = atoms.cell[0, 0]
    atoms.calc = BubbleCalculator()
    before = atoms.get_potential_energy(), atoms.get_forces(), atoms.get_stress()
    flipped = atoms.copy()
    cell = flipped.cell.array.copy()
    cell[1, 0] -= lx  # b - a: the same lattice, tilt -0.55 L_x
    flipped.set_cell(cell, scale_atoms=False)
    flipped.calc = BubbleCalculator()
    assert flipped.get_potential_energy() == pytest.approx(before[0], rel=1e-12)
    np.testing.assert_allclose(flipped.get_forces(), before[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(flipped.get_stress(), before[2], rtol=0, atol=1e-14)
    shear_atoms(atoms, 0.1)  # through the remap: 0.55 L_x becomes -0.45 L_x
    assert atoms.cell[1, 0] == pytest.approx(-0.45 * lx, rel=1e-12)


def test_affine_shear_through_the_remap_gives_the_analytic_crystal_stress():
    from test_elasticity import square_lattice

    ell, s = 0.9, 1.0
    atoms = square_lattice(m=6, spacing=ell)
    L = atoms.cell[0, 0]
    # strain gamma + 1 tilts by L_y = L_x beyond gamma: after the remap the same lattice as gamma
    for gamma in (0.2, 1.2, -0.85):
        a = atoms.copy()
        shear_atoms(a, gamma)
        assert abs(a.cell[1, 0]) <= L / 2 + 1e-12
        a.calc = BubbleCalculator()
        g = gamma - np.rint(gamma)  # the y bonds of the remapped lattice
        r = ell * np.hypot(1, g)
        sxy = -(1 - r / s) / s * (ell * g / np.hypot(1, g)) / ell**2 if r < s else 0.0
        assert a.get_stress()[5] == pytest.approx(sxy, rel=1e-12, abs=1e-15)


def test_oscillatory_shear_matches_linear_response(jammed2d):
    xi, omega, g0, dt = 0.1, 3.0, 1e-5, 0.002
    expected = dynamic_moduli(jammed2d, omega, xi)
    atoms = jammed2d.copy()
    dyn = RipeningDynamics(atoms, xi=xi, dt=dt, integrator="heun", ripening=False, shear=OscillatoryShear(g0, omega))
    period = 2 * np.pi / omega
    rec = StressRecorder(dyn)
    dyn.attach(rec, interval=10)
    dyn.run(int(round(6 * period / dt)))
    r = rec.arrays()
    keep = r["t"] > 2 * period
    li = lock_in(r["t"][keep], r["stress"][keep, 5], g0, omega)
    assert li.G_storage == pytest.approx(expected.real, rel=1e-3)
    assert li.G_loss == pytest.approx(expected.imag, rel=2e-3)
    assert li.residual < 1e-2
    # the affine limit bounds it from above, the static modulus from below
    m = static_moduli(jammed2d)
    assert m.G < li.G_storage < m.G_affine
    assert np.max(np.abs(r["strain"] - g0 * np.sin(omega * r["t"]))) < 1e-15


def test_lock_in_phase_of_viscous_and_elastic_signals():
    t = np.linspace(0, 20 * np.pi, 4001)
    g0, omega, eta, G = 1e-3, 1.0, 0.7, 0.2
    gamma_dot = g0 * omega * np.cos(omega * t)
    viscous = lock_in(t, eta * gamma_dot + 0.3, g0, omega)  # sigma = eta gamma_dot (+ a pre-stress)
    assert viscous.phase_deg == pytest.approx(90.0, abs=1e-9)
    assert viscous.G_loss == pytest.approx(eta * omega, rel=1e-12)
    elastic = lock_in(t, G * g0 * np.sin(omega * t), g0, omega)
    assert elastic.phase_deg == pytest.approx(0.0, abs=1e-9)
    assert elastic.G_storage == pytest.approx(G, rel=1e-12)


def test_linear_response_is_viscous_where_the_foam_cannot_store_stress(jammed2d):
    # the non-affine excess over the static modulus, G* - G, is 90 degrees out of phase at low omega
    xi = 0.1
    m = static_moduli(jammed2d)
    w = np.array([1e-5, 1e-4])
    excess = dynamic_moduli(jammed2d, w, xi) - m.G
    phase = np.degrees(np.angle(excess))
    assert np.all(phase > 89.0)
    assert excess[1].imag / excess[0].imag == pytest.approx(10.0, rel=1e-2)  # G'' = eta omega


def test_steady_shear_run_resumes_bit_exactly_through_a_remap(jammed2d, tmp_path):
    kw = dict(xi=0.1, dt=0.01, shear=SteadyShear(0.5), loginterval=50)
    a = jammed2d.copy()
    d = RipeningDynamics(a, trajectory=tmp_path / "full.traj", **kw)
    d.run(200)
    d.close()
    b = jammed2d.copy()
    d = RipeningDynamics(b, trajectory=tmp_path / "part.traj", **kw)
    d.run(100)
    d.close()
    d2 = RipeningDynamics.resume(tmp_path / "part.traj")
    d2.run(100)
    d2.close()
    np.testing.assert_array_equal(d2.atoms.positions, a.positions)
    np.testing.assert_array_equal(d2.atoms.cell.array, a.cell.array)
    frames = io.read(tmp_path / "part.traj", ":")
    strain = [f.info["shear_strain"] for f in frames]
    assert strain == pytest.approx([0.0, 0.25, 0.5, 0.75, 1.0])
    tilts = [f.cell[1, 0] / f.cell[0, 0] for f in frames]
    assert tilts == pytest.approx([0.0, 0.25, 0.5, -0.25, 0.0], abs=1e-12)  # remapped past L_x/2
    assert all(f.info["dynamics"]["shear"]["kind"] == "steady" for f in frames)
    # volume is conserved with shear and ripening together
    v = [f.info.get("volumes") for f in io.read(tmp_path / "full.traj", ":")]
    assert np.sum(d2.vol) == pytest.approx(np.sum(np.pi * jammed2d.arrays["radii"] ** 2), rel=1e-13)
    assert v is not None


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_zero_rate_shear_reproduces_the_unsheared_run(jammed2d, integrator):
    # 150 steps hold a removal; the two loops differ by round-off (~1e-15) until a contact forms (after ~200
    # steps here), whose 2D overlap chord, ~sqrt(overlap), magnifies it to 1e-12-1e-9 (seen on two nearby minima)
    a = jammed2d.copy()
    plain = RipeningDynamics(a, xi=0.1, dt=0.01, integrator=integrator)
    plain.run(150)
    b = jammed2d.copy()
    dyn = RipeningDynamics(b, xi=0.1, dt=0.01, integrator=integrator, shear=SteadyShear(0.0))
    dyn.run(150)
    assert len(plain.removals) == len(dyn.removals) == 1
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-13)
    np.testing.assert_allclose(b.arrays["radii"], a.arrays["radii"], rtol=1e-12)


def test_unsheared_dynamics_uses_the_plain_integrator(jammed2d):
    dyn = RipeningDynamics(jammed2d.copy(), xi=0.1)
    assert dyn.shear is None and dyn._integrate is I.advance
    assert "shear" not in dyn.todict()


def test_quasistatic_shear_step_gives_the_static_modulus(jammed2d, tmp_path):
    G = static_moduli(jammed2d).G
    s0 = jammed2d.get_stress()[5]
    a = jammed2d.copy()
    qs = QuasistaticShear(a, SteadyShear(1e-5), dt=1.0, fmax=1e-12, trajectory=tmp_path / "qs.traj",
                          properties=("energy", "stress"))  # fmt: skip
    qs.run(1)
    qs.close()
    q2 = QuasistaticShear.resume(tmp_path / "qs.traj")
    q2.run(1)
    q2.close()
    frames = io.read(tmp_path / "qs.traj", ":")
    assert [f.info["shear_strain"] for f in frames] == pytest.approx([0.0, 1e-5, 2e-5])
    slope = (frames[1].get_stress()[5] - s0) / 1e-5
    assert slope == pytest.approx(G, rel=1e-3)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SteadyShear(float("nan")), "finite"),
        (lambda: SteadyShear(np.inf), "finite"),
        (lambda: OscillatoryShear(1e-3, 0.0), "omega"),
        (lambda: OscillatoryShear(-1e-3, 1.0), "gamma0"),
    ],
)
def test_bad_protocols_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_cells_and_integrators_are_refused(jammed2d):
    with pytest.raises(ValueError, match="does not support shear"):
        RipeningDynamics(jammed2d.copy(), xi=0.1, integrator="bs23", shear=SteadyShear(1e-3))
    with pytest.raises(TypeError, match="protocol"):
        RipeningDynamics(jammed2d.copy(), xi=0.1, shear=1e-3)
    wrong = jammed2d.copy()
    cell = wrong.cell.array.copy()
    cell[0, 1] = 0.2 * cell[0, 0]  # a tilted in y: the gradient would not be y
    wrong.set_cell(cell, scale_atoms=False)
    with pytest.raises(FoamInputError, match="Lees-Edwards"):
        RipeningDynamics(wrong, xi=0.1, shear=SteadyShear(1e-3))
    from conftest import dense_foam

    a3 = dense_foam(200, 3, phi=0.5, seed=1)
    cell = a3.cell.array.copy()
    cell[2, 0] = 0.1 * cell[2, 2]  # c tilted: not a Lees-Edwards cell for the xy plane
    a3.set_cell(cell, scale_atoms=False)
    with pytest.raises(FoamInputError, match="shear plane is xy"):
        QuasistaticShear(a3, SteadyShear(1e-3))


def test_quasistatic_shear_with_ripening_conserves_volume(jammed2d):
    a = jammed2d.copy()
    v0 = np.sum(np.pi * a.arrays["radii"] ** 2)
    qs = QuasistaticShear(a, SteadyShear(1e-3), ripening=True, dt=0.5, fmax=1e-10)
    qs.run(4)
    assert qs.time == pytest.approx(2.0) and a.info["shear_strain"] == pytest.approx(2e-3)
    assert np.sum(qs.vol) == pytest.approx(v0, rel=1e-12)
    assert np.abs(a.get_forces()).max() < 1e-9


def test_auto_and_implicit_choices_respect_shear(jammed2d):
    from ase_foam.dynamics import make_ripening

    dyn = RipeningDynamics(jammed2d.copy(), xi=0.1, integrator="auto", shear=SteadyShear(1e-3))
    assert dyn.integrator in S.SHEAR_INTEGRATORS
    with pytest.raises(ValueError, match="no shear"):
        make_ripening(jammed2d.copy(), xi=0.1, integrator="implicit", shear=SteadyShear(1e-3))


def test_make_ripening_with_shear(jammed2d):
    from ase_foam.dynamics import make_ripening

    dyn = make_ripening(jammed2d.copy(), xi=0.1, integrator="auto", shear=SteadyShear(1e-3))
    assert isinstance(dyn, RipeningDynamics) and dyn.integrator in S.SHEAR_INTEGRATORS and dyn.shear is not None


def test_observers_see_the_current_sheared_cell(jammed2d):
    atoms = jammed2d.copy()
    dyn = RipeningDynamics(atoms, xi=0.1, dt=0.01, shear=SteadyShear(0.2))
    seen = []

    def check():
        fresh = atoms.copy()
        fresh.calc = BubbleCalculator()
        seen.append((atoms.get_stress()[5], fresh.get_stress()[5], atoms.cell[1, 0], atoms.get_potential_energy()))

    dyn.attach(check, interval=25)
    dyn.run(200)
    assert len(seen) >= 8 and len({round(s[2], 12) for s in seen}) == len(seen)  # the cell tilts between calls
    for via_dyn, fresh, _, _ in seen:
        assert via_dyn == pytest.approx(fresh, rel=1e-10, abs=1e-15)
