r"""High-dimensional path geometry: Delta R^2 versus contour length Delta s, fractal dimension.

The configuration of the N_red reduced bubbles is a point R(t) in d N_red
dimensions. For every pair of frames i < j (main text Fig. stressMSDs; SI
Fig. dr2ds):

* Delta R^2 = |R(t_j) - R(t_i)|^2, the squared Euclidean distance;
* Delta s = sum_{k=i}^{j-1} |R(t_{k+1}) - R(t_k)|, the contour length of the
  sampled path between them.

Pooling all pairs and log-binning in Delta s gives a "high-dimensional MSD".
For a self-similar path Delta R^2 ~ Delta s^{2/D_f}: a straight line has
D_f = 1, a random walk D_f = 2; the paper finds D_f ~ 1.46 (slope 1.37) for
quasistatic ripening. The stress counterpart bins
Delta sigma^2 = |Sigma(t_j) - Sigma(t_i)|^2 / K (Sigma the K off-diagonal
bubble stresses, so the value is per component as in the stress MSD) by the
same Delta s.

Binning follows the SI: fixed log bins spanning the whole range over all
runs; per-run bin means are averaged over runs; only bins holding at least
``min_count`` (4) pairs from every run are kept.

All pairs are visited, but never as an M x M matrix: rows are processed in
blocks, each a BLAS product (|R_i|^2 + |R_j|^2 - 2 R_i . R_j, with R
measured from the first frame for precision), binned as it goes. Memory is
O(block x M).
"""

from __future__ import annotations

import numpy as np

from .base import AUTO, FoamAnalysisBase, resolve_t_min
from .rheology import fit_power_law


def contour(R: np.ndarray) -> np.ndarray:
    """Cumulative contour length s(t_k) of a sampled path (T, D); s(t_0) = 0."""
    steps = np.linalg.norm(np.diff(R, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _binned_pairs(R, s, edges, S=None, block=256):
    """Per-bin sums of Delta R^2 (and Delta S^2) and counts over pairs i < j."""
    nb = len(edges) - 1
    sum_r = np.zeros(nb)
    sum_s = np.zeros(nb)
    sum_ds = np.zeros(nb)
    count = np.zeros(nb, dtype=np.int64)
    T = len(s)
    sq = np.einsum("ij,ij->i", R, R)
    sqS = np.einsum("ij,ij->i", S, S) if S is not None else None
    for i0 in range(0, T - 1, block):
        i1 = min(i0 + block, T)
        rows = np.arange(i0, i1)
        cols = slice(i0, T)
        d2 = sq[i0:i1, None] + sq[None, cols] - 2.0 * (R[i0:i1] @ R[cols].T)
        ds = s[None, cols] - s[i0:i1, None]
        upper = np.arange(i0, T)[None, :] > rows[:, None]
        b = np.searchsorted(edges, ds, side="right") - 1
        ok = upper & (b >= 0) & (b < nb)
        bi = b[ok]
        count += np.bincount(bi, minlength=nb)
        sum_r += np.bincount(bi, weights=np.maximum(d2[ok], 0.0), minlength=nb)
        sum_ds += np.bincount(bi, weights=ds[ok], minlength=nb)
        if S is not None:
            dS2 = sqS[i0:i1, None] + sqS[None, cols] - 2.0 * (S[i0:i1] @ S[cols].T)
            sum_s += np.bincount(bi, weights=np.maximum(dS2[ok], 0.0), minlength=nb)
    return sum_r, sum_s, sum_ds, count


class PathMSD(FoamAnalysisBase):
    """Delta R^2 (and Delta sigma^2) versus contour length Delta s over all frame pairs.

    Parameters
    ----------
    trajectory
        Path(s), Atoms list(s), FoamTrajectory objects or MDAnalysis
        Universes / AtomGroups (one per seed), or a list of relaxation paths
        (the RQ model).
    t_min, t_max : float, "auto" or None
        Time window (default "auto": t > 180 for runs lasting to t >= 360,
        else the second half of the shortest run). Use ``t_min=None`` for FIRE paths.
    rattlers : str
        Reduced-ensemble rule (see FoamTrajectory.reduced_ensemble).
    stress : bool or None
        Also bin the off-diagonal stresses (None: when the frames have them).
    bins_per_decade, min_count
        Log-binning in Delta s and the per-run occupancy rule (SI: 4).
    drop_above : float or None
        For relaxation paths: drop the frames with U / U_final above this
        (the paper drops U/U_IS > 10 of random quenches).

    Notes
    -----
    After ``run()``, ``results`` holds ``ds`` (mean Delta s per bin),
    ``dR2``, ``dsigma2`` (or None), ``counts`` (runs x bins), ``ds_runs`` and
    ``dR2_runs``, ``lag_times`` with ``ds_vs_tau`` (the SI's Delta s versus
    tau), and ``fractal_dimension``.
    """

    def __init__(
        self,
        trajectory,
        t_min: float | str | None = AUTO,
        t_max: float | None = None,
        rattlers: str = "mean",
        stress: bool | None = None,
        bins_per_decade: int = 10,
        min_count: int = 4,
        drop_above: float | None = None,
        block: int = 256,
        verbose: bool = False,
    ):
        super().__init__(trajectory, verbose=verbose)
        self.t_min, self.t_max = t_min, t_max
        self.rattlers = rattlers
        self.stress = stress
        self.bins_per_decade = bins_per_decade
        self.min_count = min_count
        self.drop_above = drop_above
        self.block = block

    def _prepare_run(self, r, t_min):
        w = r.window(t_min, self.t_max)
        idx = np.arange(w.n_frames)
        if self.drop_above is not None:
            u_final = w.energy[-1]
            if u_final > 0:
                first = np.flatnonzero(w.energy <= self.drop_above * u_final)
                idx = idx[idx >= (first[0] if len(first) else w.n_frames - 1)]
        if len(idx) < 2:
            raise ValueError("fewer than two frames left for the path analysis")
        cols = w.reduced_ensemble(self.rattlers)
        R = w.positions[idx][:, cols, : w.dim].reshape(len(idx), -1)
        R = R - R[0]
        S = None
        use_stress = self.stress if self.stress is not None else w.stresses is not None
        if use_stress:
            S = w.shear_stresses(cols)[idx].reshape(len(idx), -1)
            S = (S - S[0]) / np.sqrt(S.shape[1])  # so that |dS|^2 is the per-component mean
        return w, idx, R, S

    def _analyse(self, runs) -> None:
        t_min = resolve_t_min(self.t_min, runs, "PathMSD")
        self.results.t_min = t_min
        prepared = [self._prepare_run(r, t_min) for r in runs]
        contours = [contour(R) for _, _, R, _ in prepared]
        smin = min(np.min(np.diff(s)[np.diff(s) > 0]) for s in contours)
        smax = max(s[-1] for s in contours)
        n_dec = np.log10(smax / smin)
        edges = np.logspace(
            np.log10(smin) - 1e-9, np.log10(smax) + 1e-9, max(int(np.ceil(n_dec * self.bins_per_decade)), 1) + 1
        )
        per_r, per_s, per_ds, counts = [], [], [], []
        lag_times, ds_tau = [], []
        for (w, idx, R, S), s in zip(prepared, contours, strict=True):
            sr, ss, sds, c = _binned_pairs(R, s, edges, S, self.block)
            with np.errstate(invalid="ignore", divide="ignore"):
                per_r.append(sr / c)
                per_s.append(ss / c if S is not None else None)
                per_ds.append(sds / c)
            counts.append(c)
            times = w.times[idx]
            lags, mean_ds = _mean_contour_vs_lag(s)
            lag_times.append(lags * (times[1] - times[0]) if len(times) > 1 else lags)
            ds_tau.append(mean_ds)
        counts = np.array(counts)
        valid = np.all(counts >= self.min_count, axis=0)
        dR2_runs = np.array(per_r)
        ds_runs = np.array(per_ds)
        # valid bins hold pairs from every run, so these means have no NaN
        self.results.ds = ds_runs[:, valid].mean(axis=0)
        self.results.dR2 = dR2_runs[:, valid].mean(axis=0)
        self.results.dsigma2 = None
        if all(p is not None for p in per_s):
            self.results.dsigma2 = np.array(per_s)[:, valid].mean(axis=0)
        self.results.counts = counts[:, valid]
        self.results.ds_runs = ds_runs[:, valid]
        self.results.dR2_runs = dR2_runs[:, valid]
        self.results.bin_edges = edges
        self.results.valid_bins = valid
        n = min(len(x) for x in ds_tau)
        self.results.lag_times = lag_times[0][:n]
        self.results.ds_vs_tau = np.mean([x[:n] for x in ds_tau], axis=0)
        self.results.n_reduced = [R.shape[1] // w.dim for w, _, R, _ in prepared]
        self.results.fractal_dimension = None
        if valid.sum() >= 2:
            try:
                fit = self.fit()
                self.results.fractal_dimension = 2.0 / fit.exponent
            except ValueError:
                pass

    def fit(self, decades: float = 1.0, stress: bool = False, xmin: float | None = None, xmax: float | None = None):
        """Power-law fit of the last ``decades`` (or of [xmin, xmax]) of Delta R^2 (or Delta sigma^2) versus Delta s."""
        y = self.results.dsigma2 if stress else self.results.dR2
        return fit_power_law(self.results.ds, y, decades=decades, xmin=xmin, xmax=xmax)

    def plot(self, ax=None, stress: bool = False, fit: bool = True, **kwargs):
        from .plotting import plot_path

        return plot_path(self, ax=ax, stress=stress, fit=fit, **kwargs)


def _mean_contour_vs_lag(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """<s(t + k) - s(t)> over all start times t, for every lag k (prefix sums, O(T))."""
    T = len(s)
    c = np.concatenate([[0.0], np.cumsum(s)])
    k = np.arange(1, T)
    upper = c[T] - c[k]  # sum of s[t + k] over t = 0 .. T-1-k
    lower = c[T - k]  # sum of s[t] over the same t
    return k, (upper - lower) / (T - k)
