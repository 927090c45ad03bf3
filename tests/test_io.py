"""Foam trajectories: round trips, plain ASE reading, torn frames, bad files."""

import warnings

import ase.io
import numpy as np
import pytest
from ase.calculators.singlepoint import SinglePointCalculator

from ase_foam import BubbleCalculator, random_foam
from ase_foam import io as fio


def _frames(k=4):
    out = []
    atoms = random_foam(250, seed=0)
    for i in range(k):
        a = atoms.copy()
        a.positions += 0.01 * i
        a.arrays["radii"] = atoms.arrays["radii"] * (1 + 0.001 * i)
        a.info["time"] = 0.5 * i
        a.calc = BubbleCalculator()
        a.get_potential_energy()
        a.get_stresses()
        out.append(a)
    return out


def test_round_trip_radii_ids_time_and_results(tmp_path):
    frames = _frames()
    path = tmp_path / "run.traj"
    fio.write(path, frames)
    back = fio.read(path, ":")
    assert len(back) == 4
    for a, b in zip(frames, back, strict=True):
        assert np.array_equal(b.arrays["radii"], a.arrays["radii"])
        assert np.array_equal(b.get_tags(), a.get_tags())
        assert b.info["time"] == a.info["time"]
        assert "radii" not in b.info
        assert b.get_potential_energy() == a.get_potential_energy()
        assert np.array_equal(b.get_stresses(), a.get_stresses())
    last = fio.read(path)
    assert last.info["time"] == 1.5
    assert [a.info["time"] for a in fio.iread(path, "::2")] == [0.0, 1.0]


def test_plain_ase_read_opens_foam_trajectories(tmp_path):
    path = tmp_path / "run.traj"
    fio.write(path, _frames(2))
    images = ase.io.read(path, ":")
    assert len(images) == 2 and len(images[0]) == 250
    assert "radii" in images[0].info  # where the radii live for plain ASE


def test_write_from_single_point_calculator(tmp_path):
    atoms = random_foam(250, seed=1)
    atoms.calc = SinglePointCalculator(atoms, energy=1.25, stresses=np.ones((250, 6)))
    fio.write(tmp_path / "sp.traj", atoms)
    back = fio.read(tmp_path / "sp.traj")
    assert back.get_potential_energy() == 1.25
    assert np.array_equal(back.get_stresses(), np.ones((250, 6)))


def test_append_and_frames_with_different_n(tmp_path):
    path = tmp_path / "run.traj"
    frames = _frames(2)
    fio.write(path, frames[0])
    smaller = frames[1][:-3]
    smaller.arrays["radii"] = frames[1].arrays["radii"][:-3]
    fio.write(path, smaller, append=True)
    back = fio.read(path, ":")
    assert [len(a) for a in back] == [250, 247]
    assert np.array_equal(back[1].get_tags(), frames[1].get_tags()[:-3])


def test_torn_last_frame_is_dropped_and_file_repaired(tmp_path):
    path = tmp_path / "run.traj"
    fio.write(path, _frames(4))
    size = path.stat().st_size
    with open(path, "r+b") as fh:  # a kill mid-write: the last frame's data cut short
        fh.truncate(size - 500)
    with pytest.warns(UserWarning, match="torn"):
        back = fio.read(path, ":")
    assert len(back) == 3
    assert fio.count_frames(path) == 3
    with pytest.warns(UserWarning, match="torn"):
        fio.write(path, _frames(1), append=True)  # repairs, then appends
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = fio.read(path, ":")
    assert len(back) == 4
    assert back[-1].info["time"] == 0.0


def test_garbage_after_last_frame_is_harmless(tmp_path):
    path = tmp_path / "run.traj"
    fio.write(path, _frames(2))
    with open(path, "ab") as fh:
        fh.write(b"\x00garbage from a partial write")
    assert len(fio.read(path, ":")) == 2
    fio.write(path, _frames(1), append=True)
    assert len(fio.read(path, ":")) == 3


def test_not_a_foam_trajectory(tmp_path):
    path = tmp_path / "plain.traj"
    atoms = random_foam(250, seed=0)
    del atoms.arrays["radii"]
    ase.io.write(path, atoms)
    with pytest.raises(fio.FoamTrajectoryError, match="not a foam trajectory"):
        fio.read(path)
    junk = tmp_path / "junk.traj"
    junk.write_bytes(b"this is not a trajectory at all")
    with pytest.raises(fio.FoamTrajectoryError, match="not a readable"):
        fio.read(junk)


def test_newer_format_is_refused(tmp_path):
    atoms = random_foam(250, seed=0)
    frame = fio._frame_for_writing(atoms)
    frame.info["ase_foam_format"] = 99
    ase.io.write(tmp_path / "new.traj", frame)
    with pytest.raises(fio.FoamTrajectoryError, match="newer ase_foam"):
        fio.read(tmp_path / "new.traj")


def test_full_disk_gives_clear_error_and_keeps_earlier_frames(tmp_path, monkeypatch):
    path = tmp_path / "full.traj"
    frames = _frames(3)
    writer = fio.FoamTrajectoryWriter(path, "w")
    writer.write(frames[0])
    writer.write(frames[1])

    def no_space(data):
        raise OSError(28, "No space left on device")

    # the disk fills up: every further write to the file fails
    monkeypatch.setattr(writer._traj.backend.fd, "write", no_space, raising=False)
    with pytest.raises(OSError, match="frames written before are intact"):
        writer.write(frames[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        back = fio.read(path, ":")
    assert len(back) == 2
    assert back[1].info["time"] == frames[1].info["time"]
