r"""Strain and stress mean-squared displacements (main text, Figs. MSDs; SI "MSD and trajectory analysis").

Strain MSD. For the reduced ensemble (bubbles alive over the whole window
and not rattlers),

.. math:: \langle \Delta r^2(\tau) \rangle = \langle |r_i(t + \tau) - r_i(t)|^2 \rangle_{i, t}

over all start times t (overlapping intervals), computed per run with
MDAnalysis's own :class:`~MDAnalysis.analysis.msd.EinsteinMSD` (FFT, needs
evenly spaced frames) on unwrapped positions, then averaged over runs (seeds).

Stress MSD. The same on the off-diagonal components of each bubble's virial
stress sigma_i = -1/2 sum_j r_ij (x) F_ij (units of energy): yz, xz, xy in 3D,
xy in 2D, pooled, i.e. averaged over components:
<Delta sigma^2(tau)> = < (sigma_ab,i(t + tau) - sigma_ab,i(t))^2 >. The
components are fed to EinsteinMSD as if they were coordinates.

Statistics cut (SI). At lag tau a run of duration T_run has floor(T_run/tau)
non-overlapping intervals; times 3 this estimates the independent samples.
tau_max of a run is the largest lag with at least ``min_samples`` (~100) of
them, and the common tau_max is the minimum over runs; longer lags are
dropped.

Power laws (SI "Power-law slopes"): a straight-line fit of log MSD against
log tau over the last decade (strain) or half decade (stress) below the cut:
see :func:`ase_foam.analysis.rheology.fit_power_law`. Dynamical scaling: by
default only t > 180 is analysed.
"""

from __future__ import annotations

import warnings

import numpy as np
from MDAnalysis.analysis.base import Results

from .base import AUTO, DYNAMICAL_SCALING_T, FoamAnalysisBase, resolve_t_min
from .universe import FoamTrajectory

__all__ = ["DYNAMICAL_SCALING_T", "BubbleMSD", "StrainMSD", "StressMSD", "statistics_cut"]


def statistics_cut(n_frames: int, min_samples: int = 100, factor: int = 3) -> int:
    """Largest lag (in frames) with ``factor * floor((n_frames - 1) / lag) >= min_samples``."""
    span = n_frames - 1
    if span < 1:
        return 0
    lag = int(np.floor(factor * span / min_samples))
    while lag > 0 and factor * (span // lag) < min_samples:
        lag -= 1
    return max(lag, 0)


def _einstein(u, msd_type: str, data: np.ndarray):
    """MDAnalysis's EinsteinMSD (FFT) on ``u``, fed the float64 ``data`` (T, n, 3) frame by frame.

    MDAnalysis keeps coordinates in float32, ~1e-7 of the box size per
    coordinate; EinsteinMSD itself computes in float64. Feeding the float64
    array keeps the MSD of slow foams exact at every lag.
    """
    from MDAnalysis.analysis.msd import EinsteinMSD

    class Float64EinsteinMSD(EinsteinMSD):
        def _single_frame(self):
            self._position_array[self._frame_index] = data[self._ts.frame][:, self._dim]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MDAnalysis notes that unwrapped coordinates are needed: they are
        m = Float64EinsteinMSD(u, select="all", msd_type=msd_type, fft=True).run()
    return m.results


class _EnsembleMSD(FoamAnalysisBase):
    """Shared machinery: windowing, reduced ensemble, per-run EinsteinMSD, cut, seed average."""

    def __init__(
        self,
        trajectory,
        t_min: float | str | None = AUTO,
        t_max: float | None = None,
        rattlers: str = "mean",
        min_samples: int = 100,
        columns: list[np.ndarray] | None = None,
        verbose: bool = False,
    ):
        super().__init__(trajectory, verbose=verbose)
        self.t_min, self.t_max = t_min, t_max
        self.rattlers = rattlers
        self.min_samples = min_samples
        self._columns = columns

    def _series(self, w: FoamTrajectory, columns: np.ndarray):
        raise NotImplementedError

    def _analyse(self, runs: list[FoamTrajectory]) -> None:
        t_min = resolve_t_min(self.t_min, runs, type(self).__name__)
        windows = [r.window(t_min, self.t_max) for r in runs]
        dts = [w.frame_dt for w in windows]
        if not np.allclose(dts, dts[0], rtol=1e-6):
            raise ValueError(f"runs have different frame spacings {dts}; resample them to a common one")
        per_run, by_particle, cuts, columns = [], [], [], []
        for k, w in enumerate(windows):
            cols = self._columns[k] if self._columns is not None else w.reduced_ensemble(self.rattlers)
            if len(cols) == 0:
                raise ValueError(f"run {k}: the reduced ensemble is empty (no bubble alive and jammed throughout)")
            res = self._series(w, cols)
            per_run.append(res.timeseries)
            by_particle.append(res.msds_by_particle)
            cuts.append(statistics_cut(w.n_frames, self.min_samples))
            columns.append(cols)
        cut = min(cuts)
        n = min(len(m) for m in per_run)
        lag_frames = np.arange(n)
        keep = (lag_frames >= 1) & (lag_frames <= cut)
        msd_runs = np.array([m[:n] for m in per_run])
        self.results.t_min = t_min
        self.results.n_window_frames = [w.n_frames for w in windows]
        self.results.lagtimes = lag_frames[keep] * dts[0]
        self.results.msd = msd_runs[:, keep].mean(axis=0)
        self.results.msd_runs = msd_runs[:, keep]
        self.results.msd_sem = (
            msd_runs[:, keep].std(axis=0, ddof=1) / np.sqrt(len(per_run)) if len(per_run) > 1 else np.zeros(keep.sum())
        )
        self.results.tau_max = cut * dts[0]
        self.results.tau_max_runs = np.array(cuts) * dts[0]
        self.results.msds_by_particle = [bp[:n][keep] for bp in by_particle]
        self.results.columns = columns
        self.results.ids = [w.ids[c] for w, c in zip(windows, columns, strict=True)]
        self.results.n_reduced = [len(c) for c in columns]
        self.results.mean_radius = [np.nanmean(w.radii[:, c], axis=0) for w, c in zip(windows, columns, strict=True)]
        self.results.uncut_lagtimes = lag_frames[1:n] * dts[0]
        self.results.uncut_msd = msd_runs[:, 1:n].mean(axis=0)

    def _too_short(self) -> str:
        """Why the cut MSD holds too few lags to fit, and what to change (one line)."""
        r = self.results
        frames = min(r.get("n_window_frames", [0]) or [0])
        return (
            f"{type(self).__name__}: the statistics cut keeps {len(r.lagtimes)} lag(s) (tau_max = {r.tau_max:g}, "
            f"{frames} frames in the window t >= {r.get('t_min')}), and a power-law fit needs at least two: "
            f"run longer, write frames more often (frame_dt), or lower t_min"
        )

    def fit(self, decades: float | None = None, window: str | None = None, min_r2: float = 0.99):
        """Power-law fit of the cut MSD, as the SI does it, with its R^2 acceptance.

        ``window="si"`` (the default): the strain MSD over the last decade
        [tau_max/10, tau_max]; the stress MSD over the half decade with the
        same lower limit, [tau_max/10, tau_max/sqrt(10)] (SI, "Power-law
        slopes"). ``window="last"``: the last ``decades`` (1 strain, 0.5
        stress) before tau_max, our earlier choice; an explicit ``decades``
        implies it. A fit with R^2 < ``min_r2`` (the SI's 0.99) is returned
        with ``accepted = False`` and a warning saying so.
        """
        import dataclasses
        import warnings

        from .rheology import fit_power_law

        lag, msd = self.results.lagtimes, self.results.msd
        if np.count_nonzero((lag > 0) & np.isfinite(msd) & (msd > 0)) < 2:
            raise ValueError(self._too_short())
        window = "last" if decades is not None else (window or "si")
        if window not in ("si", "last"):
            raise ValueError(f"window={window!r}: choose 'si' or 'last'")
        tau_max = float(lag.max())
        lo, hi = tau_max / 10, tau_max / 10**self.si_offset_decades
        if window == "si" and np.count_nonzero((lag >= lo * (1 - 1e-12)) & (lag <= hi * (1 + 1e-12))) < 2:
            warnings.warn(
                f"the SI fit window [{lo:.3g}, {hi:.3g}] holds fewer than two lags (tau_max = {tau_max:.3g}, "
                f"a short run): fitting the last {self.default_decades:g} decade(s) instead",
                stacklevel=2,
            )
            window = "last"
        if window == "si":
            fit = fit_power_law(lag, msd, xmin=lo, xmax=hi)
        else:
            fit = fit_power_law(lag, msd, decades=decades or self.default_decades)
        fit = dataclasses.replace(fit, min_r2=float(min_r2))
        if not fit.accepted:
            warnings.warn(
                f"{type(self).__name__} fit over tau = {fit.xrange[0]:.3g}..{fit.xrange[1]:.3g}: R^2 = {fit.r2:.3f} "
                f"< {min_r2:g}, not a power law by the SI's acceptance (exponent {fit.exponent:.3f} not reliable)",
                stacklevel=2,
            )
        return fit

    def fit_runs(self, decades: float | None = None, window: str | None = None) -> np.ndarray:
        """The exponent of each run's own MSD over the ensemble fit's window (seed-to-seed error bars).

        Every run is fitted over the same lags as :meth:`fit` (the common
        tau_max over seeds), so the spread is that of the seeds, not of
        their windows: report ``mean`` and ``std / sqrt(n)``.
        """
        import warnings

        from .rheology import fit_power_law

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lo, hi = self.fit(decades=decades, window=window).xrange
        lag = self.results.lagtimes
        return np.array([fit_power_law(lag, m, xmin=lo, xmax=hi).exponent for m in self.results.msd_runs])

    def plot(self, ax=None, fit: bool = True, **kwargs):
        from .plotting import plot_msd

        return plot_msd(self, ax=ax, fit=fit, **kwargs)


class StrainMSD(_EnsembleMSD):
    """Strain MSD <|r_i(t + tau) - r_i(t)|^2> of the reduced ensemble, averaged over runs.

    Parameters
    ----------
    trajectory
        A foam .traj (or extended XYZ) path, a list of paths (one per seed), a
        list of Atoms, FoamTrajectory objects, or an MDAnalysis Universe /
        AtomGroup (an AtomGroup restricts the analysis to its bubbles).
    t_min, t_max : float, "auto" or None
        Analysis window in simulated time. ``"auto"`` (default): the paper's
        t > 180 (dynamical scaling) when the runs last to t >= 360, else the
        second half of the shortest run, with a warning
        (:func:`ase_foam.analysis.base.resolve_t_min`); None: from the first frame.
    rattlers : {"mean", "always", "keep"}
        Reduced-ensemble rule, see :meth:`FoamTrajectory.reduced_ensemble`.
    min_samples : int
        Independent samples required at tau_max (the paper: ~100).

    Notes
    -----
    ``run(start, stop, step, frames=..., verbose=...)`` selects frames as
    MDAnalysis's AnalysisBase does. After it, ``results`` holds ``t_min`` (as
    used), ``lagtimes``, ``msd`` (seed average),
    ``msd_runs``, ``msd_sem``, ``tau_max``, ``msds_by_particle`` (per run),
    the ``ids`` and ``mean_radius`` of the reduced bubbles, and ``n_reduced``.
    """

    default_decades = 1.0
    si_offset_decades = 0.0

    def _series(self, w, columns):
        pos = w.positions[:, columns]
        return _einstein(w.universe(columns), "xyz" if w.dim == 3 else "xy", pos)


class StressMSD(_EnsembleMSD):
    """Stress MSD of the off-diagonal bubble stresses (pooled over components), averaged over runs.

    Same parameters and results as :class:`StrainMSD`; ``msd`` is per
    component (the 3 off-diagonal components in 3D are averaged, not summed).
    """

    default_decades = 0.5
    si_offset_decades = 0.5

    def _series(self, w, columns):
        shear = w.shear_stresses(columns)
        k = shear.shape[-1]
        if k < 3:
            shear = np.concatenate([shear, np.zeros(shear.shape[:-1] + (3 - k,))], axis=-1)
        res = _einstein(w.universe(columns, coordinates=shear), "xyz" if k == 3 else "x", shear)
        res.timeseries = res.timeseries / k
        res.msds_by_particle = res.msds_by_particle / k
        return res


class BubbleMSD(FoamAnalysisBase):
    """Per-bubble amplitudes for the SI figures dr2a and MSDsai.

    ``BubbleMSD(trajectory, ...).run()`` computes the strain MSD (and the
    stress MSD when the frames carry stresses) of every reduced bubble, like
    any other analysis; ``BubbleMSD(strain, stress)`` wraps finished
    :class:`StrainMSD` / :class:`StressMSD` objects instead (no ``run``
    needed). Then ``msd_times_radius(tau)`` gives, for each reduced bubble,
    MSD_i(tau) * a_i against its time-averaged radius a_i (a horizontal line
    would be the homogeneous-continuum 1/a scaling), and ``by_tertile()``
    splits the bubbles into radius tertiles and averages their MSDs.

    After ``run()``, ``results`` holds ``lagtimes``, ``tau_max``, ``ids``
    and ``mean_radius`` (per run), ``msds_by_particle`` (per run, lags x
    bubbles) and ``tertiles`` (as :meth:`by_tertile` returns them).
    """

    def __init__(
        self,
        trajectory,
        stress: StressMSD | bool | None = None,
        t_min: float | str | None = AUTO,
        t_max: float | None = None,
        rattlers: str = "mean",
        min_samples: int = 100,
        verbose: bool = False,
    ):
        if isinstance(trajectory, StrainMSD):  # the earlier form: finished analyses
            self.strain = trajectory
            self.stress = stress if isinstance(stress, StressMSD) else None
            self.runs = trajectory.runs
            self.results = Results()
            self._fill_results()
            return
        super().__init__(trajectory, verbose=verbose)
        self._want_stress = stress
        self._options = dict(t_min=t_min, t_max=t_max, rattlers=rattlers, min_samples=min_samples)
        self.strain = None
        self.stress = None

    def _analyse(self, runs) -> None:
        self.strain = StrainMSD(runs, **self._options)
        self.strain._analyse(self.strain.runs)
        want = self._want_stress
        if want is None:
            want = all(r.stresses is not None for r in runs)
        if want:
            # the same bubbles for both, so the tertiles compare like with like
            self.stress = StressMSD(runs, columns=self.strain.results.columns, **self._options)
            self.stress._analyse(self.stress.runs)
        self._fill_results()

    def _fill_results(self) -> None:
        r = self.strain.results
        for key in ("t_min", "lagtimes", "tau_max", "ids", "mean_radius", "msds_by_particle", "n_reduced"):
            if key in r:
                self.results[key] = r[key]
        self.results.tertiles = self.by_tertile()

    def msd_times_radius(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        if self.strain is None:
            raise ValueError("BubbleMSD has not run yet: call .run() first")
        r = self.strain.results
        k = int(np.argmin(np.abs(r.lagtimes - tau)))
        if abs(r.lagtimes[k] - tau) > 1e-6 * max(tau, 1e-300):
            raise ValueError(
                f"no lag tau = {tau:g} in the cut MSD (lags {r.lagtimes[0]:g}..{r.lagtimes[-1]:g}, "
                f"tau_max = {r.tau_max:g}): use a lag inside that range or a longer run"
            )
        a = np.concatenate(r.mean_radius)
        msd = np.concatenate([bp[k] for bp in r.msds_by_particle])
        return a, msd * a

    def by_tertile(self) -> dict:
        out = {}
        for name, m in (("strain", self.strain), ("stress", self.stress)):
            if m is None:
                continue
            r = m.results
            a = np.concatenate(r.mean_radius)
            bp = np.concatenate(r.msds_by_particle, axis=1)
            edges = np.quantile(a, [0, 1 / 3, 2 / 3, 1])
            groups = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, 2)
            out[name] = {
                "lagtimes": r.lagtimes,
                # ties in the radii can leave a tertile empty: NaN, not a warning
                "msd": [
                    bp[:, groups == g].mean(axis=1) if np.any(groups == g) else np.full(len(r.lagtimes), np.nan)
                    for g in range(3)
                ],
                "radius_edges": edges,
            }
        return out
