"""The MDAnalysis base class of every foam analysis, and the adaptive start of the analysis window.

Every analysis of :mod:`ase_foam.analysis` is an
:class:`MDAnalysis.analysis.base.AnalysisBase`: constructed from a
trajectory, then ``run(start, stop, step, frames=..., verbose=...)``, then
``.results``, with ``frames``, ``times`` and ``n_frames`` set as MDAnalysis
sets them. What differs from a per-atom MDAnalysis analysis, and why:

* An analysis takes one run or an ensemble of runs (seeds): a path (.traj
  or extended XYZ), a list of Atoms, a :class:`FoamTrajectory`, an
  MDAnalysis Universe or AtomGroup, or a list of any of these.
* ``start``/``stop``/``step``/``frames`` are frame indices of each run's
  trajectory, as in MDAnalysis (the same indices for every run; a shorter
  run uses those it has). The time window ``t_min``/``t_max`` then applies
  to the selected frames.
* Bubbles vanish, so the per-frame loop only selects frames; the work (an
  FFT MSD over the whole window, all frame pairs of a path) happens once in
  ``_conclude``. Only the serial backend is offered for that reason.
"""

from __future__ import annotations

import warnings

import numpy as np
from MDAnalysis.analysis.base import AnalysisBase, Results

from .universe import FoamTrajectory, as_runs

DYNAMICAL_SCALING_T = 180.0
"""The paper's start of dynamical scaling (N = 1000 runs): analyses use t > 180 by default."""

AUTO = "auto"


def resolve_t_min(t_min: float | str | None, runs: list[FoamTrajectory], who: str = "analysis") -> float | None:
    """The start of the analysis window: ``t_min`` itself, or for ``"auto"`` the paper's t = 180 when it fits.

    ``"auto"`` keeps the paper's t > 180 when the shortest run lasts to
    t >= 360 (so the window holds at least half of it), and otherwise
    analyses the second half of the shortest run, with a warning that says
    so: laptop-sized runs end (two bubbles touching through two periodic
    images) long before t = 180.
    """
    if t_min != AUTO:
        return t_min
    t_last = min(float(r.times[-1]) for r in runs)
    if t_last >= 2 * DYNAMICAL_SCALING_T:
        return DYNAMICAL_SCALING_T
    t0 = 0.5 * t_last
    warnings.warn(
        f"{who}: the run ends at t = {t_last:g}, before 2 x the paper's dynamical-scaling start t = "
        f"{DYNAMICAL_SCALING_T:g}: analysing its second half, t >= {t0:g} (pass t_min= to choose)",
        stacklevel=6,  # the user's run() call: resolve_t_min < _analyse < _conclude < AnalysisBase.run < run
    )
    return t0


class _FrameCounter:
    """A featureless trajectory with one frame per frame of the longest run, for AnalysisBase to slice."""

    @staticmethod
    def reader(n_frames: int):
        import MDAnalysis as mda
        from MDAnalysis.coordinates.memory import MemoryReader

        u = mda.Universe.empty(1, trajectory=True)
        u.load_new(np.zeros((max(n_frames, 1), 1, 3), dtype=np.float32), format=MemoryReader, order="fac")
        return u.trajectory


class FoamAnalysisBase(AnalysisBase):
    """AnalysisBase over one foam run or an ensemble of runs (see the module docstring).

    Subclasses implement :meth:`_analyse`, given the runs restricted to the
    selected frames, and fill ``self.results``.
    """

    def __init__(self, trajectory, verbose: bool = False, **kwargs):
        self.runs = as_runs(trajectory)
        n = max(r.n_frames for r in self.runs)
        super().__init__(_FrameCounter.reader(n), verbose=verbose, **kwargs)
        self.results = Results()

    def run(
        self,
        start: int | None = None,
        stop: int | None = None,
        step: int | None = None,
        frames=None,
        verbose: bool | None = None,
        **kwargs,
    ):
        """Select frames as MDAnalysis does, then analyse them; returns ``self``.

        Parameters
        ----------
        start, stop, step : int or None
            Frame slice of each run's trajectory.
        frames : array of int or bool, optional
            Explicit frame indices or a boolean mask (not with start/stop/step).
        verbose : bool or None
            Progress bar over the frame selection.
        **kwargs
            Passed to :meth:`MDAnalysis.analysis.base.AnalysisBase.run`
            (``progressbar_kwargs``; ``backend`` must be "serial").
        """
        return super().run(start, stop, step, frames=frames, verbose=verbose, **kwargs)

    def _prepare(self) -> None:
        self.results = Results()

    def _single_frame(self) -> None:
        """Frames are only selected here (``self.frames`` records them); see :meth:`_conclude`."""

    def _conclude(self) -> None:
        idx = np.asarray(self.frames, dtype=np.int64)
        selected = []
        for k, r in enumerate(self.runs):
            own = idx[idx < r.n_frames]
            if len(own) == 0:
                raise ValueError(
                    f"run {k} ({r.source or 'frames'}) has {r.n_frames} frames: none of the selected frame "
                    f"indices ({idx.min() if len(idx) else '-'}..{idx.max() if len(idx) else '-'}) exist in it"
                )
            selected.append(r.take(own))
        self.times = self.runs[0].times[idx[idx < self.runs[0].n_frames]]
        self._analyse(selected)

    def _analyse(self, runs: list[FoamTrajectory]) -> None:
        raise NotImplementedError
