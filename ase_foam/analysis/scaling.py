r"""Dynamical scaling of a ripening foam: is the analysed window self-similar?

Ripening foams approach *dynamical scaling* (Mullins 1986; main text and SI
subsection a2t of the paper): the mean radius grows while the distribution of
scaled radii x = a / <a> keeps one shape, P(x) stationary. In 3D with the
paper's flux law (contact area times the Laplace-pressure difference, so
dV/dt ~ a) the growth law is parabolic, <a>^2 ~ t, and the paper analyses
t > 180 on the grounds that its runs are in scaling there.

Dynamical scaling has further consequences that are easy to test: the
model's energy is a function of the relative overlaps only,
U = sum (eps/2) (1 - r_ij / (a_i + a_j))^2, so a self-similar foam at a fixed
volume fraction has a stationary U / N, and a_max / <a> and std(a) / <a>
are stationary too. A finite box breaks this once the largest bubbles
approach half the box: those runs end by the paper's stopping rule.

:class:`DynamicalScaling` measures, over a window and an ensemble of seeds:

* ``a2_slope``: d<a>^2/dt by a straight-line fit per seed (mean, standard
  error), and the same in the first and second half of the window
  (``a2_slope_halves``): a constant slope is the parabolic law;
* ``drift``: the relative change per unit time of U / N, std(a)/<a> and
  a_max/<a> (a log-linear fit per seed): zero in scaling;
* ``ks``: the two-sample Kolmogorov-Smirnov distance between the pooled
  P(a/<a>) of the first and last fifth of the window, with ``ks_seeds``, the
  distance between the seeds at the same time, as the noise scale it must
  be compared with;
* ``t_a2``: the time at which the ensemble mean <a>^2 first reaches a
  reference value (the paper's 0.49 by default);
* ``histograms``: P(a/<a>) at the requested times, pooled over seeds.
"""

from __future__ import annotations

import numpy as np
from MDAnalysis.analysis.base import Results

from .universe import as_runs


def _ks_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic (largest gap between the empirical CDFs)."""
    x, y = np.sort(x), np.sort(y)
    grid = np.concatenate([x, y])
    return float(
        np.max(np.abs(np.searchsorted(x, grid, "right") / len(x) - np.searchsorted(y, grid, "right") / len(y)))
    )


def _fit_slope(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t, y, 1)[0]) if len(t) > 2 else np.nan


def _mean_sem(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if len(v) == 0:
        return np.nan, np.nan
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else np.nan


class DynamicalScaling:
    """Tests of dynamical scaling over a time window, for one run or an ensemble of seeds.

    Parameters
    ----------
    trajectory : path, FoamTrajectory, list of either
        The runs (one per seed).
    t_min, t_max : float or None
        The window (default: the whole of the shortest run).
    times : sequence of float or None
        Times at which to report P(a/<a>) (default: 4 times spread over the window).
    a2_reference : float
        The <a>^2 whose first-passage time is reported (the paper's steady-state 0.49).
    bins : int
        Histogram bins of a/<a> (over 0 to 4).

    After :meth:`run`, ``results`` holds ``window``, per-seed series
    (``time``, ``a2``, ``polydispersity``, ``amax_ratio``, ``u_per_bubble``,
    ``n_bubbles``: lists over seeds), and the summaries described in the
    module docstring.
    """

    def __init__(
        self,
        trajectory,
        t_min: float | None = None,
        t_max: float | None = None,
        times=None,
        a2_reference: float = 0.49,
        bins: int = 40,
    ):
        self.runs = as_runs(trajectory)
        self.t_min, self.t_max, self.times = t_min, t_max, times
        self.a2_reference = float(a2_reference)
        self.bins = int(bins)
        self.results = Results()

    def _window(self) -> tuple[float, float]:
        lo = max(r.times[0] for r in self.runs) if self.t_min is None else float(self.t_min)
        hi = min(r.times[-1] for r in self.runs) if self.t_max is None else float(self.t_max)
        hi = min(hi, min(r.times[-1] for r in self.runs))
        if not hi > lo:
            ends = ", ".join(f"{r.times[-1]:g}" for r in self.runs)
            raise ValueError(f"empty window [{lo:g}, {hi:g}]: the runs end at t = {ends}")
        return lo, hi

    def run(self) -> DynamicalScaling:
        lo, hi = self._window()
        res = self.results
        res.window = (lo, hi)
        keys = ("time", "a2", "polydispersity", "amax_ratio", "u_per_bubble", "n_bubbles")
        for key in keys:
            res[key] = []
        scaled = []  # per seed: list of a/<a> arrays per frame
        for r in self.runs:
            m = (r.times >= lo - 1e-9) & (r.times <= hi + 1e-9)
            frames = np.flatnonzero(m)
            x_run = []
            cols = {key: np.empty(len(frames)) for key in keys}
            for k, t in enumerate(frames):
                a = r.radii[t, r.alive[t]]
                mean = a.mean()
                cols["time"][k] = r.times[t]
                cols["a2"][k] = mean**2
                cols["polydispersity"][k] = a.std() / mean
                cols["amax_ratio"][k] = a.max() / mean
                cols["u_per_bubble"][k] = r.energy[t] / len(a)
                cols["n_bubbles"][k] = len(a)
                x_run.append(a / mean)
            for key in keys:
                res[key].append(cols[key])
            scaled.append(x_run)

        slopes = [_fit_slope(t, y) for t, y in zip(res.time, res.a2, strict=True)]
        res.a2_slope = _mean_sem(slopes)
        mid = 0.5 * (lo + hi)
        res.a2_slope_halves = tuple(
            _mean_sem([_fit_slope(t[sel(t)], y[sel(t)]) for t, y in zip(res.time, res.a2, strict=True)])
            for sel in (lambda t: t <= mid, lambda t: t >= mid)
        )
        res.drift = {}
        for key in ("u_per_bubble", "polydispersity", "amax_ratio"):
            per_seed = []
            for t, y in zip(res.time, res[key], strict=True):
                ok = np.isfinite(y) & (y > 0)
                per_seed.append(_fit_slope(t[ok], np.log(y[ok])) if ok.sum() > 2 else np.nan)
            res.drift[key] = _mean_sem(per_seed)

        # stationarity of the shape: first vs last fifth of the window, against seed-to-seed noise
        span = hi - lo

        def pooled(xs, ts, keep):
            sel = [x for x, t in zip(xs, ts, strict=True) if keep(t)]
            return np.concatenate(sel) if sel else np.concatenate(xs[:1] if keep(lo) else xs[-1:])

        early = [pooled(xs, ts, lambda t: t <= lo + span / 5) for xs, ts in zip(scaled, res.time, strict=True)]
        late = [pooled(xs, ts, lambda t: t >= hi - span / 5) for xs, ts in zip(scaled, res.time, strict=True)]
        res.ks = _ks_distance(np.concatenate(early), np.concatenate(late))
        pairs = [(i, j) for i in range(len(late)) for j in range(i + 1, len(late))]
        res.ks_seeds = float(np.mean([_ks_distance(late[i], late[j]) for i, j in pairs])) if pairs else np.nan
        res.ks_seeds_early = float(np.mean([_ks_distance(early[i], early[j]) for i, j in pairs])) if pairs else np.nan

        # first passage of the ensemble mean <a>^2 through the reference value
        t_common = res.time[int(np.argmin([len(t) for t in res.time]))]
        a2_mean = np.mean([np.interp(t_common, t, y) for t, y in zip(res.time, res.a2, strict=True)], axis=0)
        above = np.flatnonzero(a2_mean >= self.a2_reference)
        res.t_a2 = float(t_common[above[0]]) if len(above) else np.nan
        res.a2_mean = (t_common, a2_mean)

        times = self.times if self.times is not None else np.linspace(lo, hi, 4)
        edges = np.linspace(0.0, 4.0, self.bins + 1)
        res.histogram_edges = edges
        res.histograms = {}
        half = max(span / 20, 1e-9)
        for when in times:
            pool = [
                x
                for xs, ts in zip(scaled, res.time, strict=True)
                for x, t in zip(xs, ts, strict=True)
                if abs(t - when) <= half
            ]
            if pool:
                res.histograms[float(when)] = np.histogram(np.concatenate(pool), bins=edges, density=True)[0]
        return self

    def summary(self) -> dict:
        """The numbers of :meth:`run` as plain floats (for JSON)."""
        r = self.results
        return {
            "window": list(r.window),
            "seeds": len(self.runs),
            "a2_slope": list(r.a2_slope),
            "a2_slope_first_half": list(r.a2_slope_halves[0]),
            "a2_slope_second_half": list(r.a2_slope_halves[1]),
            "drift_per_time": {k: list(v) for k, v in r.drift.items()},
            "ks_first_vs_last_fifth": r.ks,
            "ks_between_seeds_late": r.ks_seeds,
            "ks_between_seeds_early": r.ks_seeds_early,
            f"t_at_a2_{self.a2_reference:g}": r.t_a2,
            "a2_start_end": [float(r.a2_mean[1][0]), float(r.a2_mean[1][-1])],
            "n_bubbles_start_end": [
                float(np.mean([n[0] for n in r.n_bubbles])),
                float(np.mean([n[-1] for n in r.n_bubbles])),
            ],
            "u_per_bubble_start_end": [
                float(np.nanmean([u[0] for u in r.u_per_bubble])),
                float(np.nanmean([u[-1] for u in r.u_per_bubble])),
            ],
            "amax_ratio_start_end": [
                float(np.mean([a[0] for a in r.amax_ratio])),
                float(np.mean([a[-1] for a in r.amax_ratio])),
            ],
        }
