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

from .universe import FoamTrajectory, as_runs

DYNAMICAL_SCALING_T = 180.0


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


class _EnsembleMSD:
    """Shared machinery: windowing, reduced ensemble, per-run EinsteinMSD, cut, seed average."""

    def __init__(
        self,
        trajectory,
        t_min: float | None = DYNAMICAL_SCALING_T,
        t_max: float | None = None,
        rattlers: str = "mean",
        min_samples: int = 100,
        columns: list[np.ndarray] | None = None,
    ):
        self.runs = as_runs(trajectory)
        self.t_min, self.t_max = t_min, t_max
        self.rattlers = rattlers
        self.min_samples = min_samples
        self._columns = columns
        self.results = Results()

    def _windows(self, start, stop, step) -> list[FoamTrajectory]:
        out = []
        for r in self.runs:
            w = r.window(self.t_min, self.t_max)
            if start is not None or stop is not None or (step not in (None, 1)):
                idx = np.arange(w.n_frames)[slice(start, stop, step)]
                w = w.window(w.times[idx[0]], w.times[idx[-1]], step or 1)
            out.append(w)
        return out

    def _series(self, w: FoamTrajectory, columns: np.ndarray):
        raise NotImplementedError

    def run(self, start: int | None = None, stop: int | None = None, step: int | None = None):
        """Compute the MSD of every run and their average; frames sliced as in MDAnalysis."""
        windows = self._windows(start, stop, step)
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
        return self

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
        A foam .traj path, a list of paths (one per seed), a list of Atoms, or
        FoamTrajectory objects.
    t_min, t_max : float or None
        Analysis window in simulated time (default t > 180, dynamical scaling).
    rattlers : {"mean", "always", "keep"}
        Reduced-ensemble rule, see :meth:`FoamTrajectory.reduced_ensemble`.
    min_samples : int
        Independent samples required at tau_max (the paper: ~100).

    Notes
    -----
    After ``run()``, ``results`` holds ``lagtimes``, ``msd`` (seed average),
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


class BubbleMSD:
    """Per-bubble amplitudes for the SI figures dr2a and MSDsai.

    From a finished :class:`StrainMSD` (and optionally :class:`StressMSD`):
    ``msd_times_radius(tau)`` gives, for each reduced bubble, MSD_i(tau) * a_i
    against its time-averaged radius a_i (a horizontal line would be the
    homogeneous-continuum 1/a scaling); ``by_tertile()`` splits the bubbles
    into radius tertiles and averages their MSDs.
    """

    def __init__(self, strain: StrainMSD, stress: StressMSD | None = None):
        self.strain = strain
        self.stress = stress

    def msd_times_radius(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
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
                "msd": [bp[:, groups == g].mean(axis=1) for g in range(3)],
                "radius_edges": edges,
            }
        return out
