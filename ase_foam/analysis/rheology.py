r"""Power-law fits and numerical microrheology (main text eq. microrheology; SI "Rheology").

Power laws. :func:`fit_power_law` fits log y = exponent log x + c by least
squares over the last ``decades`` of x (the paper: the last decade of the
strain MSD, the last half decade of the stress MSD, after the statistics
cut) and reports R^2 and the fitted range. :func:`local_slopes` gives
alpha(x) = d log y / d log x.

Mason's method. Treating each bubble as a tracer in a viscoelastic
continuum driven by fluctuating stresses, the dynamic modulus follows from
the power spectra of the stress and strain fluctuations,

.. math:: |G^*(\omega)|^2 \simeq \frac{\langle a\rangle^2\, \widetilde{\Delta\sigma^2}(\omega)}
          {3\pi\, \widetilde{\Delta r^2}(\omega)},

and each spectrum is approximated from its MSD by the local power law
(Mason 2000)

.. math:: \widetilde{\mathrm{MSD}}(\omega) \approx \mathrm{MSD}(1/\omega)\,
          \Gamma(1 + \alpha(1/\omega)) / \omega,

exact for a pure power law and within ~12% across crossovers. The
compliance follows from |J(w)| |G*(w)| = 1/w. With strain MSD ~ tau^a and
stress MSD ~ tau^b the low-frequency modulus scales as w^beta with
beta = (a - b)/2. As in the paper, the <a> factor is set to 1 by default
(``mean_radius=1``): it changes the amplitude, not the frequency dependence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import gamma


@dataclass(frozen=True)
class PowerLawFit:
    """A straight-line fit in log-log coordinates."""

    exponent: float
    prefactor: float
    r2: float
    xrange: tuple[float, float]
    n_points: int
    min_r2: float = 0.99

    @property
    def accepted(self) -> bool:
        """The SI's acceptance of a straight-line fit: R^2 >= 0.99 (``min_r2``)."""
        return self.r2 >= self.min_r2

    def __call__(self, x):
        return self.prefactor * np.asarray(x, dtype=float) ** self.exponent


def fit_power_law(
    x, y, decades: float | None = 1.0, xmin: float | None = None, xmax: float | None = None
) -> PowerLawFit:
    """Fit y ~ x^exponent over the last ``decades`` of x (or over [xmin, xmax]).

    Returns a :class:`PowerLawFit` with attributes ``exponent``, ``r2``,
    ``xrange`` (the fitted range) and ``prefactor``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    x, y = x[ok], y[ok]
    if len(x) < 2:
        raise ValueError("a power-law fit needs at least two positive, finite points")
    hi = x.max() if xmax is None else xmax
    lo = xmin if xmin is not None else (hi / 10**decades if decades is not None else x.min())
    sel = (x >= lo * (1 - 1e-12)) & (x <= hi * (1 + 1e-12))
    if sel.sum() < 2:
        raise ValueError(f"fewer than two points in the fit range [{lo:g}, {hi:g}]")
    lx, ly = np.log10(x[sel]), np.log10(y[sel])
    slope, intercept = np.polyfit(lx, ly, 1)
    pred = slope * lx + intercept
    ss_res = np.sum((ly - pred) ** 2)
    ss_tot = np.sum((ly - ly.mean()) ** 2)
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    return PowerLawFit(
        float(slope), float(10**intercept), float(r2), (float(x[sel].min()), float(x[sel].max())), int(sel.sum())
    )


def log_resample(x, y, points_per_decade: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate y(x) in log-log space onto log-spaced x (uniform log-slope estimates)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = max(int(np.ceil(np.log10(x.max() / x.min()) * points_per_decade)) + 1, 2)
    xs = np.logspace(np.log10(x.min()), np.log10(x.max()), n)
    ys = 10 ** np.interp(np.log10(xs), np.log10(x), np.log10(y))
    return xs, ys


def local_slopes(x, y) -> np.ndarray:
    """alpha(x) = d log y / d log x by centred differences (one-sided at the ends)."""
    lx = np.log(np.asarray(x, dtype=float))
    ly = np.log(np.asarray(y, dtype=float))
    return np.gradient(ly, lx)


def mason_transform(lagtimes, msd) -> tuple[np.ndarray, np.ndarray]:
    """Mason's estimate of the Fourier transform of an MSD: (omega, FT) at omega = 1/tau."""
    tau = np.asarray(lagtimes, dtype=float)
    m = np.asarray(msd, dtype=float)
    alpha = local_slopes(tau, m)
    omega = 1.0 / tau
    return omega, m * gamma(1.0 + alpha) / omega


def mason_modulus(lagtimes, strain_msd, stress_msd, mean_radius: float = 1.0, resample: bool = True):
    """|G*(omega)| from the strain and stress MSDs (sampled at the same lag times).

    Returns ``(omega, G_abs)`` sorted by increasing omega. With ``resample``
    (default, as the paper) both MSDs are first resampled log-uniformly so
    the log-slopes are uniform across the range.
    """
    tau = np.asarray(lagtimes, dtype=float)
    s = np.asarray(strain_msd, dtype=float)
    sig = np.asarray(stress_msd, dtype=float)
    if not (tau.shape == s.shape == sig.shape):
        raise ValueError("lagtimes, strain_msd and stress_msd must have the same shape")
    if resample:
        tau_r, s = log_resample(tau, s)
        _, sig = log_resample(tau, sig)
        tau = tau_r
    omega, ft_strain = mason_transform(tau, s)
    _, ft_stress = mason_transform(tau, sig)
    g2 = mean_radius**2 * ft_stress / (3.0 * np.pi * ft_strain)
    order = np.argsort(omega)
    return omega[order], np.sqrt(g2[order])


def compliance(omega, G_abs) -> np.ndarray:
    """|J(omega)| = 1 / (omega |G*(omega)|)."""
    return 1.0 / (np.asarray(omega) * np.asarray(G_abs))


def rheology_exponent(strain_exponent: float, stress_exponent: float) -> float:
    """beta = (a - b) / 2, the low-frequency exponent of |G*| ~ omega^beta."""
    return 0.5 * (strain_exponent - stress_exponent)


def slope_at(omega, G_abs, omega0: float) -> float:
    """Local exponent d log|G*| / d log omega at omega0 (SI: the 'instantaneous slope at w ~ 0.02')."""
    alpha = local_slopes(omega, G_abs)
    return float(np.interp(np.log(omega0), np.log(omega), alpha))
