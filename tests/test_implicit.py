"""ImplicitRipening: adaptive backward-Euler steps of xi dr/dt = F, each a minimisation."""

import warnings
from pathlib import Path

import numpy as np
import pytest

from ase_foam import BubbleCalculator
from ase_foam import io as fio
from ase_foam.dynamics import RipeningDynamics
from ase_foam.geometry import sphere_volume
from ase_foam.protocols import relaxed_foam, scramble
from ase_foam.quasistatic import ImplicitRipening


@pytest.fixture(scope="module")
def minimum3d():
    atoms, _ = relaxed_foam(250, seed=41)
    return atoms


def fresh(atoms):
    a = atoms.copy()
    a.calc = BubbleCalculator()
    a.info["time"] = 0.0
    return a


def rms(a, b):
    common, ia, ib = np.intersect1d(a.get_tags(), b.get_tags(), return_indices=True)
    return float(np.sqrt(np.mean(np.sum((a.positions[ia] - b.positions[ib]) ** 2, axis=1))))


def test_converges_to_the_viscous_trajectory_as_atol_shrinks(minimum3d):
    xi, t = 1e-3, 0.5
    ref = fresh(minimum3d)
    RipeningDynamics(ref, xi=xi, integrator="euler", dt=xi / 20).run_until(t)
    errors = []
    for atol in (1e-2, 1e-3, 1e-4):
        a = fresh(minimum3d)
        ImplicitRipening(a, xi=xi, atol=atol).run_until(t)
        errors.append(rms(a, ref))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-4


def test_steps_are_long_where_the_foam_tracks_its_minimum(minimum3d):
    a = fresh(minimum3d)
    dyn = ImplicitRipening(a, xi=1e-4, atol=1e-3)
    dyn.run_until(1.0)
    paper_steps = 1.0 / (1e-4 / 10)
    assert dyn.n_substeps < paper_steps / 100  # >100x fewer steps than the paper's explicit Euler
    assert np.isfinite(a.get_potential_energy())


def test_rejects_and_recovers_from_a_scrambled_foam(minimum3d):
    """Random positions: huge overlaps, negative curvature everywhere; steps are rejected, the run goes on."""
    a = fresh(minimum3d)
    scramble(a, seed=3)
    u0 = a.get_potential_energy()
    dyn = ImplicitRipening(a, xi=1e-2, atol=1e-3, frame_dt=0.05)
    dyn.run(4)
    assert dyn.n_rejected > 0 and not dyn.terminated
    assert a.get_potential_energy() < 0.5 * u0
    assert np.all(np.isfinite(a.positions))


def test_volume_is_conserved_through_removals(minimum3d):
    a = fresh(minimum3d)
    v0 = sphere_volume(a.arrays["radii"], 3).sum()
    dyn = ImplicitRipening(a, xi=1e-3, frame_dt=1.0)
    dyn.run_until(12.0)
    assert len(dyn.removals) > 0
    assert sphere_volume(a.arrays["radii"], 3).sum() == pytest.approx(v0, rel=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_frames_are_evenly_spaced_and_resume_is_bit_identical(minimum3d, tmp_path, order):
    full = fresh(minimum3d)
    dyn = ImplicitRipening(full, xi=1e-3, frame_dt=0.1, trajectory=tmp_path / "full.traj", order=order)
    dyn.run(6)
    dyn.close()
    part = fresh(minimum3d)
    path = tmp_path / "part.traj"
    dyn = ImplicitRipening(part, xi=1e-3, frame_dt=0.1, trajectory=path, order=order)
    dyn.run(3)
    dyn.close()
    resumed = ImplicitRipening.resume(path)
    assert resumed.nsteps == 3 and resumed.xi == 1e-3 and resumed.order == order
    if order == 2:  # BDF2's history of the last frame travels in a side file
        assert resumed._history and resumed._history[-1][0] == resumed.time
    resumed.run(3)
    resumed.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = fio.read(tmp_path / "full.traj", ":")
        b = fio.read(path, ":")
    assert [round(f.info["time"], 12) for f in a] == [round(0.1 * k, 12) for k in range(7)]
    for x, y in zip(a, b, strict=True):
        assert x.info["time"] == y.info["time"]
        assert np.array_equal(x.positions, y.positions)
        assert np.array_equal(x.arrays["radii"], y.arrays["radii"])


@pytest.mark.parametrize("order", [1, 2])
def test_deterministic(minimum3d, order):
    a, b = fresh(minimum3d), fresh(minimum3d)
    ImplicitRipening(a, xi=1e-3, order=order).run_until(0.5)
    ImplicitRipening(b, xi=1e-3, order=order).run_until(0.5)
    assert np.array_equal(a.positions, b.positions)


def test_bdf2_meets_the_tolerance_in_fewer_steps_than_backward_euler(minimum3d):
    # atol bounds each sub-step's local error, not the run's: at the same atol which method ends nearer
    # the reference depends on the foam (seeds 41-43, atol 3e-4 and 1e-4: either, by up to 2x, and the
    # FIRE minimum of seed 41 differs at round-off between an AVX-512 and an AVX2 machine). What holds on
    # every one: BDF2 takes 25-38% fewer sub-steps, and both end within 0.3-0.95 atol (rms) of the reference.
    xi, t, atol = 1e-3, 1.0, 3e-4
    ref = fresh(minimum3d)
    RipeningDynamics(ref, xi=xi, integrator="euler", dt=xi / 20).run_until(t)
    out = {}
    for order in (1, 2):
        a = fresh(minimum3d)
        dyn = ImplicitRipening(a, xi=xi, atol=atol, order=order)
        dyn.run_until(t)
        out[order] = (rms(a, ref), dyn.n_substeps + dyn.n_rejected)
    assert out[2][1] < 0.85 * out[1][1]
    assert out[1][0] < 1.5 * atol and out[2][0] < 1.5 * atol


def test_bdf2_resume_without_its_side_file_restarts_the_history(minimum3d, tmp_path):
    """A kill between a frame and its history file: the run goes on from one state (valid, not bit-identical)."""
    path = tmp_path / "run.traj"
    dyn = ImplicitRipening(fresh(minimum3d), xi=1e-3, trajectory=path, order=2)
    dyn.run(2)
    dyn.close()
    Path(str(path) + ".bdf2.npz").unlink()
    resumed = ImplicitRipening.resume(path)
    assert resumed._history == []
    resumed.run(2)
    resumed.close()
    assert fio.count_frames(path) == 5 and np.all(np.isfinite(resumed.atoms.positions))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(xi=0.0), "xi"),
        (dict(xi=-1e-3), "xi"),
        (dict(xi=np.nan), "xi"),
        (dict(xi=1e-3, atol=0.0), "atol"),
        (dict(xi=1e-3, h_min=0.1, h_max=0.01), "h_min"),
        (dict(xi=1e-3, frame_dt=-1.0), "frame_dt"),
        (dict(xi=1e-3, order=3), "order"),
    ],
)
def test_bad_parameters(minimum3d, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ImplicitRipening(fresh(minimum3d), **kwargs)


def test_auto_chooses_the_implicit_method_where_it_was_measured_to_win(minimum3d):
    from ase_foam.autoselect import choose_integrator
    from ase_foam.dynamics import make_ripening

    choice = choose_integrator(1e-4, 1000, 1e-3)
    assert choice.method in ("implicit", "bdf2") and choice.rtol is not None
    dyn = make_ripening(fresh(minimum3d), xi=1e-4, integrator="auto")
    assert isinstance(dyn, ImplicitRipening) and dyn.atol == choice.rtol
    assert dyn.order == (2 if choice.method == "bdf2" else 1)
    assert isinstance(make_ripening(fresh(minimum3d), xi=1e-2, integrator="auto"), RipeningDynamics)
    # RipeningDynamics itself never becomes implicit: 'auto' there picks among its own methods
    assert RipeningDynamics(fresh(minimum3d), xi=1e-4, integrator="auto").integrator != "implicit"


def test_implicit_without_ripening_relaxes_at_fixed_volumes(minimum3d):
    from ase_foam.dynamics import make_ripening

    atoms = fresh(minimum3d)
    scramble(atoms, seed=3)
    e0 = atoms.get_potential_energy()
    vol0 = sphere_volume(atoms.get_array("radii"), 3)
    dyn = make_ripening(atoms, xi=1e-4, integrator="implicit", ripening=False)
    dyn.run_until(5.0)
    assert len(atoms) == len(vol0)
    np.testing.assert_allclose(sphere_volume(atoms.get_array("radii"), 3), vol0, rtol=1e-14)
    assert atoms.get_potential_energy() < 0.1 * e0
    assert dyn.todict()["alpha"] == 0.0
