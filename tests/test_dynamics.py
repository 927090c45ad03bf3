"""RipeningDynamics and QuasistaticRipening: physics, integrators, stability, resume."""

import io
import warnings

import ase.io
import numpy as np
import pytest
from reference import brute_force, ripening_rate

from ase_foam import BubbleCalculator, random_foam
from ase_foam import io as fio
from ase_foam.dynamics import (
    DynamicsDivergedError,
    QuasistaticRipening,
    RipeningDynamics,
    UnstableTimeStepError,
    default_dt,
)
from ase_foam.geometry import sphere_volume
from ase_foam.protocols import relaxed_foam


@pytest.fixture(scope="module")
def minimum3d():
    atoms, _ = relaxed_foam(250, seed=21)
    return atoms


@pytest.fixture(scope="module")
def minimum2d():
    atoms, _ = relaxed_foam(120, dim=2, seed=22)
    return atoms


def fresh(atoms):
    a = atoms.copy()
    a.calc = BubbleCalculator()
    return a


def test_default_dt_is_the_papers():
    assert default_dt(1e-4) == pytest.approx(1e-5)
    assert default_dt(0.01) == pytest.approx(1e-3)
    assert default_dt(0.1) == 1e-3 and default_dt(1.0) == 1e-3


@pytest.mark.parametrize("dim", [3, 2])
def test_euler_matches_brute_force_for_100_steps(dim, minimum3d, minimum2d):
    atoms = fresh(minimum3d if dim == 3 else minimum2d)
    xi, dt = 0.01, 1e-3
    pos = atoms.positions.copy()
    a = atoms.arrays["radii"].copy()
    vol = sphere_volume(a, dim)
    cell = atoms.cell.array
    ids = atoms.get_tags().copy()
    removed = []
    for step in range(100):
        f = brute_force(pos, a, cell, dim)["forces"]
        dv = ripening_rate(pos, a, cell, dim)
        pos = pos + dt * f / xi
        vol = vol + dt * dv
        for k in np.flatnonzero(vol <= 0):  # removal: residual taken from the bubbles it touched
            d = pos - pos[k]
            d -= np.diag(cell) * np.round(d / np.diag(cell))
            touch = (np.linalg.norm(d, axis=1) < a + a[k]) & (vol > 0)
            touch[k] = False
            share = vol * touch if touch.any() else vol * (vol > 0)
            vol = vol + vol[k] * share / share.sum()
            vol[k] = 0.0
            removed.append((step, ids[k]))
        keep = vol > 0
        pos, vol, ids = pos[keep], vol[keep], ids[keep]
        a = np.cbrt(vol * 3 / (4 * np.pi)) if dim == 3 else np.sqrt(vol / np.pi)
    dyn = RipeningDynamics(atoms, xi=xi, dt=dt)
    dyn.run(100)
    assert np.array_equal(atoms.get_tags(), ids)
    assert [r[1] for r in dyn.removals] == [r[1] for r in removed]
    assert np.abs(atoms.positions - pos).max() < 1e-12 * np.abs(pos).max()
    assert np.abs(atoms.arrays["radii"] - a).max() < 1e-12
    assert dyn.get_time() == pytest.approx(0.1, abs=1e-15)


def smooth_lattice():
    """A jammed 4x4 square lattice of slightly polydisperse bubbles (2D), perturbed.

    Every bubble keeps its four contacts throughout, so the right-hand side
    stays smooth and each method shows its textbook order. (In a random foam,
    contacts opening and closing are kinks of the force law, which cap every
    method's observed order near 2; see docs/benchmarks.md.)
    """
    from ase_foam.build import foam_from_positions

    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 2) * 1.8 + 0.9
    pos = np.column_stack([grid + 0.05 * rng.standard_normal(grid.shape), np.zeros(16)])
    atoms = foam_from_positions(pos, 1.0 + 0.05 * rng.standard_normal(16), cell=[7.2, 7.2], dim=2)
    atoms.calc = BubbleCalculator()
    return atoms


def _lattice_error(atoms, ref):
    return np.sqrt(
        np.mean((atoms.positions - ref.positions) ** 2) + np.mean((atoms.arrays["radii"] - ref.arrays["radii"]) ** 2)
    )


@pytest.fixture(scope="module")
def lattice_reference():
    xi, T = 0.1, 0.5
    ref = smooth_lattice()
    RipeningDynamics(ref, xi=xi, dt=T / 8192, integrator="rk4", stability="ignore", min_bubbles=1).run(8192)
    assert np.all(ref.calc.get_coordination(ref) == 4)
    return xi, T, ref


@pytest.mark.parametrize("method,order", [("euler", 1), ("heun", 2), ("rk4", 4), ("ros1", 1), ("ros2", 2)])
def test_order_of_convergence(method, order, lattice_reference):
    xi, T, ref = lattice_reference
    dts = np.array([T / 8, T / 16, T / 32, T / 64])
    errors = []
    for dt in dts:
        a = smooth_lattice()
        RipeningDynamics(a, xi=xi, dt=dt, integrator=method, stability="ignore", min_bubbles=1).run(int(round(T / dt)))
        errors.append(_lattice_error(a, ref))
    slopes = np.diff(np.log(errors)) / np.diff(np.log(dts))
    assert slopes[-2:].mean() == pytest.approx(order, abs=0.3), (errors, slopes)


def test_adaptive_meets_its_tolerance(lattice_reference):
    xi, T, ref = lattice_reference
    errs, steps = [], []
    for rtol in (1e-3, 1e-5, 1e-7):
        a = smooth_lattice()
        dyn = RipeningDynamics(a, xi=xi, integrator="bs23", rtol=rtol, min_bubbles=1)
        dyn.run_until(T)
        assert dyn.get_time() == T
        # RMS displacement error in mean radii, the controller's own norm: the
        # local tolerance per step keeps the global error at a few rtol
        err = np.sqrt(np.mean((a.positions - ref.positions)[:, :2] ** 2)) / a.arrays["radii"].mean()
        errs.append(err)
        steps.append(dyn.nsteps)
        assert err < 3 * rtol
    assert errs[0] > errs[1] > errs[2] and steps[0] < steps[1] < steps[2]


def test_volume_conserved_with_removals_and_ids_stable(minimum2d):
    atoms = fresh(minimum2d)
    ids0 = set(atoms.get_tags().tolist())
    v0 = sphere_volume(atoms.arrays["radii"], 2).sum()
    dyn = RipeningDynamics(atoms, xi=0.05, alpha=0.5)  # fast ripening: removals within a short run
    dyn.run_until(8.0)
    assert len(dyn.removals) > 0
    assert len(atoms) == len(ids0) - len(dyn.removals)
    gone = {r[1] for r in dyn.removals}
    assert set(atoms.get_tags().tolist()) == ids0 - gone
    assert len(set(atoms.get_tags().tolist())) == len(atoms)
    assert np.all(atoms.arrays["radii"] > 0)
    v1 = dyn.vol.sum()
    assert abs(v1 - v0) / v0 < 1e-13
    times = [r[0] for r in dyn.removals]
    assert times == sorted(times) and all(0 < t <= 8.0 for t in times)


@pytest.mark.parametrize("with_ids", [True, False], ids=["tags", "no-tags"])
def test_scattered_input_is_put_in_z_order_and_runs_as_the_ordered_foam(with_ids, minimum3d, monkeypatch):
    import ase_foam.calculator as calc_mod

    monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 100)  # the small foam counts as large
    monkeypatch.setattr(calc_mod, "OWNED_SORT_MIN_BUBBLES", 100)
    monkeypatch.setattr(calc_mod, "SORT_SPREAD", 4.0)  # and its small box as wide enough to scatter
    ordered = fresh(minimum3d)
    ordered.set_tags(np.arange(len(ordered)))
    perm = np.random.default_rng(5).permutation(len(ordered))
    shuffled = ordered[perm]
    if not with_ids:
        shuffled.set_tags(0)  # ids are given in the order handed over: 0, 1, ... = perm's positions
    ids_of_input = shuffled.get_tags().copy() if with_ids else np.arange(len(shuffled))
    input_positions = {int(t): p.copy() for t, p in zip(ids_of_input, shuffled.positions, strict=True)}
    assert calc_mod.scattered_order(calc_mod.foam_state(shuffled))
    assert not calc_mod.scattered_order(calc_mod.foam_state(ordered))
    dyn = RipeningDynamics(shuffled, xi=0.05, alpha=0.05)
    assert not calc_mod.scattered_order(calc_mod.foam_state(shuffled))  # now in Z-order
    for t, p in zip(shuffled.get_tags(), shuffled.positions, strict=True):  # each id kept its own bubble
        np.testing.assert_array_equal(p, input_positions[int(t)])
    ref = RipeningDynamics(ordered, xi=0.05, alpha=0.05)
    dyn.run(200)
    ref.run(200)
    ids = shuffled.get_tags() if with_ids else perm[shuffled.get_tags()]  # the ordered foam's ids
    by_id = np.argsort(ids)
    assert np.array_equal(ids[by_id], ordered.get_tags())
    np.testing.assert_allclose(shuffled.positions[by_id], ordered.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(shuffled.arrays["radii"][by_id], ordered.arrays["radii"], rtol=0, atol=1e-12)


def test_quasistatic_runs_put_scattered_input_in_z_order_too(minimum3d, monkeypatch):
    import ase_foam.calculator as calc_mod
    from ase_foam.quasistatic import ImplicitRipening

    monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 100)
    monkeypatch.setattr(calc_mod, "OWNED_SORT_MIN_BUBBLES", 100)
    monkeypatch.setattr(calc_mod, "SORT_SPREAD", 4.0)
    for cls, kw in ((QuasistaticRipening, {}), (ImplicitRipening, {"xi": 1e-3})):
        ordered = fresh(minimum3d)
        ordered.set_tags(np.arange(len(ordered)))
        shuffled = ordered[np.random.default_rng(6).permutation(len(ordered))]
        shuffled.calc = BubbleCalculator()
        before = {int(t): p.copy() for t, p in zip(shuffled.get_tags(), shuffled.positions, strict=True)}
        assert calc_mod.scattered_order(calc_mod.foam_state(shuffled))
        cls(shuffled, **kw)
        assert not calc_mod.scattered_order(calc_mod.foam_state(shuffled))
        for t, p in zip(shuffled.get_tags(), shuffled.positions, strict=True):
            np.testing.assert_array_equal(p, before[int(t)])


def test_ripening_off_keeps_radii(minimum3d):
    atoms = fresh(minimum3d)
    a0 = atoms.arrays["radii"].copy()
    atoms.rattle(0.01, seed=1)
    e0 = atoms.get_potential_energy()
    RipeningDynamics(atoms, xi=0.01, ripening=False).run(200)
    assert np.array_equal(atoms.arrays["radii"], a0)
    assert atoms.get_potential_energy() < e0


def _perturbed_minimum(minimum):
    atoms = fresh(minimum)
    atoms.rattle(1e-6, seed=3)
    return atoms


def _bearing_lambda_max(atoms, marginal_force=1e-8):
    """lambda_max of the Hessian of the contacts that carry more force than ``marginal_force``.

    A contact at zero force (a rattler touching, overlap ~1e-12) is one-sided:
    the first half-period of its mode that pulls opens it, so its stiffness
    cannot hold an instability, and past its limit the dynamics only chatter
    at its overlap. On this module's minimum (rows of the list sorted) 22 of 776
    contacts were such, and one pair of them set the full Hessian's
    lambda_max: 6.96 against 4.73.
    """
    import scipy.sparse.linalg as spla

    from ase_foam.elasticity import _contacts, _hessian, _stiffness

    i, j, rij, s, dim, _ = _contacts(atoms)
    eps = float(atoms.calc.parameters["epsilon"])
    bearing = eps * (1.0 - np.linalg.norm(rij, axis=1) / s) / s >= marginal_force
    H = _hessian(_stiffness(rij[bearing], s[bearing], eps, dim), i[bearing], j[bearing], len(atoms), dim)
    return float(spla.eigsh(H, k=1, which="LA")[0][0])


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_stability_boundary_is_where_predicted(method, minimum3d):
    """The explicit methods diverge past c xi / lambda_max of the contacts that carry force, and not before;
    the dynamics' own limit (every contact, the perturbed state's) is at or inside it."""
    from ase_foam.dynamics import REAL_STABILITY_EXTENT

    atoms = _perturbed_minimum(minimum3d)
    xi = 1e-3
    probe = RipeningDynamics(atoms, xi=xi, integrator=method, ripening=False, stability="ignore")
    dt_crit = REAL_STABILITY_EXTENT[method] * xi / _bearing_lambda_max(fresh(minimum3d))
    assert probe.critical_dt() <= dt_crit * (1 + 1e-6)  # conservative where marginal contacts are stiffest
    # just inside: bounded, energy goes down
    inside = _perturbed_minimum(minimum3d)
    e0 = inside.get_potential_energy()
    RipeningDynamics(inside, xi=xi, dt=0.95 * dt_crit, integrator=method, ripening=False, stability="ignore").run(3000)
    assert inside.get_potential_energy() <= e0 * (1 + 1e-9)
    # just outside: the top mode grows, and the run stops with a message naming dt and xi
    outside = _perturbed_minimum(minimum3d)
    dyn = RipeningDynamics(outside, xi=xi, dt=1.05 * dt_crit, integrator=method, ripening=False, stability="ignore")
    with pytest.raises(DynamicsDivergedError, match=r"dt=.*xi=0\.001"):
        dyn.run(20000)
    assert np.all(np.isfinite(outside.positions))


def test_unstable_dt_is_refused_up_front(minimum3d):
    atoms = fresh(minimum3d)
    with pytest.raises(UnstableTimeStepError, match="stability limit"):
        RipeningDynamics(atoms, xi=1e-4, dt=1e-3)
    with pytest.warns(UserWarning, match="stability limit"):
        RipeningDynamics(fresh(minimum3d), xi=1e-4, dt=1e-3, stability="warn")


def test_implicit_method_is_stable_far_beyond_the_explicit_limit(minimum3d):
    atoms = _perturbed_minimum(minimum3d)
    xi = 1e-3
    dt_crit = RipeningDynamics(fresh(minimum3d), xi=xi, ripening=False, stability="ignore").critical_dt()
    dyn = RipeningDynamics(atoms, xi=xi, dt=20 * dt_crit, integrator="ros2", ripening=False)
    dyn.run(200)
    assert np.abs(atoms.positions - minimum3d.positions).max() < 1e-4


def test_trajectory_frames_and_plain_ase_reading(minimum3d, tmp_path):
    atoms = fresh(minimum3d)
    path = tmp_path / "run.traj"
    log = io.StringIO()
    dyn = RipeningDynamics(atoms, xi=0.01, trajectory=path, logfile=log, loginterval=50)
    seen = []
    dyn.attach(lambda: seen.append(dyn.nsteps), interval=20)
    dyn.run(200)
    dyn.close()
    frames = fio.read(path, ":")
    assert [f.info["step"] for f in frames] == [0, 50, 100, 150, 200]
    assert [f.info["time"] for f in frames] == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2])
    assert seen == [0, 20, 40, 60, 80, 100, 120, 140, 160, 180, 200]
    last = frames[-1]
    assert np.allclose(last.positions, atoms.positions)
    assert last.get_stresses().shape == (len(atoms), 6)
    assert last.get_potential_energies().sum() == pytest.approx(last.get_potential_energy())
    # no per-bubble forces unless asked for
    assert "forces" not in last.calc.results
    plain = ase.io.read(path, ":")
    assert len(plain) == 5 and "radii" in plain[0].info
    lines = log.getvalue().strip().splitlines()
    assert lines[0].split()[:3] == ["time", "step", "N"] and len(lines) == 6


def test_kill_and_resume_equals_uninterrupted_run(minimum3d, tmp_path):
    full = fresh(minimum3d)
    dyn = RipeningDynamics(full, xi=0.01, trajectory=tmp_path / "full.traj", loginterval=100)
    dyn.run(600)
    dyn.close()

    part = fresh(minimum3d)
    dyn = RipeningDynamics(part, xi=0.01, trajectory=tmp_path / "part.traj", loginterval=100)
    dyn.run(450)  # killed after frame 4 (step 400); steps 401-450 are lost
    dyn.close()
    path = tmp_path / "part.traj"
    with open(path, "r+b") as fh:  # and the kill tore a frame being written
        fh.seek(0, 2)
        fh.truncate(fh.tell() - 300)
    with pytest.warns(UserWarning, match="torn"):
        resumed = RipeningDynamics.resume(path)
    assert resumed.nsteps == 300
    resumed.run(300)
    resumed.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = fio.read(tmp_path / "full.traj", ":")
        b = fio.read(path, ":")
    assert [f.info["step"] for f in b] == [f.info["step"] for f in a]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.positions, y.positions)
        assert np.array_equal(x.arrays["radii"], y.arrays["radii"])
        assert x.get_potential_energy() == y.get_potential_energy()


def test_resume_refuses_a_non_foam_trajectory(tmp_path):
    atoms = random_foam(250, seed=1)
    fio.write(tmp_path / "x.traj", atoms)
    with pytest.raises(fio.FoamTrajectoryError, match="no RipeningDynamics parameters"):
        RipeningDynamics.resume(tmp_path / "x.traj")


def test_spanning_bubbles_end_the_run(minimum2d):
    atoms = fresh(minimum2d)
    dyn = RipeningDynamics(atoms, xi=0.05, alpha=20.0)  # violent ripening: a bubble soon spans the box
    assert dyn.run_until(200.0) is False
    assert dyn.stop_reason in ("multiple_contacts", "too_few")
    t = dyn.get_time()
    assert dyn.run(100) is False and dyn.get_time() == t  # never continues


def test_scramble_keeps_radii_and_ids_and_relaxes(minimum3d):
    atoms = fresh(minimum3d)
    dyn = RipeningDynamics(atoms, xi=0.01)
    dyn.run(10)
    radii = atoms.arrays["radii"].copy()
    tags = atoms.get_tags().copy()
    dyn.scramble(seed=5)
    e_scrambled = atoms.get_potential_energy()
    assert np.array_equal(atoms.arrays["radii"], radii) and np.array_equal(atoms.get_tags(), tags)
    dyn.ripening = False
    dyn.run(2000)
    assert atoms.get_potential_energy() < 0.5 * e_scrambled


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(xi=-1.0), "xi="),
        (dict(xi=0.0), "QuasistaticRipening"),
        (dict(xi=0.01, dt=0.0), "dt="),
        (dict(xi=0.01, dt=-1e-3), "dt="),
        (dict(xi=0.01, alpha=-0.1), "alpha="),
        (dict(xi=0.01, b_mf=1.0), "b_mf="),
        (dict(xi=0.01, integrator="leapfrog"), "integrator="),
        (dict(xi=0.01, properties=("virial",)), "properties"),
    ],
)
def test_bad_parameters(kwargs, match, minimum3d):
    with pytest.raises(ValueError, match=match):
        RipeningDynamics(fresh(minimum3d), **kwargs)


def test_quasistatic_ripening_stores_minima(minimum3d, tmp_path):
    atoms = fresh(minimum3d)
    path = tmp_path / "qr.traj"
    qr = QuasistaticRipening(atoms, dt=0.5, trajectory=path, loginterval=2)
    qr.run(6)
    qr.close()
    frames = fio.read(path, ":")
    assert [f.info["step"] for f in frames] == [0, 2, 4, 6]
    for f in frames:
        f.calc = BubbleCalculator()
        assert np.linalg.norm(f.get_forces(), axis=1).max() < 1e-10
    assert frames[-1].info["time"] == pytest.approx(3.0)
    assert not np.array_equal(frames[-1].arrays["radii"][:5], frames[0].arrays["radii"][:5])


def test_empty_and_too_small_foams_are_refused(minimum2d):
    from ase_foam.geometry import FoamInputError

    one = fresh(minimum2d)[:1]
    one.arrays["radii"] = minimum2d.arrays["radii"][:1].copy()
    one.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="min_bubbles"):
        RipeningDynamics(one, xi=0.01)
    RipeningDynamics(one, xi=0.01, min_bubbles=1).run(10)  # a lone bubble shrinks and is fine


def test_disk_full_mid_run_stops_with_a_clear_error_and_keeps_frames(minimum3d, tmp_path, monkeypatch):
    atoms = fresh(minimum3d)
    path = tmp_path / "run.traj"
    dyn = RipeningDynamics(atoms, xi=0.01, trajectory=path, loginterval=50)
    dyn.run(100)

    def no_space(data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dyn._writer._traj.backend.fd, "write", no_space, raising=False)
    with pytest.raises(OSError, match="frames written before are intact"):
        dyn.run(100)
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert [f.info["step"] for f in fio.read(path, ":")] == [0, 50, 100]


def test_quasistatic_ripening_converges_in_its_step(minimum3d):
    """The QR ripening step is a numerical parameter: observables converge as dt -> 0."""
    T = 2.0
    results = {}
    for dt in (0.4, 0.2, 0.1, 0.05):
        atoms = fresh(minimum3d)
        qr = QuasistaticRipening(atoms, dt=dt, fmax=1e-10)
        qr.run_until(T)
        results[dt] = (atoms.arrays["radii"].copy(), atoms.get_tags().copy(), atoms.get_potential_energy())
    ref_a, ref_ids, ref_e = results[0.05]
    errs = []
    for dt in (0.4, 0.2, 0.1):
        a, ids, _ = results[dt]
        common, ia, ib = np.intersect1d(ids, ref_ids, return_indices=True)
        errs.append(np.abs(a[ia] - ref_a[ib]).max())
    assert errs[0] > errs[1] > errs[2]  # first order in the ripening step
    assert errs[2] < 1e-3


def test_a_run_that_owns_its_foam_sorts_smaller_scattered_foams_than_the_calculator(monkeypatch):
    """z_order_in_place sorts from OWNED_SORT_MIN_BUBBLES on (one sort per run), the calculator's per-call
    permutation from SORT_MIN_BUBBLES: a foam between the two is sorted by the run and left alone by the
    calculator."""
    import ase_foam.calculator as calc_mod

    monkeypatch.setattr(calc_mod, "SORT_SPREAD", 4.0)
    ordered = random_foam(400, phi=0.8, seed=9)
    shuffled = ordered[np.random.default_rng(2).permutation(len(ordered))]
    monkeypatch.setattr(calc_mod, "SORT_MIN_BUBBLES", 1000)
    monkeypatch.setattr(calc_mod, "OWNED_SORT_MIN_BUBBLES", 300)
    st = calc_mod.foam_state(shuffled)
    assert not calc_mod.scattered_order(st) and calc_mod.scattered_order(st, 300)
    assert calc_mod.z_order_in_place(shuffled)
    assert not calc_mod.scattered_order(calc_mod.foam_state(shuffled), 300)
    monkeypatch.setattr(calc_mod, "OWNED_SORT_MIN_BUBBLES", 500)
    again = ordered[np.random.default_rng(2).permutation(len(ordered))]
    assert not calc_mod.z_order_in_place(again)
