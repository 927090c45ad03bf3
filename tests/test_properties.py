"""Property-based tests (hypothesis) of the Calculator and the dynamics, and determinism."""

import os
import subprocess
import sys

import numpy as np
import pytest
from ase.calculators.fd import calculate_numerical_forces, calculate_numerical_stress
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ase_foam import BubbleCalculator
from ase_foam.build import foam_from_positions
from ase_foam.dynamics import RipeningDynamics
from ase_foam.geometry import sphere_volume

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@st.composite
def foams(draw, dim=None):
    """Random polydisperse periodic foams, 2D or 3D, dense enough to overlap, valid for minimum image."""
    dim = draw(st.sampled_from([2, 3])) if dim is None else dim
    n = draw(st.integers(30, 90) if dim == 3 else st.integers(10, 60))
    seed = draw(st.integers(0, 2**31))
    phi = draw(st.floats(0.4, 1.2))
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.2, 0.5, n)
    side = (np.sum(sphere_volume(radii, dim)) / phi) ** (1 / dim)
    side = max(side, 2.05 * 2 * radii.max())  # keep a_i + a_j < L/2
    pos = rng.random((n, 3)) * side
    if dim == 2:
        pos[:, 2] = 0.0
    return foam_from_positions(pos, radii, cell=[side] * dim, dim=dim)


@settings(max_examples=40, **SETTINGS)
@given(foams())
def test_forces_sum_to_zero_and_energies_add_up(atoms):
    atoms.calc = BubbleCalculator()
    f = atoms.get_forces()
    e = atoms.get_potential_energy()
    scale = max(np.abs(f).max(), 1e-300)
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * scale * len(atoms)
    assert abs(atoms.get_potential_energies().sum() - e) <= 1e-12 * max(e, 1e-300)
    assert np.allclose(atoms.get_stresses().sum(axis=0), atoms.get_stress(), rtol=1e-12, atol=1e-16)


@settings(max_examples=30, **SETTINGS)
@given(foams(), st.data())
def test_energy_invariant_under_translation_and_relabelling(atoms, data):
    atoms.calc = BubbleCalculator()
    e = atoms.get_potential_energy()
    shift = np.array(data.draw(st.lists(st.floats(-50, 50), min_size=3, max_size=3)))
    if not atoms.pbc[2]:
        shift[2] = 0.0
    moved = atoms.copy()
    moved.positions += shift
    moved.calc = BubbleCalculator()
    assert moved.get_potential_energy() == pytest.approx(e, rel=1e-10, abs=1e-14)
    perm = np.random.default_rng(data.draw(st.integers(0, 1000))).permutation(len(atoms))
    relabelled = atoms[perm]
    relabelled.calc = BubbleCalculator()
    assert relabelled.get_potential_energy() == pytest.approx(e, rel=1e-12, abs=1e-14)
    assert np.allclose(relabelled.get_forces(), atoms.get_forces()[perm], rtol=1e-10, atol=1e-14)


@settings(max_examples=6, **SETTINGS)
@given(foams())
def test_forces_and_symmetric_stress_from_finite_differences(atoms):
    atoms.calc = BubbleCalculator()
    f = atoms.get_forces()
    num = calculate_numerical_forces(atoms, eps=1e-7)
    assert np.allclose(f, num, atol=1e-6 * max(np.abs(f).max(), 1e-3))
    s_num = calculate_numerical_stress(atoms, eps=1e-7, voigt=False)
    s = atoms.get_stress(voigt=False)
    tol = 1e-6 * max(np.abs(s).max(), 1e-6)
    assert np.allclose(s_num, s_num.T, atol=tol)
    assert np.allclose(s, s_num, atol=tol)


@settings(max_examples=12, **SETTINGS)
@given(foams(), st.sampled_from(["euler", "heun", "bs23"]))
def test_dynamics_conserves_volume_and_never_stores_a_negative_radius(atoms, method):
    atoms.calc = BubbleCalculator()
    dim = 3 if atoms.pbc[2] else 2
    v0 = sphere_volume(atoms.arrays["radii"], dim).sum()
    dyn = RipeningDynamics(atoms, xi=0.05, alpha=1.0, integrator=method, stability="ignore", min_bubbles=1)
    radii_seen = []
    dyn.attach(lambda: radii_seen.append(atoms.arrays["radii"].min()), interval=20)
    dyn.run(200)
    assert np.all(np.array(radii_seen) > 0)
    assert abs(dyn.vol.sum() - v0) <= 1e-12 * v0
    assert np.all(atoms.arrays["radii"] > 0)


def _run_script(threads: int, path):
    code = (
        "import numpy as np\n"
        "from ase_foam.protocols import relaxed_foam\n"
        "from ase_foam.dynamics import RipeningDynamics\n"
        "atoms, _ = relaxed_foam(250, seed=5)\n"
        f"dyn = RipeningDynamics(atoms, xi=0.01, trajectory={str(path)!r}, loginterval=100)\n"
        "dyn.run(500)\n"
        "dyn.close()\n"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, capture_output=True)


def test_same_seed_gives_bit_identical_trajectories_across_runs_and_thread_counts(tmp_path):
    from ase_foam import io as fio

    paths = [tmp_path / "a.traj", tmp_path / "b.traj", tmp_path / "c.traj"]
    _run_script(1, paths[0])
    _run_script(1, paths[1])
    _run_script(2, paths[2])
    frames = [fio.read(p, ":") for p in paths]
    for other in frames[1:]:
        assert len(other) == len(frames[0])
        for x, y in zip(frames[0], other, strict=True):
            assert np.array_equal(x.positions, y.positions)
            assert np.array_equal(x.arrays["radii"], y.arrays["radii"])
            assert x.get_potential_energy() == y.get_potential_energy()
