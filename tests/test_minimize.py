"""Conjugate-gradient finishing of FIRE minimisations, and QR built on it."""

import warnings

import numpy as np
import pytest
from reference import brute_force

from ase_foam import BubbleCalculator, random_foam
from ase_foam import io as fio
from ase_foam.dynamics import QuasistaticRipening
from ase_foam.minimize import CG, minimize
from ase_foam.optimize import FIRE
from ase_foam.protocols import relaxed_foam


@pytest.fixture(scope="module")
def minimum3d():
    atoms, _ = relaxed_foam(250, seed=31)
    return atoms


def fresh(atoms):
    a = atoms.copy()
    a.calc = BubbleCalculator()
    return a


def ripened(atoms, factor=1.004, seed=0):
    """A minimum whose radii changed a little, as after a ripening step: a new minimum is nearby."""
    a = fresh(atoms)
    rng = np.random.default_rng(seed)
    a.arrays["radii"] = a.arrays["radii"] * (factor + 0.002 * rng.standard_normal(len(a)))
    return a


def independent_fmax(atoms) -> float:
    forces = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)["forces"]
    return float(np.linalg.norm(forces, axis=1).max())


def test_fire_cg_reaches_the_tolerance_by_an_independent_force_evaluation(minimum3d):
    a = ripened(minimum3d)
    res = minimize(a, fmax=1e-10, minimizer="fire+cg")
    assert res.converged and res.cg_steps > 0
    assert independent_fmax(a) < 1e-10


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fire_cg_finds_fires_minimum(minimum3d, seed):
    a, b = ripened(minimum3d, seed=seed), ripened(minimum3d, seed=seed)
    ra = minimize(a, minimizer="fire")
    rb = minimize(b, minimizer="fire+cg")
    assert ra.converged and rb.converged and ra.cg_steps == 0
    n = len(a)
    # the same basin: energies equal to round-off, and far fewer steps
    assert abs(a.get_potential_energy() - b.get_potential_energy()) / n < 1e-15
    z_a, z_b = a.calc.get_coordination(a), b.calc.get_coordination(b)
    backbone = (z_a >= 4) & (z_b >= 4)
    shift = (a.positions - b.positions)[backbone]
    gap = np.linalg.norm(shift - np.median(shift, axis=0), axis=1)  # up to the free rigid translation
    # the same minimum: its position is fixed only to ~fmax / lambda along the softest modes
    assert np.quantile(gap, 0.95) < 1e-6 and gap.max() < 1e-3
    assert rb.steps < ra.steps


def test_cg_is_deterministic(minimum3d):
    a, b = ripened(minimum3d), ripened(minimum3d)
    minimize(a)
    minimize(b)
    assert np.array_equal(a.positions, b.positions)


def test_cg_alone_from_a_random_start_descends_to_a_minimum():
    atoms = random_foam(120, phi=0.8, seed=3)
    atoms.calc = BubbleCalculator()
    e0 = atoms.get_potential_energy()
    opt = CG(atoms)
    assert opt.run(fmax=1e-10, steps=200_000)
    assert atoms.get_potential_energy() < e0
    assert independent_fmax(atoms) < 1e-10


def test_cg_escapes_an_unstable_balance():
    """A compressed periodic chain: forces balance by symmetry, but sideways curvature is negative (buckling)."""
    from ase import Atoms

    atoms = Atoms("H4", positions=[[x, 5.0, 5.0] for x in (0.5, 1.5, 2.5, 3.5)], cell=[4.0, 10.0, 10.0], pbc=True)
    atoms.arrays["radii"] = np.full(4, 0.55)
    atoms.calc = BubbleCalculator()
    assert np.linalg.norm(atoms.get_forces(), axis=1).max() < 1e-12
    atoms.positions[1, 1] += 1e-9  # the least push
    e0 = atoms.get_potential_energy()
    res = minimize(atoms, fmax=1e-10, switch_fmax=1.0)  # CG from the start
    assert res.converged and res.cg_steps > 0
    assert atoms.get_potential_energy() < 0.5 * e0  # it buckled


def test_cg_needs_the_bubble_calculator(minimum3d):
    from ase.calculators.emt import EMT

    atoms = minimum3d.copy()
    atoms.calc = EMT()
    with pytest.raises(ValueError, match="BubbleCalculator"):
        CG(atoms)


def test_minimize_refuses_unknown_minimizers(minimum3d):
    with pytest.raises(ValueError, match="minimizer"):
        minimize(fresh(minimum3d), minimizer="newton")


def test_minimize_fire_is_plain_fire(minimum3d):
    a, b = ripened(minimum3d), ripened(minimum3d)
    res = minimize(a, minimizer="fire", variant="fire")
    opt = FIRE(b, variant="fire")
    opt.run(fmax=1e-10, steps=10_000_000)
    assert res.fire_steps == opt.nsteps
    assert np.array_equal(a.positions, b.positions)


def test_qr_with_cg_stores_minima_and_resumes_bit_identically(minimum3d, tmp_path):
    full = fresh(minimum3d)
    qr = QuasistaticRipening(full, dt=0.2, trajectory=tmp_path / "full.traj", loginterval=2)
    qr.run(8)
    qr.close()
    assert qr.cg_steps_total > 0

    part = fresh(minimum3d)
    path = tmp_path / "part.traj"
    qr = QuasistaticRipening(part, dt=0.2, trajectory=path, loginterval=2)
    qr.run(5)  # killed after frame 2 (step 4); step 5 is lost
    qr.close()
    with open(path, "r+b") as fh:  # the kill tore nothing here; resume from the last frame
        fh.seek(0, 2)
    resumed = QuasistaticRipening.resume(path)
    assert resumed.nsteps == 4 and resumed.minimizer == "fire+cg"
    resumed.run(4)
    resumed.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = fio.read(tmp_path / "full.traj", ":")
        b = fio.read(path, ":")
    assert [f.info["step"] for f in b] == [f.info["step"] for f in a] == [0, 2, 4, 6, 8]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.positions, y.positions)
        assert np.array_equal(x.arrays["radii"], y.arrays["radii"])
        assert independent_fmax(y) < 1e-10


def test_qr_resume_refuses_other_trajectories(minimum3d, tmp_path):
    fio.write(tmp_path / "x.traj", fresh(minimum3d))
    with pytest.raises(fio.FoamTrajectoryError, match="QuasistaticRipening"):
        QuasistaticRipening.resume(tmp_path / "x.traj")


def test_qr_paper_protocol_is_available(minimum3d):
    a = fresh(minimum3d)
    qr = QuasistaticRipening(a, dt=0.2, minimizer="fire", variant="fire")
    qr.run(2)
    assert qr.cg_steps_total == 0 and qr.todict()["variant"] == "fire"
    with pytest.raises(ValueError, match="minimizer"):
        QuasistaticRipening(fresh(minimum3d), minimizer="lbfgs")


def test_constraints_are_honoured_or_refused_never_ignored(minimum3d):
    from ase.constraints import FixAtoms

    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.geometry import FoamInputError
    from ase_foam.quasistatic import ImplicitRipening

    a = ripened(minimum3d)
    a.set_constraint(FixAtoms(indices=[0, 1, 2]))
    fixed = a.positions[:3].copy()
    res = minimize(a, fmax=1e-6)  # FIRE's generic path applies the constraint; CG is not used
    assert res.converged and res.cg_steps == 0
    assert np.array_equal(a.positions[:3], fixed)
    with pytest.raises(ValueError, match="constraints"):
        CG(a)
    with pytest.raises(ValueError, match="constraints"):
        FIRE(a, fast=True).run(fmax=1e-6, steps=10)
    for cls, kw in ((RipeningDynamics, dict(xi=1e-2)), (ImplicitRipening, dict(xi=1e-3)), (QuasistaticRipening, {})):
        with pytest.raises(FoamInputError, match="FixAtoms"):
            cls(a, **kw)


def test_fmax_zero_runs_all_steps_as_in_ase(minimum3d):
    a = ripened(minimum3d)
    opt = FIRE(a)
    assert opt.run(fmax=0.0, steps=10) is False
    assert opt.nsteps == 10


def test_resolved_coordination_does_not_depend_on_the_minimiser(minimum3d):
    a, b = ripened(minimum3d, seed=4), ripened(minimum3d, seed=4)
    minimize(a, minimizer="fire")
    minimize(b, minimizer="fire+cg")
    za, zb = a.calc.get_coordination(a, min_force=1e-9), b.calc.get_coordination(b, min_force=1e-9)
    assert abs(za.mean() - zb.mean()) < 0.02
    assert np.all(a.calc.get_coordination(a, min_force=1e-9) <= a.calc.get_coordination(a))


def _cg_floor_state():
    """A weakly jammed 2D foam (23 bubbles, U / N ~ 1e-8) as FIRE hands it to CG at max |F_i| < 1e-5, from a
    quasistatic ripening run: CG from here used to sit at max |F_i| = 1.07e-10 for 2e5 iterations."""
    import json
    from pathlib import Path

    from ase import Atoms

    d = json.loads((Path(__file__).parent / "data" / "cg_round_off_floor_2d.json").read_text())
    atoms = Atoms(f"X{len(d['radii'])}", positions=d["positions"], cell=d["cell"], pbc=d["pbc"])
    atoms.arrays["radii"] = np.array(d["radii"])
    atoms.calc = BubbleCalculator()
    return atoms


def test_cg_that_makes_no_progress_stops_as_stalled_and_fire_finishes():
    from ase_foam.minimize import CG_PATIENCE

    atoms = _cg_floor_state()
    cg = CG(atoms)
    assert not cg.run(fmax=1e-10, steps=20 * CG_PATIENCE)
    assert cg.stop_reason == "stalled" and CG_PATIENCE < cg.nsteps < 5 * CG_PATIENCE
    assert np.linalg.norm(atoms.get_forces(), axis=1).max() < 1e-9  # it wandered at the floor, it did not diverge
    # the policy hands back to FIRE, which converges: a FIRE-grade minimum, found in a bounded number of steps
    again = _cg_floor_state()
    res = minimize(again, fmax=1e-10, switch_fmax=1e-5, steps=50_000)
    assert res.converged and res.handed_back and res.cg_steps < 5 * CG_PATIENCE
    f = brute_force(again.positions, again.arrays["radii"], again.cell.array, 2)["forces"]
    assert np.linalg.norm(f, axis=1).max() < 1e-10
    # a stall below stalled_fmax bounds the FIRE that takes over (a stall above it does not): the same stall
    bounded = minimize(_cg_floor_state(), fmax=1e-10, switch_fmax=1e-5, steps=50_000, stalled_fmax=1.0, stalled_steps=3)
    assert not bounded.converged and bounded.reason == "steps" and bounded.handed_back
    assert bounded.cg_steps == res.cg_steps and bounded.fire_steps == res.fire_steps - rescue_steps(res) + 3
    unbounded = minimize(_cg_floor_state(), fmax=1e-10, switch_fmax=1e-5, steps=50_000, stalled_fmax=1e-12)
    assert unbounded.converged and (unbounded.fire_steps, unbounded.cg_steps) == (res.fire_steps, res.cg_steps)
    # a floor between the stall and fmax: FIRE in two legs, the steps and the minimum of one run, bit for bit
    legs = _cg_floor_state()
    two = minimize(legs, fmax=1e-10, switch_fmax=1e-5, steps=50_000, stalled_fmax=2e-10, stalled_steps=10**6)
    assert two.converged and (two.fire_steps, two.cg_steps) == (res.fire_steps, res.cg_steps)
    assert np.array_equal(legs.positions, again.positions)


def rescue_steps(res) -> int:
    """The FIRE steps after CG of a handed-back minimisation: its first FIRE stops at switch_fmax."""
    first = FIRE(_cg_floor_state())
    first.run(fmax=1e-5, steps=50_000)
    return res.fire_steps - int(first.nsteps)


def test_qr_accepts_a_minimum_short_of_fmax_only_below_its_floor(minimum3d, tmp_path):
    """A minimisation that runs out of steps: below fmax_floor the step stands, counted and warned of; above it,
    or with no floor, the run stops with an error naming the bubble that carries the largest force."""
    budget = dict(dt=0.2, fire_steps=20)  # 20 steps cannot reach 1e-10 after a ripening step
    qr = QuasistaticRipening(fresh(minimum3d), fmax_floor=1.0, trajectory=tmp_path / "loose.traj", **budget)
    with pytest.warns(UserWarning, match=r"accepted at max\|F\| = .* with \d+ contacts"):
        qr.run(1)
    assert len(qr.loose_minima) == 1
    t, f_top = qr.loose_minima[0]
    assert t == pytest.approx(0.2) and qr.fmax < f_top < 1.0
    assert f_top == pytest.approx(np.linalg.norm(qr.atoms.get_forces(), axis=1).max())
    assert fio.read(tmp_path / "loose.traj", -1).info["dynamics"]["fmax_floor"] == 1.0
    assert QuasistaticRipening.resume(tmp_path / "loose.traj").fmax_floor == 1.0
    for floor in (None, 1e-12):
        strict = QuasistaticRipening(fresh(minimum3d), fmax_floor=floor, **budget)
        with pytest.raises(RuntimeError, match=r"ended 'steps' after 20 steps .* largest force is on bubble \d+"):
            strict.run(1)
    with pytest.raises(ValueError, match="fmax_floor"):
        QuasistaticRipening(fresh(minimum3d), fmax_floor=-1.0)
