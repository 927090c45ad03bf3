"""Structure of a ripening foam: coordination, rattlers, radius statistics.

* Coordination z_i = number of overlapping neighbours; <z> - z_c with the
  isostatic value z_c = 2d (6 in 3D); rattlers have z_i < d + 1.
* The fluctuating mean coordination dz(t) = <z>(t) - mean_t <z> and its
  normalised autocorrelation C(tau) = <dz(t) dz(t + tau)> / <dz^2>
  (main text, Fig. QSreset: a roughly logarithmic decay).
* Radius statistics: <a>^2(t), which grows linearly in dynamical scaling,
  the polydispersity std(a)/<a>, and P(a/<a>) (SI Fig. a2t).
"""

from __future__ import annotations

import numpy as np
from MDAnalysis.analysis.base import AnalysisBase

from ..geometry import make_box
from ..kernels import count_contacts
from ..neighbors import build_half_list
from .base import FoamAnalysisBase
from .universe import FoamTrajectory


def frame_coordination(positions: np.ndarray, radii: np.ndarray, cell: np.ndarray, dim: int) -> np.ndarray:
    """Coordination numbers of one configuration (cell list, no buffer)."""
    box = make_box(cell, dim)
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    rad = np.ascontiguousarray(radii, dtype=np.float64)
    offsets, partners, _ = build_half_list(
        pos, rad, box.H, box.Hinv, box.ortho, dim, 0.0, 3.0 * float(rad.mean()), np.empty(0, np.int32)
    )
    z = np.zeros(len(rad), dtype=np.int64)
    count_contacts(pos, rad, box.H, box.Hinv, box.ortho, offsets, partners, z)
    return z


def autocorrelation(x: np.ndarray) -> np.ndarray:
    """Normalised autocorrelation of a 1D series (mean removed), by FFT, over all start times."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    if n < 2 or not np.any(x):
        return np.ones(max(n, 1))
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n] / np.arange(n, 0, -1)
    return acf / acf[0]


class FoamFrameAnalysis(AnalysisBase):
    """AnalysisBase over the frames of one :class:`FoamTrajectory`.

    The Universe it iterates carries every bubble id (vanished ones padded);
    subclasses read the per-frame arrays of ``self.foam`` at ``self._ts.frame``.
    """

    def __init__(self, foam: FoamTrajectory, **kwargs):
        self.foam = foam
        super().__init__(foam.iteration_universe().trajectory, **kwargs)


class _FrameSeries(FoamFrameAnalysis):
    """Per-frame coordination and radius statistics of one run."""

    def _prepare(self):
        self._z = self.foam.coordination_numbers()
        n = self.n_frames
        for key in ("time", "mean_z", "rattler_fraction", "mean_radius", "a2", "polydispersity"):
            self.results[key] = np.empty(n)
        self.results.n_bubbles = np.empty(n, dtype=int)

    def _single_frame(self):
        t = self._ts.frame
        k = self._frame_index
        foam = self.foam
        live = foam.alive[t]
        z = self._z[t, live]
        a = foam.radii[t, live]
        self.results.time[k] = foam.times[t]
        self.results.mean_z[k] = z.mean()
        self.results.rattler_fraction[k] = np.mean(z < foam.dim + 1)
        self.results.mean_radius[k] = a.mean()
        self.results.a2[k] = a.mean() ** 2
        self.results.polydispersity[k] = a.std() / a.mean()
        self.results.n_bubbles[k] = live.sum()


class Coordination(FoamAnalysisBase):
    """Coordination and radius statistics per frame, for one run or an ensemble of seeds.

    Takes what every analysis takes (paths, Atoms lists, FoamTrajectory,
    MDAnalysis Universe or AtomGroup). After :meth:`run`, ``results`` holds,
    per run (lists over runs): ``time``, ``mean_z``, ``z_minus_zc``
    (<z> - 2d), ``rattler_fraction``, ``mean_radius``, ``a2`` (<a>^2),
    ``polydispersity`` (std(a)/<a>), ``n_bubbles``, and
    ``z_autocorrelation`` with its ``lags`` (time).
    """

    def _analyse(self, runs) -> None:
        keys = ("time", "mean_z", "z_minus_zc", "rattler_fraction", "mean_radius", "a2", "polydispersity", "n_bubbles")
        for key in keys + ("z_autocorrelation", "lags"):
            self.results[key] = []
        for r in runs:
            series = _FrameSeries(r).run().results
            for key in keys:
                if key == "z_minus_zc":
                    self.results[key].append(series.mean_z - 2 * r.dim)
                else:
                    self.results[key].append(series[key])
            self.results.z_autocorrelation.append(autocorrelation(series.mean_z))
            dt = np.diff(series.time).mean() if len(series.time) > 1 else 1.0
            self.results.lags.append(np.arange(len(series.time)) * dt)


def radius_distribution(run: FoamTrajectory, bins: int | np.ndarray = 30, t_min: float | None = None):
    """P(a/<a>) pooled over the frames with t >= t_min: (bin centres, density)."""
    w = run.window(t_min) if t_min is not None else run
    x = []
    for t in range(w.n_frames):
        a = w.radii[t, w.alive[t]]
        x.append(a / a.mean())
    x = np.concatenate(x)
    hist, edges = np.histogram(x, bins=bins, density=True)
    return 0.5 * (edges[1:] + edges[:-1]), hist
