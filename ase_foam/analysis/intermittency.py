r"""Intermittency of the energy: relative drops and their distribution (main text Fig. avalanches).

From the energy U(t) sampled every Delta t (the paper: Delta t = 1),

.. math:: x(t) = \frac{\Delta U(\Delta t)}{U(t)} = \frac{U(t + \Delta t) - U(t)}{U(t)},

and the *drops* are -x for x < 0 (rises are ignored, as in the paper).
Low-xi foams are avalanche-like: a heavy tail of drops, some releasing ~10%
of the energy; viscous foams evolve smoothly and the changes look Gaussian.

:class:`EnergyDrops` reports the drops, a log-binned histogram, and a
heavy-tail summary: the excess kurtosis of x (0 for a Gaussian), the
fraction of drops beyond ``tail`` (default 1e-2), and the ratio of the 99th
percentile of the drops to their median. ``classification`` is "heavy" when
the excess kurtosis exceeds ``kurtosis_threshold`` (default 3, the excess
kurtosis of a Laplace distribution, already far from Gaussian), else
"gaussian".
"""

from __future__ import annotations

import numpy as np
from MDAnalysis.analysis.base import AnalysisBase, Results
from scipy.stats import kurtosis

from .base import FoamAnalysisBase, _FrameCounter
from .universe import as_runs


def relative_changes(energy: np.ndarray, lag: int = 1) -> np.ndarray:
    """x(t) = (U(t + lag) - U(t)) / U(t) for a sampled energy series."""
    u = np.asarray(energy, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (u[lag:] - u[:-lag]) / u[:-lag]
    return x[np.isfinite(x)]


class EnergyDrops(FoamAnalysisBase):
    """Relative energy drops Delta U(Delta t)/U(t) of one or more runs.

    Parameters
    ----------
    trajectory
        Path(s), Atoms list(s), FoamTrajectory objects, MDAnalysis Universes
        with an energy (none have one unless built from foam frames), or plain
        energy arrays (with ``frame_dt``).
    delta_t : float
        The interval Delta t of the drops (a multiple of the frame spacing).
    t_min, t_max : float or None
        Time window.
    """

    def __init__(
        self,
        trajectory,
        delta_t: float = 1.0,
        t_min: float | None = None,
        t_max: float | None = None,
        frame_dt: float = 1.0,
        tail: float = 1e-2,
        kurtosis_threshold: float = 3.0,
        verbose: bool = False,
    ):
        self.t_min, self.t_max = t_min, t_max
        if isinstance(trajectory, np.ndarray) or (
            isinstance(trajectory, list) and trajectory and isinstance(trajectory[0], np.ndarray)
        ):
            series = [trajectory] if isinstance(trajectory, np.ndarray) else trajectory
            self._arrays = [(np.asarray(u, dtype=float), frame_dt) for u in series]
            self.runs = None
            AnalysisBase.__init__(self, _FrameCounter.reader(max(len(u) for u, _ in self._arrays)), verbose=verbose)
            self.results = Results()
        else:
            self._arrays = None
            super().__init__(trajectory, verbose=verbose)
        self.delta_t = delta_t
        self.tail = tail
        self.kurtosis_threshold = kurtosis_threshold

    def _conclude(self) -> None:
        if self._arrays is None:
            super()._conclude()
            return
        idx = np.asarray(self.frames, dtype=np.int64)
        self._drops([(u[idx[idx < len(u)]], dt) for u, dt in self._arrays])

    def _analyse(self, runs) -> None:
        windows = [r.window(self.t_min, self.t_max) for r in runs]
        for k, w in enumerate(windows):
            if np.isnan(w.energy).all():
                raise ValueError(
                    f"run {k} ({w.source or 'frames'}) has no energies: an MDAnalysis Universe or frames written "
                    "without calculator results carry none. Analyse the foam .traj, which stores the energy"
                )
        self._drops([(w.energy, w.frame_dt) for w in windows])

    def _drops(self, series) -> None:
        xs = []
        for u, dt in series:
            lag = max(int(round(self.delta_t / dt)), 1)
            xs.append(relative_changes(u, lag))
        x = np.concatenate(xs) if xs else np.zeros(0)
        drops = -x[x < 0]
        self.results.changes = x
        self.results.drops = drops
        self.results.excess_kurtosis = float(kurtosis(x, fisher=True)) if len(x) > 3 else float("nan")
        self.results.tail_fraction = float(np.mean(drops > self.tail)) if len(drops) else 0.0
        self.results.max_drop = float(drops.max()) if len(drops) else 0.0
        self.results.p99_over_median = (
            float(np.percentile(drops, 99) / np.median(drops))
            if len(drops) > 1 and np.median(drops) > 0
            else float("nan")
        )
        self.results.classification = "heavy" if self.results.excess_kurtosis > self.kurtosis_threshold else "gaussian"
        centres, density = log_histogram(drops)
        self.results.bins = centres
        self.results.density = density

    def plot(self, ax=None, **kwargs):
        from .plotting import plot_drops

        return plot_drops(self, ax=ax, **kwargs)


def log_histogram(values: np.ndarray, bins_per_decade: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Probability density of positive ``values`` on logarithmic bins: (centres, density)."""
    v = np.asarray(values, dtype=float)
    v = v[v > 0]
    if len(v) < 2:
        return np.zeros(0), np.zeros(0)
    lo, hi = np.log10(v.min()), np.log10(v.max())
    n = max(int(np.ceil((hi - lo) * bins_per_decade)), 1)
    edges = np.logspace(lo, hi + 1e-12, n + 1)
    hist, edges = np.histogram(v, bins=edges, density=True)
    centres = np.sqrt(edges[1:] * edges[:-1])
    keep = hist > 0
    return centres[keep], hist[keep]


def mean_energy_at(
    trajectory, a2_target: float, tolerance: float = 0.05, per_bubble: bool = True
) -> tuple[float, float]:
    """Steady-state mean energy (per bubble) over frames with <a>^2 within ``tolerance`` of ``a2_target``.

    The paper compares xi values at matched <a>^2 ~ 0.49 (Fig. avalanches c).
    Returns (mean over runs, standard error over runs).
    """
    values = []
    for r in as_runs(trajectory):
        a2 = np.array([np.nanmean(r.radii[t, r.alive[t]]) ** 2 for t in range(r.n_frames)])
        sel = np.abs(a2 - a2_target) <= tolerance * a2_target
        if not sel.any():
            continue
        u = r.energy[sel] / (r.n_bubbles[sel] if per_bubble else 1)
        values.append(np.mean(u))
    if not values:
        raise ValueError(f"no frame has <a>^2 within {tolerance:.0%} of {a2_target}")
    values = np.array(values)
    sem = values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else float("nan")
    return float(values.mean()), float(sem)
