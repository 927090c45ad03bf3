"""Foam trajectories: ASE's .traj format, and extended XYZ for OVITO.

ASE's Trajectory writes positions, cell, pbc, tags, ``atoms.info`` and the
calculator results (energy, energies, forces, stress, stresses) but silently
drops custom per-atom arrays such as the radii. A *foam frame* therefore keeps

* the radii in ``info['radii']`` (restored to ``arrays['radii']`` by :func:`read`),
* persistent bubble ids in ``tags`` (they survive removals),
* the simulated time in ``info['time']`` and the format version in
  ``info['ase_foam_format']``,
* the energy, the global ``stress`` and, by default, the per-bubble
  ``energies`` and ``stresses`` (``forces`` on request) as calculator
  results, so a frame read back answers ``get_stress()`` without recomputing,
* unwrapped positions, so displacements are exact.

Every writer of the package writes foam frames: :func:`write`,
:class:`FoamTrajectoryWriter`, the dynamics and protocols, and
``ase_foam.optimize.FIRE(trajectory=...)``. ASE's own dynamics and optimizers
write foam frames when handed ``trajectory=Trajectory('md.traj', 'w')`` from
this module instead of a file name.

Reading:

* :func:`read` / :func:`iread` return Atoms with ``arrays['radii']`` and ids
  (tags) restored, from ase_foam .traj files, from extended XYZ written by
  ``ase-foam show --extxyz`` or OVITO (``radius`` and ``id`` columns), and from
  plain ASE trajectories with ``radii=`` given (an ASE MD run keeps the radii
  fixed).
* Plain ``ase.io.read`` and ``ase gui`` open the .traj files too; the radii
  are then in ``info['radii']``, and attaching a
  :class:`~ase_foam.BubbleCalculator` or viewing with
  ``ase.visualize.view(frames, viewer="foam")`` moves them into
  ``arrays['radii']`` (:func:`ase_foam.geometry.adopt_radii`).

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
from ase.calculators.calculator import PropertyNotImplementedError
from ase.calculators.singlepoint import SinglePointCalculator
from ase.io.trajectory import Trajectory as _AseTrajectory
from ase.io.trajectory import TrajectoryReader

from .geometry import NO_RADII_ADVICE, RADII, FoamInputError, adopt_radii

FORMAT_VERSION = 1

# Per-frame properties a ripening trajectory can store, and the default set: the analyses need
# energies and stresses; the global stress is 6 numbers and lets frames answer get_stress().
FRAME_PROPERTIES = ("energy", "energies", "forces", "stress", "stresses")
DEFAULT_FRAME_PROPERTIES = ("energy", "energies", "stress", "stresses")

EXTXYZ_SUFFIXES = (".xyz", ".extxyz")
_ULM_MAGIC = b"- of Ulm"


class FoamTrajectoryError(FoamInputError):
    """A file that is not a readable foam trajectory."""


class FoamFrameCalculator(SinglePointCalculator):
    """The stored results of a foam frame; asking for one that was not stored names the fix.

    ASE's SinglePointCalculator answers a missing property with a bare
    ``PropertyNotImplementedError``; a foam frame knows why it is missing
    (the run chose not to store it) and how to get it.
    """

    name = "foam-frame"

    def get_property(self, name, atoms=None, allow_calculation=True):
        if name not in self.results and allow_calculation:
            stored = ", ".join(sorted(self.results)) or "nothing"
            raise PropertyNotImplementedError(
                f"this foam frame stores {stored}, not {name!r}. Recompute it with "
                "atoms.calc = ase_foam.BubbleCalculator(), or store it when running: "
                f"properties=(..., {name!r}) (ase-foam ripen --properties energies,stresses,{name})"
            )
        return super().get_property(name, atoms, allow_calculation)


def _frame_for_writing(atoms: Atoms, properties: Iterable[str] | None = None) -> Atoms:
    """A copy of ``atoms`` with radii in ``info`` and a single-point calculator."""
    if not adopt_radii(atoms):
        raise FoamInputError("cannot write a foam frame without bubble radii: " + NO_RADII_ADVICE)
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
        # the global stress is the sum of the per-bubble shares (ASE's convention): 6 numbers that
        # let every frame answer get_stress(), whatever property set the writer was given
        if "stresses" in results and "stress" not in results:
            results["stress"] = np.asarray(results["stresses"]).sum(axis=0)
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
    with _AseTrajectory(str(path), "a" if append else "w") as traj:
        for atoms in images:
            traj.write(_frame_for_writing(atoms))


class FoamTrajectoryWriter:
    """Append foam frames to a .traj file, each flushed as it is written.

    Used by the dynamics and the protocols; ``properties`` restricts which
    calculator results go into each frame (None: all present). It has the
    interface of ASE's ``TrajectoryWriter`` (``write(atoms=None)``,
    ``set_description``, ``close``, ``len``), so it can be handed to any ASE
    dynamics or optimizer as ``trajectory=``: their frames then keep the
    radii and ids.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        mode: str = "w",
        properties: Iterable[str] | None = None,
        atoms: Atoms | None = None,
    ):
        if mode not in ("w", "a"):
            raise ValueError(f"mode={mode!r}: a writer opens with 'w' (overwrite) or 'a' (append)")
        self.path = Path(path)
        if mode == "a" and self.path.exists() and self.path.stat().st_size > 0:
            repair(self.path)
        self.properties = None if properties is None else tuple(properties)
        self.atoms = atoms
        self._traj = _AseTrajectory(str(self.path), mode)

    def write(self, atoms: Atoms | None = None, **kwargs) -> None:
        """Write one frame: ``atoms``, or the Atoms given at construction; filters write their atoms."""
        if atoms is None:
            atoms = self.atoms
        if atoms is None:
            raise ValueError("no atoms to write: pass atoms, or give atoms= when opening the writer")
        if kwargs:
            raise TypeError(f"FoamTrajectoryWriter.write takes no extra properties ({sorted(kwargs)})")
        # ASE's optimizers hand over their Optimizable (e.g. a cell filter): write the atoms behind it
        images = atoms.iterimages() if hasattr(atoms, "iterimages") else [atoms]
        for image in images:
            try:
                self._traj.write(_frame_for_writing(image, self.properties))
            except OSError as exc:
                raise OSError(
                    f"could not write a frame to {self.path} ({exc}); the frames written before are intact"
                ) from exc

    def set_description(self, description: dict) -> None:
        """ASE's optimizers describe themselves in the file header (kept as ASE does)."""
        self._traj.set_description(description)

    def close(self) -> None:
        self._traj.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __len__(self) -> int:
        return len(self._traj)


class FoamTrajectoryReader:
    """Random access to the frames of a foam file (.traj or extended XYZ), as foam Atoms."""

    def __init__(self, path: str | os.PathLike, radii: np.ndarray | None = None):
        self.path = Path(path)
        self.radii = radii
        self._n = count_frames(self.path)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index):
        return read(self.path, index, radii=self.radii)

    def __iter__(self):
        return iread(self.path, radii=self.radii)

    def close(self) -> None:
        """Nothing stays open between reads."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def Trajectory(  # noqa: N802 (named like ase.io.Trajectory, which it stands in for)
    path: str | os.PathLike,
    mode: str = "r",
    atoms: Atoms | None = None,
    properties: Iterable[str] | None = None,
):
    """Open a foam trajectory the way ``ase.io.Trajectory`` opens an ASE one.

    ``mode="r"`` gives a :class:`FoamTrajectoryReader` (``len``, indexing,
    iteration, radii restored); ``"w"`` / ``"a"`` a
    :class:`FoamTrajectoryWriter`. Pass the writer as ``trajectory=`` to any
    ASE dynamics or optimizer so its frames keep the radii and ids, e.g.
    ``VelocityVerlet(atoms, 0.01, trajectory=ase_foam.io.Trajectory("md.traj", "w"))``.
    """
    if mode == "r":
        return FoamTrajectoryReader(path)
    return FoamTrajectoryWriter(path, mode, properties=properties, atoms=atoms)


def _restore(atoms: Atoms, radii: np.ndarray | None = None, source: str = "") -> Atoms:
    """A frame as read by ASE -> a foam frame: radii in ``arrays``, ids in tags, results kept."""
    info = atoms.info
    version = info.get("ase_foam_format")
    if version is not None and int(version) > FORMAT_VERSION:
        raise FoamTrajectoryError(
            f"frame was written by a newer ase_foam (format {version} > {FORMAT_VERSION}); upgrade ase_foam"
        )
    if "id" in atoms.arrays:  # extended XYZ (ase-foam show --extxyz, OVITO): ids in a column
        atoms.set_tags(np.asarray(atoms.arrays.pop("id"), dtype=int).reshape(len(atoms)))
    if radii is not None and RADII not in info and RADII not in atoms.arrays and "radius" not in atoms.arrays:
        a = np.asarray(radii, dtype=np.float64)
        if a.shape != (len(atoms),):
            raise FoamTrajectoryError(
                f"radii= holds {a.size} values but a frame of {source or 'the file'} has {len(atoms)} atoms"
            )
        atoms.set_array(RADII, a.copy())
    try:
        found = adopt_radii(atoms)
    except FoamInputError as exc:
        raise FoamTrajectoryError(f"{source}: {exc}") from exc
    if not found:
        raise FoamTrajectoryError(
            f"{source or 'frame'} has no bubble radii (not in info['radii'], arrays['radii'] or a 'radius' "
            "column): not a foam trajectory written by ase_foam. If ASE's own dynamics or optimizer wrote it "
            "(trajectory='x.traj'), the radii were dropped: read it with ase_foam.io.read(path, radii=a) "
            "(ASE MD keeps the radii fixed), and next time pass trajectory=ase_foam.io.Trajectory('x.traj', 'w')"
        )
    if atoms.calc is not None and atoms.calc.results:
        results = dict(atoms.calc.results)
        atoms.calc = FoamFrameCalculator(atoms, **results)
    return atoms


def _is_ulm(path: Path) -> bool:
    with open(path, "rb") as fh:
        magic = fh.read(len(_ULM_MAGIC))
    return magic == _ULM_MAGIC[: len(magic)]  # an empty or half-written header is still a .traj


def _is_extxyz(path: Path) -> bool:
    if path.suffix.lower() in EXTXYZ_SUFFIXES:
        return True
    with open(path, "rb") as fh:
        first = fh.readline(64).strip()
    return first.isdigit() and not _is_ulm(path)


def _read_extxyz(path: Path, index) -> list[Atoms]:
    import ase.io

    try:
        frames = ase.io.read(str(path), index=index, format="extxyz")
    except Exception as exc:
        raise FoamTrajectoryError(f"{path} is not a readable extended XYZ file: {exc}") from exc
    return frames if isinstance(frames, list) else [frames]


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
    """Number of readable frames (a torn last frame is not counted); extended XYZ files too."""
    path = Path(path)
    if path.exists() and path.stat().st_size > 0 and _is_extxyz(path):
        return len(_read_extxyz(path, ":"))
    return _good_frames(path)[1]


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


def read(
    path: str | os.PathLike, index: int | slice | str = -1, radii: np.ndarray | None = None
) -> Atoms | list[Atoms]:
    """Read foam frames: Atoms with ``arrays['radii']`` and ids (tags) restored.

    Parameters
    ----------
    path : str or PathLike
        An ase_foam .traj, an extended XYZ file with a ``radius`` column
        (``ase-foam show --extxyz``, OVITO; ids from its ``id`` column), or a
        plain ASE trajectory together with ``radii``.
    index : int, slice or str
        As for ``ase.io.read``: ``-1`` (last frame), ``":"``, ``"::10"``...
        A list is returned for slices.
    radii : array of shape (N,), optional
        Radii for frames that hold none (trajectories written by ASE's own
        dynamics, which drop the radii; they do not change them either).

    Notes
    -----
    A torn last frame of a .traj is dropped with a warning. Stored results
    (energy, stress, per-bubble energies and stresses, forces when stored)
    come back as a calculator, so ``get_stress()`` answers without
    recomputing; asking for a property that was not stored says how to get
    it. A frame without radii raises :class:`FoamTrajectoryError`.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such trajectory: {path}")
    if isinstance(index, str):
        index = _parse_index(index)
    if path.stat().st_size > 0 and _is_extxyz(path):
        frames = [
            _restore(a, radii, str(path))
            for a in _read_extxyz(path, index if isinstance(index, slice) else slice(None))
        ]
        if isinstance(index, slice):
            return frames
        i = int(index)
        if not -len(frames) <= i < len(frames):
            raise IndexError(f"frame {index} out of range: {path} has {len(frames)} frames")
        return frames[i]
    total, good = _good_frames(path)
    if good < total:
        warnings.warn(f"{path}: dropping {total - good} torn frame(s) at the end", stacklevel=2)
    with TrajectoryReader(str(path)) as reader:
        if isinstance(index, slice):
            return [_restore(reader[i], radii, str(path)) for i in range(*index.indices(good))]
        i = int(index)
        if i < 0:
            i += good
        if not 0 <= i < good:
            raise IndexError(f"frame {index} out of range: {path} has {good} frames")
        return _restore(reader[i], radii, str(path))


def iread(path: str | os.PathLike, index: slice | str = ":", radii: np.ndarray | None = None):
    """Iterate over foam frames without holding them all in memory (.traj; extended XYZ is read whole)."""
    path = Path(path)
    if isinstance(index, str):
        index = _parse_index(index)
    if isinstance(index, int):
        index = slice(index, index + 1 if index != -1 else None)
    if path.exists() and path.stat().st_size > 0 and _is_extxyz(path):
        yield from read(path, index, radii=radii)
        return
    total, good = _good_frames(path)
    if good < total:
        warnings.warn(f"{path}: dropping {total - good} torn frame(s) at the end", stacklevel=2)
    with TrajectoryReader(str(path)) as reader:
        for i in range(*index.indices(good)):
            yield _restore(reader[i], radii, str(path))


def _parse_index(text: str) -> int | slice:
    if ":" not in text:
        return int(text)
    parts = [int(p) if p.strip() else None for p in text.split(":")]
    return slice(*parts)
