"""Foam trajectories as arrays aligned by bubble id, and as MDAnalysis Universes.

MDAnalysis has no reader for ASE .traj, a Universe has a fixed number of
atoms, and bubbles vanish during ripening. :class:`FoamTrajectory` therefore
holds every per-frame quantity as a (T, M, ...) array over the M bubble ids
ever seen, NaN-padded where a bubble is not alive, with an ``alive`` mask:

* ``positions`` (unwrapped), ``radii``, ``stresses`` (the paper's bubble
  stress sigma_i = V * ASE stresses[i], units of energy, Voigt), optional
  ``energies`` and ``coordination``;
* ``times``, ``energy`` (total U), ``n_bubbles``, ``cells``.

:meth:`FoamTrajectory.universe` builds an in-memory Universe (MemoryReader,
unwrapped coordinates, the box of every frame with the file's cell angles)
for any subset of bubbles, with the radii as MDAnalysis's ``radii``
topology attribute (static: the radii at the first frame; per-frame radii
stay in :attr:`FoamTrajectory.radii`) and the persistent bubble ids as
``ids``, so that MDAnalysis's own analyses (EinsteinMSD) run on it. The
other way round, :meth:`FoamTrajectory.from_universe` (and every analysis
of :mod:`ase_foam.analysis`) takes a Universe or an AtomGroup: one built by
:meth:`FoamTrajectory.universe` maps back to the exact float64 data, any
other needs ``radii`` on its topology.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from ase import Atoms

from ..geometry import box_of, get_radii

TrajectoryLike = "str | os.PathLike | FoamTrajectory | Sequence[Atoms]"


@dataclass
class FoamTrajectory:
    """Per-frame foam data aligned by persistent bubble id."""

    times: np.ndarray
    ids: np.ndarray
    alive: np.ndarray
    positions: np.ndarray
    radii: np.ndarray
    energy: np.ndarray
    cells: np.ndarray
    dim: int
    stresses: np.ndarray | None = None
    energies: np.ndarray | None = None
    coordination: np.ndarray | None = None
    source: str = ""
    info: dict = field(default_factory=dict)

    # ----------------------------------------------------------- loading
    @classmethod
    def from_frames(cls, frames: Sequence[Atoms], source: str = "") -> FoamTrajectory:
        """Align a list of foam Atoms (radii in ``arrays['radii']``, ids in tags)."""
        frames = list(frames)
        if not frames:
            raise ValueError("no frames to analyse")
        dim = box_of(frames[0]).dim
        all_ids = np.unique(np.concatenate([f.get_tags() for f in frames]))
        index = {int(i): k for k, i in enumerate(all_ids)}
        T, M = len(frames), len(all_ids)
        alive = np.zeros((T, M), dtype=bool)
        pos = np.full((T, M, 3), np.nan)
        radii = np.full((T, M), np.nan)
        times = np.empty(T)
        energy = np.full(T, np.nan)
        cells = np.empty((T, 3, 3))
        has_stress = all(f.calc is not None and "stresses" in f.calc.results for f in frames)
        has_energies = all(f.calc is not None and "energies" in f.calc.results for f in frames)
        has_z = all("coordination" in f.info for f in frames)
        stresses = np.full((T, M, 6), np.nan) if has_stress else None
        energies = np.full((T, M), np.nan) if has_energies else None
        coordination = np.full((T, M), -1, dtype=np.int64) if has_z else None
        for t, f in enumerate(frames):
            tags = f.get_tags()
            if len(np.unique(tags)) != len(tags):
                raise ValueError(f"frame {t} has repeated bubble ids (tags); ids must be unique per frame")
            cols = np.array([index[int(i)] for i in tags], dtype=np.int64)
            alive[t, cols] = True
            pos[t, cols] = f.positions
            radii[t, cols] = get_radii(f)  # plain ase.io.read frames too (radii in info)
            times[t] = float(f.info.get("time", t))
            cells[t] = f.cell.array
            if f.calc is not None and "energy" in f.calc.results:
                energy[t] = float(f.calc.results["energy"])
            measure = box_of(f).measure
            if has_stress:
                stresses[t, cols] = np.asarray(f.calc.results["stresses"]) * measure
            if has_energies:
                energies[t, cols] = np.asarray(f.calc.results["energies"])
            if has_z:
                coordination[t, cols] = np.asarray(f.info["coordination"])
        if any(f.info.get("positions_wrapped") for f in frames):
            warnings.warn(
                f"{source or 'these frames'}: positions were wrapped into the cell (extxyz written with --wrap); "
                "displacements and MSDs across the box edges are wrong. Analyse the unwrapped .traj instead",
                stacklevel=2,
            )
        return cls(
            times=times,
            ids=all_ids,
            alive=alive,
            positions=pos,
            radii=radii,
            energy=energy,
            cells=cells,
            dim=dim,
            stresses=stresses,
            energies=energies,
            coordination=coordination,
            source=source,
        )

    @classmethod
    def load(cls, path: str | os.PathLike, index: str | slice = ":") -> FoamTrajectory:
        """Read a foam .traj (as written by ase_foam) into aligned arrays."""
        from ..io import read

        frames = read(path, index)
        if isinstance(frames, Atoms):
            frames = [frames]
        return cls.from_frames(frames, source=str(path))

    @classmethod
    def from_universe(cls, group) -> FoamTrajectory:
        """A foam run from an MDAnalysis Universe or AtomGroup.

        A Universe built by :meth:`universe` maps back to its foam's exact
        (float64, NaN-padded) data, restricted to the atoms of ``group``. Any
        other Universe needs the ``radii`` topology attribute
        (``u.add_TopologyAttr('radii', a)``); positions (taken as unwrapped),
        boxes (lengths and angles) and times come from its trajectory, ids
        from ``ids``. A flat one (every z equal) is a 2D foam. It has no
        energies or stresses.
        """
        import MDAnalysis as mda
        from ase.geometry import cellpar_to_cell

        if isinstance(group, mda.Universe):
            u, atoms = group, group.atoms
        elif isinstance(group, mda.AtomGroup):
            u, atoms = group.universe, group
        else:
            raise TypeError(f"expected an MDAnalysis Universe or AtomGroup, got {type(group).__name__}")
        link = getattr(u, "_ase_foam", None)
        if link is not None:
            foam, columns = link
            return foam.subset(columns[atoms.indices])
        if not hasattr(atoms, "radii"):
            raise ValueError(
                "the Universe has no bubble radii: add them as its topology attribute, "
                "u.add_TopologyAttr('radii', a) (one per atom), or analyse the foam trajectory file itself"
            )
        radii = np.asarray(atoms.radii, dtype=np.float64)
        if not np.all(radii > 0):
            raise ValueError("the Universe's radii must all be > 0 (MDAnalysis fills missing radii with 0)")
        T, n = len(u.trajectory), len(atoms)
        pos = np.empty((T, n, 3))
        cells = np.empty((T, 3, 3))
        times = np.empty(T)
        for k, ts in enumerate(u.trajectory):
            pos[k] = atoms.positions
            if ts.dimensions is None:
                raise ValueError(f"frame {k} of the Universe has no box: a foam needs its periodic cell")
            cells[k] = cellpar_to_cell(ts.dimensions)
            times[k] = ts.time
        dim = 2 if n > 1 and np.all(np.ptp(pos[:, :, 2], axis=1) == 0.0) else 3
        # MDAnalysis leaves ids out of Universe.empty: then the atom indices are the bubble ids
        ids = np.asarray(atoms.ids if hasattr(atoms, "ids") else atoms.indices, dtype=np.int64)
        return cls(
            times=times,
            ids=ids,
            alive=np.ones((T, n), dtype=bool),
            positions=pos,
            radii=np.broadcast_to(radii, (T, n)).copy(),
            energy=np.full(T, np.nan),
            cells=cells,
            dim=dim,
            source=str(getattr(u, "filename", "") or "MDAnalysis Universe"),
        )

    # ------------------------------------------------------------ helpers
    def take(self, frames: np.ndarray) -> FoamTrajectory:
        """The frames with these indices (in order)."""
        idx = np.asarray(frames, dtype=np.int64)

        def take(a):
            return None if a is None else a[idx]

        return replace(
            self,
            times=self.times[idx],
            alive=self.alive[idx],
            positions=self.positions[idx],
            radii=self.radii[idx],
            energy=self.energy[idx],
            cells=self.cells[idx],
            stresses=take(self.stresses),
            energies=take(self.energies),
            coordination=take(self.coordination),
        )

    def subset(self, columns: np.ndarray) -> FoamTrajectory:
        """The same frames restricted to the bubble columns ``columns``."""
        c = np.asarray(columns, dtype=np.int64)

        def cols(a):
            return None if a is None else a[:, c]

        return replace(
            self,
            ids=self.ids[c],
            alive=self.alive[:, c],
            positions=self.positions[:, c],
            radii=self.radii[:, c],
            stresses=cols(self.stresses),
            energies=cols(self.energies),
            coordination=cols(self.coordination),
        )

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def frame_dt(self) -> float:
        """Spacing of the frames in time (frames must be evenly spaced)."""
        if self.n_frames < 2:
            return 1.0
        d = np.diff(self.times)
        if not np.allclose(d, d[0], rtol=1e-6, atol=1e-12):
            raise ValueError(
                "frames are not evenly spaced in time; MSDs need a constant frame interval "
                f"(spacings from {d.min():g} to {d.max():g})"
            )
        return float(d[0])

    @property
    def n_bubbles(self) -> np.ndarray:
        return self.alive.sum(axis=1)

    def window(self, t_min: float | None = None, t_max: float | None = None, step: int = 1) -> FoamTrajectory:
        """The frames with t_min <= t <= t_max, every ``step``-th (a view where possible)."""
        sel = np.ones(self.n_frames, dtype=bool)
        if t_min is not None:
            sel &= self.times >= t_min - 1e-12
        if t_max is not None:
            sel &= self.times <= t_max + 1e-12
        idx = np.flatnonzero(sel)[::step]
        if len(idx) == 0:
            raise ValueError(
                f"no frames in the window t in [{t_min}, {t_max}]; the run covers "
                f"t = {self.times[0]:g} .. {self.times[-1]:g}"
            )
        return self.take(idx)

    def coordination_numbers(self) -> np.ndarray:
        """(T, M) contacts per bubble (-1 where not alive); computed once from positions and radii."""
        if self.coordination is None:
            from .structure import frame_coordination

            z = np.full(self.alive.shape, -1, dtype=np.int64)
            for t in range(self.n_frames):
                cols = np.flatnonzero(self.alive[t])
                z[t, cols] = frame_coordination(self.positions[t, cols], self.radii[t, cols], self.cells[t], self.dim)
            self.coordination = z
        return self.coordination

    def reduced_ensemble(self, rattlers: str = "mean") -> np.ndarray:
        """Column indices of the paper's reduced ensemble over all frames of this trajectory.

        Bubbles alive in every frame and not rattlers: ``rattlers="mean"``
        (default) keeps bubbles whose time-averaged coordination is at least
        d + 1; ``"always"`` only those with z >= d + 1 in every frame;
        ``"keep"`` keeps rattlers.
        """
        alive_all = self.alive.all(axis=0)
        if rattlers == "keep":
            return np.flatnonzero(alive_all)
        z = self.coordination_numbers()
        zmin = self.dim + 1
        if rattlers == "mean":
            lived = np.maximum(self.alive.sum(axis=0), 1)
            ok = np.where(self.alive, z, 0).sum(axis=0) / lived >= zmin
        elif rattlers == "always":
            ok = (np.where(self.alive, z, zmin) >= zmin).all(axis=0)
        else:
            raise ValueError(f"rattlers={rattlers!r}: choose 'mean', 'always' or 'keep'")
        return np.flatnonzero(alive_all & ok)

    def shear_stresses(self, columns: np.ndarray) -> np.ndarray:
        """(T, len(columns), k) off-diagonal bubble stresses: yz, xz, xy in 3D; xy in 2D."""
        if self.stresses is None:
            raise ValueError(
                f"{self.source or 'trajectory'} has no per-bubble stresses; write frames with "
                "properties including 'stresses'"
            )
        comps = [3, 4, 5] if self.dim == 3 else [5]
        return self.stresses[:, columns][:, :, comps]

    def iteration_universe(self):
        """A Universe over every bubble id, for iterating frames (vanished bubbles sit at the origin).

        Analyses read the aligned arrays of this object at ``ts.frame`` and use
        ``alive``; the placeholder coordinates of vanished bubbles never enter.
        """
        columns = np.arange(len(self.ids))
        u = self.universe(columns, coordinates=np.nan_to_num(self.positions))
        u._ase_foam = (self, columns)
        return u

    def universe(self, columns: np.ndarray | None = None, coordinates: np.ndarray | None = None):
        """In-memory MDAnalysis Universe of the bubbles ``columns`` (all bubbles alive throughout by default).

        ``coordinates`` (T, n, 3) replaces the positions (e.g. stress
        components to reuse EinsteinMSD on them).
        """
        import MDAnalysis as mda
        from MDAnalysis.coordinates.memory import MemoryReader

        if columns is None:
            columns = np.flatnonzero(self.alive.all(axis=0))
        columns = np.asarray(columns, dtype=np.int64)
        data = self.positions[:, columns] if coordinates is None else coordinates
        if coordinates is not None and coordinates.shape[-1] != 3:
            pad = np.zeros(coordinates.shape[:-1] + (3 - coordinates.shape[-1],))
            data = np.concatenate([coordinates, pad], axis=-1)
        if np.isnan(data).any():
            raise ValueError("the selected bubbles are not alive in every frame; select the reduced ensemble")
        from ase.geometry import cell_to_cellpar

        n = data.shape[1]
        u = mda.Universe.empty(n, trajectory=True)
        # the file's cell angles (a sheared box stays sheared), not a rectangular box of the same lengths
        dims = np.array([cell_to_cellpar(c) for c in self.cells]).astype(np.float32)
        radii = self.radii[:, columns]
        first = np.array([r[np.isfinite(r)][0] if np.isfinite(r).any() else np.nan for r in radii.T])
        u.add_TopologyAttr("radii", first)  # static in MDAnalysis: the radii at the first frame alive
        u.add_TopologyAttr("ids", self.ids[columns])
        if coordinates is None:
            u._ase_foam = (self, columns)  # lets the analyses map the Universe back to the exact data
        u.load_new(
            np.ascontiguousarray(data, dtype=np.float64),
            format=MemoryReader,
            order="fac",
            dimensions=dims,
            dt=self.frame_dt,
        )
        return u


def as_runs(trajectory) -> list[FoamTrajectory]:
    """Normalise a trajectory argument to a list of runs (seeds).

    Accepts a path (.traj or extended XYZ), a FoamTrajectory, an MDAnalysis
    Universe or AtomGroup, a list of Atoms (one run), or a list of paths /
    FoamTrajectory objects / Universes (one per seed).
    """
    import MDAnalysis as mda

    if isinstance(trajectory, FoamTrajectory):
        return [trajectory]
    if isinstance(trajectory, (mda.Universe, mda.AtomGroup)):
        return [FoamTrajectory.from_universe(trajectory)]
    if isinstance(trajectory, (str, os.PathLike, Path)):
        return [FoamTrajectory.load(trajectory)]
    items = list(trajectory)
    if not items:
        raise ValueError("empty trajectory list")
    if all(isinstance(x, Atoms) for x in items):
        return [FoamTrajectory.from_frames(items)]
    runs = []
    for x in items:
        if isinstance(x, FoamTrajectory):
            runs.append(x)
        elif isinstance(x, (str, os.PathLike, Path)):
            runs.append(FoamTrajectory.load(x))
        elif isinstance(x, (list, tuple)) and all(isinstance(a, Atoms) for a in x):
            runs.append(FoamTrajectory.from_frames(x))
        elif isinstance(x, (mda.Universe, mda.AtomGroup)):
            runs.append(FoamTrajectory.from_universe(x))
        else:
            raise TypeError(f"cannot interpret {type(x).__name__} as a foam trajectory")
    return runs
