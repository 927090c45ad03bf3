"""Every join with ASE (and OVITO's extended XYZ) keeps the radii, the ids and the stored results."""

import io

import ase.io
import numpy as np
import pytest
from ase.calculators.calculator import PropertyNotImplementedError
from ase.md.verlet import VelocityVerlet

from ase_foam import BubbleCalculator, random_foam
from ase_foam import io as fio
from ase_foam.analysis import FoamTrajectory
from ase_foam.cli import main
from ase_foam.dynamics import RipeningDynamics
from ase_foam.geometry import FoamInputError, make_box
from ase_foam.optimize import FIRE
from ase_foam.plotting import write_extxyz


def _foam(n=40, seed=1):
    atoms = random_foam(n, phi=0.9, dim=2, seed=seed)
    atoms.calc = BubbleCalculator()
    return atoms


@pytest.fixture
def run_traj(tmp_path):
    """A short 2D ripening run with the default frame properties."""
    atoms = _foam()
    FIRE(atoms).run(fmax=1e-8)
    path = tmp_path / "run.traj"
    dyn = RipeningDynamics(atoms, xi=0.05, trajectory=path, frame_dt=0.5)
    dyn.run_until(2.0)
    dyn.close()
    return path


def test_plain_ase_read_frames_work_with_the_calculator_and_the_viewer(run_traj, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    foam = fio.read(run_traj, ":")
    plain = ase.io.read(run_traj, ":")
    assert "radii" in plain[-1].info and "radii" not in plain[-1].arrays
    last = plain[-1]
    last.calc = BubbleCalculator()  # adopts info['radii'] at attach time
    assert "radii" in last.arrays and "radii" not in last.info
    assert last.get_potential_energy() == foam[-1].get_potential_energy()
    assert np.allclose(last.get_stress(), foam[-1].get_stress(), rtol=1e-12, atol=0)
    from ase.visualize import view

    fig = view(ase.io.read(run_traj, ":"), viewer="foam", path=str(tmp_path / "view.png"))
    assert fig is not None and (tmp_path / "view.png").stat().st_size > 5000
    # sliced after a plain read: the radii in info no longer match, and the error says what to do
    sliced = ase.io.read(run_traj, -1)[:10]
    with pytest.raises(FoamInputError, match="ase_foam.io.read"):
        sliced.calc = BubbleCalculator()
    bare = random_foam(20, phi=0.9, dim=2, seed=0)
    del bare.arrays["radii"]
    bare.calc = BubbleCalculator()
    with pytest.raises(FoamInputError, match="ase_foam.io.read"):
        bare.get_potential_energy()


def test_fire_and_ase_md_trajectories_keep_the_radii(tmp_path):
    atoms = _foam()
    FIRE(atoms, trajectory=tmp_path / "fire.traj", loginterval=20).run(fmax=1e-6, steps=100)
    frames = fio.read(tmp_path / "fire.traj", ":")
    assert len(frames) >= 2
    assert np.array_equal(frames[-1].arrays["radii"], atoms.arrays["radii"])
    assert np.array_equal(frames[-1].get_tags(), atoms.get_tags())
    # ASE's own MD keeps them when handed a foam writer ...
    md = _foam(seed=2)
    VelocityVerlet(md, 0.01, trajectory=fio.Trajectory(tmp_path / "md.traj", "w"), loginterval=5).run(10)
    back = fio.read(tmp_path / "md.traj", ":")
    assert len(back) == 3 and np.array_equal(back[-1].arrays["radii"], md.arrays["radii"])
    assert np.allclose(back[-1].positions, md.positions)
    # ... and drops them when given a file name: reading says why, and how to recover
    VelocityVerlet(md, 0.01, trajectory=str(tmp_path / "plain.traj"), loginterval=5).run(10)
    with pytest.raises(fio.FoamTrajectoryError, match=r"radii=.*ase_foam.io.Trajectory"):
        fio.read(tmp_path / "plain.traj")
    rescued = fio.read(tmp_path / "plain.traj", ":", radii=md.arrays["radii"])
    assert len(rescued) == 3 and np.array_equal(rescued[0].arrays["radii"], md.arrays["radii"])
    with pytest.raises(fio.FoamTrajectoryError, match="radii= holds 3 values"):
        fio.read(tmp_path / "plain.traj", radii=[1.0, 1.0, 1.0])
    with fio.Trajectory(tmp_path / "md.traj") as reader:
        assert len(reader) == 3 and np.array_equal(reader[-1].arrays["radii"], md.arrays["radii"])


def test_frames_answer_get_stress_and_forces_on_request(run_traj, tmp_path):
    frame = fio.read(run_traj)
    fresh = frame.copy()
    fresh.calc = BubbleCalculator()
    assert np.allclose(frame.get_stress(), fresh.get_stress(), rtol=1e-10, atol=1e-15)
    assert np.allclose(frame.get_stresses().sum(axis=0), frame.get_stress())
    with pytest.raises(PropertyNotImplementedError, match=r"not 'forces'.*BubbleCalculator.*properties"):
        frame.get_forces()
    atoms = _foam()
    path = tmp_path / "forces.traj"
    dyn = RipeningDynamics(atoms, xi=0.05, trajectory=path, frame_dt=0.5, properties=("energies", "forces"))
    dyn.run_until(0.5)
    dyn.close()
    last = fio.read(path)
    fresh = last.copy()
    fresh.calc = BubbleCalculator()
    assert np.allclose(last.get_forces(), fresh.get_forces(), rtol=1e-10, atol=1e-14)
    # 'stress' was not asked for, but frames with per-bubble stresses always get their sum; these have none
    with pytest.raises(PropertyNotImplementedError, match="not 'stress'"):
        last.get_stress()


def test_extxyz_round_trip_frame_selection_wrap_and_cli(run_traj, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    frames = fio.read(run_traj, ":")
    assert main(["show", str(run_traj), "--extxyz", "all.xyz"]) == 0
    back = fio.read("all.xyz", ":")
    assert len(back) == len(frames) == 5
    # ASE writes per-atom columns with 8 decimals (an export format: .traj is the exact one)
    for a, b in zip(frames, back, strict=True):
        assert np.allclose(b.arrays["radii"], a.arrays["radii"], rtol=0, atol=1e-8)
        assert np.array_equal(b.get_tags(), a.get_tags()) and b.get_tags().any()
        assert b.info["time"] == a.info["time"]
        assert np.allclose(b.positions, a.positions, rtol=0, atol=1e-8)
        assert b.get_potential_energy() == a.get_potential_energy()  # per frame: full precision
        assert np.array_equal(b.get_stress(), a.get_stress())
        assert np.allclose(b.get_stresses(), a.get_stresses(), rtol=0, atol=1e-8)
    # --frame picks one frame, --every thins
    assert main(["show", str(run_traj), "--extxyz", "last.xyz", "--frame", "-1"]) == 0
    assert fio.count_frames("last.xyz") == 1 and fio.read("last.xyz").info["time"] == 2.0
    assert main(["show", str(run_traj), "--extxyz", "thin.xyz", "--every", "2"]) == 0
    assert [f.info["time"] for f in fio.read("thin.xyz", ":")] == [0.0, 1.0, 2.0]
    # wrapped positions for OVITO, marked so that MSD analyses are warned off them
    moved = fio.read(run_traj, ":")
    moved[-1].positions[0] += moved[-1].cell[0] * 1.5  # a bubble that crossed the box edge
    moved[-1].calc = None
    write_extxyz("wrapped.xyz", moved, wrap=True)
    w = fio.read("wrapped.xyz", ":")
    frac = w[-1].get_scaled_positions(wrap=False)[:, :2]
    assert np.all((frac >= 0) & (frac < 1))
    with pytest.warns(UserWarning, match="wrapped"):
        FoamTrajectory.load("wrapped.xyz")
    # plain ase.io.read of the extxyz: the 'radius' column is adopted by the calculator
    plain = ase.io.read("all.xyz", -1)
    plain.calc = BubbleCalculator()
    assert plain.get_potential_energy() == pytest.approx(frames[-1].get_potential_energy(), rel=1e-5)
    # the CLI takes extxyz wherever it takes a trajectory
    assert main(["show", "all.xyz", "-o", "snap.png"]) == 0
    args = ["ripen", "all.xyz", "--xi", "0.05", "--duration", "0.5", "--frame-dt", "0.5", "-o", "b.traj"]
    assert main([*args, "--no-progress"]) == 0
    assert [f.info["time"] for f in fio.read("b.traj", ":")] == [2.0, 2.5]
    assert main(["ripen", "--resume", "all.xyz", "--duration", "1", "--no-progress"]) == 2


def test_dynamics_log_says_why_the_run_stopped():
    atoms = random_foam(30, phi=0.9, dim=2, seed=1)
    log = io.StringIO()
    dyn = RipeningDynamics(atoms, xi=0.05, logfile=log, frame_dt=5.0)
    assert not dyn.run_until(400.0)
    last = log.getvalue().splitlines()[-1]
    assert dyn.stop_reason == "multiple_contacts"
    assert last.startswith("# stopped at t = ") and "multiple_contacts" in last and "periodic images" in last


def test_2d_cell_error_gives_the_cell_filter_mask():
    cell = np.diag([10.0, 10.0, 1.0])
    cell[0, 2] = 0.5  # a strain that tilts the plane, as an unmasked cell filter can
    with pytest.raises(FoamInputError, match=r"mask=\[1, 1, 0, 0, 0, 1\]"):
        make_box(cell, 2)
