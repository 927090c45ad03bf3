"""Initial states, random quenches, inherent structures, the RQ ensemble."""

import numpy as np
import pytest

from ase_foam import BubbleCalculator, protocols, random_foam
from ase_foam import io as fio


def test_relaxed_foam_is_a_minimum():
    atoms, res = protocols.relaxed_foam(250, seed=3)
    assert res.reason == "converged"
    assert res.max_force < 1e-10
    assert atoms.info["time"] == 0.0
    assert res.mean_z > 4


def test_random_quench_records_its_path_and_leaves_the_snapshot_alone(tmp_path):
    snap, _ = protocols.relaxed_foam(250, seed=4)
    before = snap.positions.copy()
    path = tmp_path / "rq.traj"
    minimum, res = protocols.random_quench(snap, seed=11, trajectory=path, interval=200)
    assert np.array_equal(snap.positions, before)
    assert res.reason in ("converged", "unjammed")
    frames = fio.read(path, ":")
    assert len(frames) >= 2
    assert frames[0].info["step"] == 0 and frames[-1].info["step"] == res.steps
    energies = np.array([f.get_potential_energy() for f in frames])
    assert energies[0] > 10 * energies[-1]  # starts far above the IS
    assert frames[-1].get_stress().shape == (6,)
    assert np.array_equal(frames[-1].arrays["radii"], snap.arrays["radii"])
    # same seed, same minimum
    again, res2 = protocols.random_quench(snap, seed=11)
    assert np.array_equal(again.positions, minimum.positions)
    other, _ = protocols.random_quench(snap, seed=12)
    assert not np.allclose(other.positions, minimum.positions)


def test_inherent_structures_do_not_touch_the_run(tmp_path):
    atoms = random_foam(250, seed=5)
    atoms.calc = BubbleCalculator()
    frames = []
    for k in range(3):
        a = atoms.copy()
        a.positions += 0.05 * k
        a.info["time"] = float(k)
        frames.append(a)
    path = tmp_path / "run.traj"
    fio.write(path, frames)
    size = path.stat().st_size
    out = protocols.inherent_structures(path, every=2, output=tmp_path / "is.traj")
    assert path.stat().st_size == size
    assert list(out["frame"]) == [0, 2] and list(out["time"]) == [0.0, 2.0]
    assert np.all(out["U_IS"] <= out["U"])
    is_frames = fio.read(tmp_path / "is.traj", ":")
    assert [f.info["source_frame"] for f in is_frames] == [0, 2]


def test_rq_ensemble_resumes_where_it_stopped(tmp_path, monkeypatch):
    snaps = [protocols.relaxed_foam(250, seed=s)[0] for s in (6, 7)]
    full = protocols.rq_ensemble(snaps, tmp_path / "full.traj", n_per_snapshot=2, seed=1)
    assert len(full) == 4

    calls = {"n": 0}
    real = protocols.random_quench

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # the user pressed Ctrl-C mid-build
        return real(*args, **kwargs)

    monkeypatch.setattr(protocols, "random_quench", flaky)
    with pytest.raises(KeyboardInterrupt):
        protocols.rq_ensemble(snaps, tmp_path / "part.traj", n_per_snapshot=2, seed=1)
    assert fio.count_frames(tmp_path / "part.traj") == 2
    monkeypatch.setattr(protocols, "random_quench", real)
    resumed = protocols.rq_ensemble(snaps, tmp_path / "part.traj", n_per_snapshot=2, seed=1)
    assert resumed == full
    a = fio.read(tmp_path / "full.traj", ":")
    b = sorted(fio.read(tmp_path / "part.traj", ":"), key=lambda x: (x.info["snapshot"], x.info["replica"]))
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.positions, y.positions)


def test_scramble_keeps_radii_and_ids():
    atoms = random_foam(250, seed=8)
    radii = atoms.arrays["radii"].copy()
    tags = atoms.get_tags().copy()
    old = atoms.positions.copy()
    protocols.scramble(atoms, seed=1)
    assert np.array_equal(atoms.arrays["radii"], radii) and np.array_equal(atoms.get_tags(), tags)
    assert not np.allclose(atoms.positions, old)
    frac = atoms.get_scaled_positions(wrap=False)
    assert np.all((frac >= 0) & (frac < 1))


def test_fire_cg_quench_reaches_a_minimum_checked_independently():
    atoms = random_foam(200, phi=0.8, dim=3, seed=4)
    res = protocols.relax(atoms, fmax=1e-10, minimizer="fire+cg")
    assert res.reason == "converged"
    fresh = atoms.copy()
    fresh.calc = BubbleCalculator()
    assert np.linalg.norm(fresh.get_forces(), axis=1).max() < 1e-10
    with pytest.raises(ValueError, match="minimizer"):
        protocols.relax(atoms, minimizer="bfgs")


def test_snapshots_near_a2_picks_matched_sizes_spaced_in_time():
    base = random_foam(30, phi=0.8, dim=3, seed=1, radii=np.linspace(0.9, 1.1, 30))
    frames = []
    for k, scale in enumerate(np.linspace(0.9, 1.1, 41)):
        f = base.copy()
        f.arrays["radii"] = base.arrays["radii"] * scale
        f.info["time"] = 0.5 * k
        frames.append(f)
    target = float(np.mean(base.arrays["radii"])) ** 2
    chosen = protocols.snapshots_near_a2(frames, a2=target, n=4, spacing=1.0)
    times = [f.info["time"] for f in chosen]
    assert times == sorted(times) and np.all(np.diff(times) >= 1.0)
    assert 10.0 in times  # the frame at exactly the target
    assert max(abs(np.mean(f.arrays["radii"]) ** 2 - target) for f in chosen) < 0.05 * target
    with pytest.raises(ValueError, match="only"):
        protocols.snapshots_near_a2(frames, a2=target, n=30, spacing=1.0)
