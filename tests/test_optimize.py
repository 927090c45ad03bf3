"""FIRE / FIRE 2.0: correctness of minima, fast path = step-by-step path, ASE compatibility."""

import io

import numpy as np
import pytest
from ase.optimize import FIRE as AseFIRE
from reference import brute_contacts, brute_force

from ase_foam import BubbleCalculator, random_foam
from ase_foam.optimize import FIRE


def _foam(n=250, phi=0.75, dim=3, seed=0):
    atoms = random_foam(n, phi=phi, dim=dim, seed=seed)
    atoms.calc = BubbleCalculator()
    return atoms


@pytest.mark.parametrize("variant", ["fire2", "fire"])
def test_converged_state_is_a_minimum_by_brute_force(variant):
    atoms = _foam(seed=1)
    opt = FIRE(atoms, variant=variant)
    assert opt.run(fmax=1e-10, steps=500_000)
    assert opt.stop_reason == "converged"
    ref = brute_force(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)
    assert np.linalg.norm(ref["forces"], axis=1).max() < 1e-10
    assert ref["energy"] > 0
    assert abs(atoms.get_potential_energy() - ref["energy"]) < 1e-12 * ref["energy"]


def test_fire2_energy_rises_only_on_detected_uphill_steps():
    atoms = _foam(seed=2)
    opt = FIRE(atoms, variant="fire2")
    energies = [atoms.get_potential_energy()]
    uphill = [opt.n_uphill]
    for _ in opt.irun(fmax=1e-10, steps=3000):
        energies.append(atoms.get_potential_energy())
        uphill.append(opt.n_uphill)
    energies = np.array(energies)
    flagged = np.diff(uphill) > 0  # flagged[k]: the step taken from state k saw P <= 0
    rises = np.flatnonzero(energies[1:] > energies[:-1] * (1 + 1e-13))
    assert len(rises) > 0  # FIRE does overshoot ...
    # ... but the run's last step has no next step whose power check could catch its overshoot
    for k in rises[rises + 1 < len(flagged)]:
        # a rise is either an overshoot, caught by the next step's power check,
        # or that restart step itself (half step back, then a step from rest)
        caught = k + 1 < len(flagged) and flagged[k + 1]
        assert caught or flagged[k], f"energy rose at step {k} without an uphill restart"
    assert np.sum(flagged) < 0.2 * len(flagged)
    assert energies[-1] < energies[0]


@pytest.mark.parametrize("dim", [2, 3])
def test_below_jamming_ends_unjammed(dim):
    atoms = _foam(n=250 if dim == 3 else 100, phi=0.5, dim=dim, seed=3)
    opt = FIRE(atoms)
    assert opt.run(steps=200_000)
    assert opt.stop_reason == "unjammed"
    assert atoms.get_potential_energy() / len(atoms) < 1e-16


def test_above_jamming_is_jammed_and_at_least_isostatic():
    atoms = _foam(n=300, phi=0.85, dim=3, seed=4)
    opt = FIRE(atoms)
    assert opt.run(steps=500_000)
    assert opt.stop_reason == "converged"
    assert atoms.get_potential_energy() > 0
    z = atoms.calc.get_coordination()
    pairs = brute_contacts(atoms.positions, atoms.arrays["radii"], atoms.cell.array, 3)
    assert 2 * len(pairs) == z.sum()
    non_rattlers = z >= 4
    n_nr = non_rattlers.sum()
    assert z[non_rattlers].mean() >= 2 * 3 * (1 - 1 / n_nr)


@pytest.mark.parametrize("variant", ["fire2", "fire"])
@pytest.mark.parametrize("dim", [2, 3])
def test_fast_path_equals_step_by_step_path(variant, dim, tmp_path):
    a = _foam(n=250 if dim == 3 else 100, dim=dim, seed=5)
    b = a.copy()
    b.calc = BubbleCalculator()
    fast = FIRE(a, variant=variant, trajectory=str(tmp_path / "a.traj"), loginterval=37)
    slow = FIRE(b, variant=variant, fast=False)
    assert fast.fast and not slow.fast
    fast.run(fmax=1e-10, steps=1000)
    slow.run(fmax=1e-10, steps=1000)
    assert fast.nsteps == slow.nsteps == 1000
    assert np.abs(a.positions - b.positions).max() < 1e-12
    assert fast.dt == pytest.approx(slow.dt, rel=1e-12)
    assert a.get_potential_energy() == pytest.approx(b.get_potential_energy(), rel=1e-12)


@pytest.mark.parametrize("dim", [3, 2])
def test_scattered_input_runs_in_z_order_and_keeps_the_users_order(dim, monkeypatch):
    import ase_foam.calculator as calc_mod
    from ase_foam.build import morton_order

    monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 50)  # the small foam counts as large
    monkeypatch.setattr(calc_mod, "SORT_SPREAD", 4.0)  # and its small box as wide enough to scatter
    foam = _foam(n=250 if dim == 3 else 120, dim=dim, seed=4)
    foam.set_tags(np.arange(len(foam)))
    shuffled = foam[np.random.default_rng(7).permutation(len(foam))]
    st = calc_mod.foam_state(shuffled)
    order = morton_order(st.positions @ st.box.Hinv, dim)
    z = shuffled[order]  # what the steps run on: the same arithmetic, bit for bit
    for a in (shuffled, z):
        a.calc = BubbleCalculator()
    assert calc_mod.scattered_order(st) and not calc_mod.scattered_order(calc_mod.foam_state(z))
    tags = shuffled.get_tags().copy()
    opt, ref = FIRE(shuffled), FIRE(z)
    seen = []
    opt.attach(lambda: seen.append(shuffled.positions[0].copy()), interval=20)
    opt.run(fmax=1e-10, steps=60)
    ref.run(fmax=1e-10, steps=60)
    assert opt._order is not None and ref._order is None
    assert np.array_equal(shuffled.get_tags(), tags)  # atoms[i] is still bubble i
    assert np.array_equal(shuffled.positions[order], z.positions)
    assert np.array_equal(shuffled.get_forces()[order], z.get_forces())
    assert np.array_equal(opt.v.reshape(-1, 3)[order], ref.v.reshape(-1, 3))
    assert shuffled.get_potential_energy() == z.get_potential_energy()
    assert len(seen) == 4 and np.array_equal(seen[-1], shuffled.positions[0])  # observers see the user's order
    assert opt.run(fmax=1e-10, steps=100_000) and opt.converged_  # and on to a minimum (2D: unjammed)
    assert opt.stop_reason == "unjammed" or np.linalg.norm(shuffled.get_forces(), axis=1).max() < 1e-10
    assert np.array_equal(shuffled.get_tags(), tags)


def test_irun_yields_every_step_and_observers_fire_on_schedule():
    atoms = _foam(seed=6)
    opt = FIRE(atoms)
    seen = []
    opt.attach(lambda: seen.append(opt.nsteps), interval=10)
    steps = sum(1 for _ in opt.irun(fmax=1e-10, steps=55))
    assert steps == 56  # initial state + 55 steps, as ASE's irun
    assert seen == list(range(0, 56, 10))
    opt2 = FIRE(atoms.copy())
    opt2.atoms.calc = BubbleCalculator()
    seen2 = []
    opt2.attach(lambda: seen2.append(opt2.nsteps), interval=10)
    opt2.run(fmax=1e-10, steps=55)
    assert seen2 == seen


def test_logfile_lines_every_loginterval():
    atoms = _foam(seed=7)
    log = io.StringIO()
    FIRE(atoms, logfile=log, loginterval=25).run(fmax=1e-10, steps=100)
    lines = log.getvalue().strip().splitlines()
    assert len(lines) == 1 + 5  # header + steps 0, 25, 50, 75, 100
    assert lines[-1].split()[1] == "100"


def test_budget_exhausted_returns_false_and_keeps_state():
    atoms = _foam(seed=8)
    e0 = atoms.get_potential_energy()
    opt = FIRE(atoms)
    assert opt.run(fmax=1e-10, steps=50) is False
    assert opt.stop_reason == "steps" and opt.nsteps == 50
    assert atoms.get_potential_energy() < e0
    # continuing picks up where it stopped
    assert opt.run(fmax=1e-10, steps=500_000)
    assert opt.stop_reason == "converged"


def test_generic_path_with_another_calculator():
    from ase.calculators.lj import LennardJones

    from ase_foam.build import foam_from_positions

    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.5
    atoms = foam_from_positions(grid + 0.05 * rng.standard_normal(grid.shape), np.ones(27), cell=[4.5] * 3)
    atoms.calc = LennardJones(sigma=1.0, epsilon=1.0, rc=2.2, smooth=True)
    opt = FIRE(atoms, dt=0.01)
    assert not opt.fast
    assert opt.run(fmax=1e-6, steps=20_000)
    assert np.linalg.norm(atoms.get_forces(), axis=1).max() < 1e-6


def test_same_minima_statistics_as_ase_fire():
    """Same parameters, same random starts: the U_IS distributions must agree.

    ASE's FIRE is the original algorithm (Euler, mixing before the velocity
    update); with its whole-step cap disabled it is our variant="fire". Two
    float paths drift apart by round-off, so compare the 20 minima as samples.
    """
    from scipy.stats import ks_2samp

    ours, theirs = [], []
    for seed in range(20):
        a = random_foam(40, phi=0.95, dim=2, seed=100 + seed)
        b = a.copy()
        a.calc = BubbleCalculator()
        b.calc = BubbleCalculator()
        assert FIRE(a, variant="fire").run(fmax=1e-7, steps=200_000)
        AseFIRE(b, dt=0.1, dtmax=1.0, Nmin=5, finc=1.1, fdec=0.5, astart=0.1, fa=0.99, maxstep=1e9, logfile=None).run(
            fmax=1e-7, steps=200_000
        )
        ours.append(a.get_potential_energy() / len(a))
        theirs.append(b.get_potential_energy() / len(b))
    ours, theirs = np.array(ours), np.array(theirs)
    assert ks_2samp(ours, theirs).pvalue > 0.05
    assert abs(np.mean(ours) - np.mean(theirs)) < 2 * np.std(ours) / np.sqrt(20) + 1e-12
    # most start points even fall into the same basin
    assert np.mean(np.isclose(ours, theirs, rtol=1e-6)) > 0.5


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(variant="bfgs"), "variant"),
        (dict(dt=-0.1), "dt="),
        (dict(dt=0.2, dt_max=0.1), "dt_max"),
        (dict(f_dec=1.5), "f_dec"),
        (dict(variant="fire", dt_min=0.01), "FIRE 2.0 parameter"),
        (dict(maxstep=0.0), "maxstep"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FIRE(_foam(seed=0), **kwargs)


def test_bad_fmax():
    with pytest.raises(ValueError, match="fmax"):
        FIRE(_foam(seed=0)).run(fmax=-1)


def test_the_fire_loop_releases_the_gil():
    """A Dask worker's heartbeat (a thread) must run during a long quench: the jitted loops are nogil."""
    import threading
    import time

    atoms = _foam(n=1500, seed=9)
    FIRE(atoms).run(fmax=0.0, steps=5)  # compile and warm up outside the measurement
    opt = FIRE(atoms)
    worker = threading.Thread(target=opt.run, kwargs=dict(fmax=0.0, steps=4000))  # one jitted call
    t0 = time.perf_counter()
    worker.start()
    gaps, last = [], time.perf_counter()
    while worker.is_alive():
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
        time.sleep(0.001)
    gaps.append(time.perf_counter() - last)  # the main thread may have been blocked until the end
    duration = time.perf_counter() - t0
    assert opt.nsteps == 4000 and duration > 0.2
    assert max(gaps) < 0.25 * duration  # with the GIL held, one gap would span the whole loop
