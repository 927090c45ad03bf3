"""Foam trajectories in ASE's .traj format.

ASE's Trajectory writes positions, cell, pbc, tags, ``atoms.info`` and the
calculator results (energy, energies, forces, stress, stresses) but silently
drops custom per-atom arrays such as the radii. A *foam frame* therefore keeps

* the radii in ``info['radii']`` (restored to ``arrays['radii']`` by :func:`read`),
* persistent bubble ids in ``tags`` (they survive removals),
* the simulated time in ``info['time']`` and the format version in
  ``info['ase_foam_format']``,
* unwrapped positions, so displacements are exact.

Plain ``ase.io.read`` and ``ase gui`` open these files; :func:`read` returns
Atoms with the radii restored.

Files are flushed frame by frame. A run killed while writing can leave a
*torn* last frame: :func:`read` detects it, warns and drops it, and
:func:`repair` makes the file appendable again (it hides the torn frame from
the index without touching the good frames).
"""

from __future__ import annotations

import os
import struct
import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator
from ase.io.trajectory import Trajectory, TrajectoryReader

from .geometry import RADII, FoamInputError

FORMAT_VERSION = 1

# Per-frame properties a ripening trajectory can store, and the default set (the analyses need these).
FRAME_PROPERTIES = ("energy", "energies", "forces", "stress", "stresses")
DEFAULT_FRAME_PROPERTIES = ("energy", "energies", "stresses")


class FoamTrajectoryError(FoamInputError):
    """A file that is not a readable foam trajectory."""


def _frame_for_writing(atoms: Atoms, properties: Iterable[str] | None = None) -> Atoms:
    """A copy of ``atoms`` with radii in ``info`` and a single-point calculator."""
    if RADII not in atoms.arrays:
        raise FoamInputError("cannot write a foam frame without atoms.arrays['radii']")
    frame = Atoms(
        numbers=atoms.numbers,
        positions=atoms.positions,
        cell=atoms.cell,
        pbc=atoms.pbc,
        tags=atoms.get_tags(),
        info=dict(atoms.info),
    )
    frame.info["radii"] = np.asarray(atoms.arrays[RADII], dtype=np.float64).copy()
    frame.info["ase_foam_format"] = FORMAT_VERSION
    calc = atoms.calc
    if calc is not None:
        results = {}
        keep = set(properties) if properties is not None else None
        for key, value in getattr(calc, "results", {}).items():
            if keep is None or key in keep:
                results[key] = value
        if results:
            frame.calc = SinglePointCalculator(frame, **results)
    return frame


def write(path: str | os.PathLike, images: Atoms | Iterable[Atoms], append: bool = False) -> None:
    """Write foam frames (any Atoms carrying ``arrays['radii']``) to a .traj file.

    Calculator results present on each Atoms (e.g. a SinglePointCalculator
    with energy and stresses) are written with it. ``append=True`` adds to an
    existing file (repairing a torn last frame first).
    """
    if isinstance(images, Atoms):
        images = [images]
    path = Path(path)
    if append and path.exists() and path.stat().st_size > 0:
        repair(path)
    with Trajectory(str(path), "a" if append else "w") as traj:
        for atoms in images:
            traj.write(_frame_for_writing(atoms))


class FoamTrajectoryWriter:
    """Append foam frames to a .traj file, each flushed as it is written.

    Used by the dynamics and the protocols; ``properties`` restricts which
    calculator results go into each frame (None: all present).
    """

    def __init__(self, path: str | os.PathLike, mode: str = "w", properties: Iterable[str] | None = None):
        self.path = Path(path)
        if mode == "a" and self.path.exists() and self.path.stat().st_size > 0:
            repair(self.path)
        self.properties = None if properties is None else tuple(properties)
        self._traj = Trajectory(str(self.path), mode)

    def write(self, atoms: Atoms) -> None:
        try:
            self._traj.write(_frame_for_writing(atoms, self.properties))
        except OSError as exc:
            raise OSError(
                f"could not write a frame to {self.path} ({exc}); the frames written before are intact"
            ) from exc

    def close(self) -> None:
        self._traj.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __len__(self) -> int:
        return len(self._traj)


def _restore(atoms: Atoms) -> Atoms:
    info = atoms.info
    version = info.get("ase_foam_format", 1 if "radii" in info else None)
    if version is None:
        raise FoamTrajectoryError(
            "frame has no bubble radii (info['radii']): not a foam trajectory written by ase_foam; "
            "use ase.io.read for plain ASE trajectories, or add radii with ase_foam.io.write"
        )
    if int(version) > FORMAT_VERSION:
        raise FoamTrajectoryError(
            f"frame was written by a newer ase_foam (format {version} > {FORMAT_VERSION}); upgrade ase_foam"
        )
    radii = np.asarray(info.pop("radii"), dtype=np.float64)
    if radii.shape != (len(atoms),):
        raise FoamTrajectoryError(f"frame has {len(atoms)} bubbles but {radii.shape} radii: corrupt trajectory")
    atoms.set_array(RADII, radii)
    info.pop("ase_foam_format", None)
    return atoms


def _good_frames(path: Path) -> tuple[int, int]:
    """(frames the index claims, frames that actually read)."""
    with open(path, "rb") as fh:
        magic = fh.read(8)
    if not magic:
        return 0, 0  # created, nothing written yet
    try:
        reader = TrajectoryReader(str(path))
    except Exception as exc:
        if magic == b"- of Ulm"[: len(magic)]:
            return 0, 0  # a trajectory whose header is still being written
        raise FoamTrajectoryError(f"{path} is not a readable ASE trajectory: {exc}") from exc
    with reader:
        total = len(reader)
        good = total
        for i in range(total - 1, -1, -1):
            try:
                atoms = reader[i]
                atoms.get_positions()
                if atoms.calc is not None:
                    for key in atoms.calc.results:
                        np.asarray(atoms.calc.results[key])
            except Exception:
                good = i
                continue
            break
        return total, good


def count_frames(path: str | os.PathLike) -> int:
    """Number of readable frames (a torn last frame is not counted)."""
    return _good_frames(Path(path))[1]


def repair(path: str | os.PathLike) -> int:
    """Hide torn trailing frames from the index so the file can be appended to.

    Returns the number of good frames. Good frames are never modified.
    """
    path = Path(path)
    total, good = _good_frames(path)
    if good < total:
        warnings.warn(
            f"{path}: dropping {total - good} torn frame(s) at the end ({good} good frames kept)", stacklevel=2
        )
        # ULM header: nitems (int64) at byte 32. Frames past it become invisible.
        with open(path, "r+b") as fh:
            fh.seek(32)
            fh.write(struct.pack("<q", good))
    return good


def read(path: str | os.PathLike, index: int | slice | str = -1) -> Atoms | list[Atoms]:
    """Read foam frames: Atoms with ``arrays['radii']`` and ids (tags) restored.

    ``index`` is an int, a slice or a string such as ``":"`` or ``"::10"``
    (a list is returned for slices). A torn last frame is dropped with a
    warning; a frame without radii raises :class:`FoamTrajectoryError`.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such trajectory: {path}")
    total, good = _good_frames(path)
    if good < total:
        warnings.warn(f"{path}: dropping {total - good} torn frame(s) at the end", stacklevel=2)
    if isinstance(index, str):
        index = _parse_index(index)
    with TrajectoryReader(str(path)) as reader:
        if isinstance(index, slice):
            return [_restore(reader[i]) for i in range(*index.indices(good))]
        i = int(index)
        if i < 0:
            i += good
        if not 0 <= i < good:
            raise IndexError(f"frame {index} out of range: {path} has {good} frames")
        return _restore(reader[i])


def iread(path: str | os.PathLike, index: slice | str = ":"):
    """Iterate over foam frames without holding them all in memory."""
    path = Path(path)
    total, good = _good_frames(path)
    if good < total:
        warnings.warn(f"{path}: dropping {total - good} torn frame(s) at the end", stacklevel=2)
    if isinstance(index, str):
        index = _parse_index(index)
    with TrajectoryReader(str(path)) as reader:
        for i in range(*index.indices(good)):
            yield _restore(reader[i])


def _parse_index(text: str) -> int | slice:
    if ":" not in text:
        return int(text)
    parts = [int(p) if p.strip() else None for p in text.split(":")]
    return slice(*parts)
