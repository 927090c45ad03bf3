"""One-call plots of the analysis results (log axes as the paper, fits drawn over their ranges)."""

from __future__ import annotations

import numpy as np


def _ax(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(4.8, 3.6))
    return ax


def plain_log_ticks(ax) -> None:
    """Readable minor-tick labels on log axes that span less than about a decade.

    Matplotlib labels minor ticks only on such short spans, as 2x10^0, 3x10^0, ..., which crowd
    the short lag-time ranges these analyses often have. Values between 0.01 and 1e4 get plain
    numbers (2, 3, 0.2); smaller or larger ones keep scientific notation but only at 2, 3 and 5.
    Call it after the last ``loglog`` on ``ax`` (setting a log scale resets the formatters).
    """
    from matplotlib import ticker

    class _Plain(ticker.LogFormatterSciNotation):
        def __init__(self, *args, every: bool = False, **kwargs):
            super().__init__(*args, **kwargs)
            self.every = every  # no power of ten in view: label every minor tick

        def __call__(self, x, pos=None):
            label = super().__call__(x, pos)
            if not label or x <= 0:
                return label
            if 1e-2 <= x < 1e4:
                return f"{x:g}"
            mantissa = round(x / 10 ** np.floor(np.log10(x)), 6)
            return label if self.every or mantissa in (1.0, 2.0, 3.0, 5.0) else ""

    for axis, scale, lims in ((ax.xaxis, ax.get_xscale(), ax.get_xlim()), (ax.yaxis, ax.get_yscale(), ax.get_ylim())):
        if scale == "log":
            lo, hi = sorted(lims)
            # matplotlib stops labelling minor ticks past one decade; a span of 1-3 decades can then hold a
            # single labelled power of ten: label minor ticks there too, so every log axis reads
            decades = np.floor(np.log10(hi)) - np.ceil(np.log10(lo)) + 1 if lo > 0 and np.isfinite(hi / lo) else 2
            if decades < 1:  # not a single power of ten in view
                formatter = _Plain(labelOnlyBase=False, minor_thresholds=(3.0, 3.0), every=True)
            else:
                formatter = _Plain(labelOnlyBase=False, minor_thresholds=(3.0 if decades < 2 else 1.0, 0.4))
            axis.set_minor_formatter(formatter)


def eye_guide(ax, fit, label: str | None = None, color="k", offset: float = 1.6, text: str | None = None, **kwargs):
    """Draw a fitted power law over its fitted range, shifted up by ``offset`` for legibility.

    The guide is annotated with ``text`` (default: "slope 1.36"), so a panel
    whose title quotes a derived number (D_f = 2 / slope) does not show two
    different numbers without saying which is which.
    """
    x = np.logspace(np.log10(fit.xrange[0]), np.log10(fit.xrange[1]), 20)
    ax.plot(x, offset * fit(x), ls="--", color=color, lw=1.0, label=label, **kwargs)
    xm = np.sqrt(fit.xrange[0] * fit.xrange[1])
    note = text if text is not None else f"slope {fit.exponent:.2f}"
    ax.annotate(note, (xm, offset * 1.3 * fit(xm)), fontsize=8, color=color, ha="center")


def plot_msd(msd, ax=None, fit: bool = True, label: str | None = None, color=None, stress: bool | None = None):
    """Strain or stress MSD versus lag time, with its seed error band and power-law fit."""
    from .msd import StressMSD

    ax = _ax(ax)
    r = msd.results
    line = ax.loglog(r.lagtimes, r.msd, "-", color=color, label=label)[0]
    if np.any(r.msd_sem > 0):
        ax.fill_between(r.lagtimes, r.msd - r.msd_sem, r.msd + r.msd_sem, color=line.get_color(), alpha=0.2, lw=0)
    if fit and len(r.lagtimes) > 3:
        try:
            eye_guide(ax, msd.fit(), color=line.get_color())
        except ValueError:
            pass
    is_stress = isinstance(msd, StressMSD) if stress is None else stress
    ax.set_xlabel(r"lag time $\tau$")
    ax.set_ylabel(r"$\langle\Delta\sigma^2(\tau)\rangle$" if is_stress else r"$\langle\Delta r^2(\tau)\rangle$")
    plain_log_ticks(ax)
    return ax


def plot_path(path, ax=None, stress: bool = False, fit: bool = True, label: str | None = None, color=None):
    """High-dimensional MSD: Delta R^2 (or Delta sigma^2) versus contour length Delta s."""
    ax = _ax(ax)
    r = path.results
    y = r.dsigma2 if stress else r.dR2
    line = ax.loglog(r.ds, y, "o-", ms=3, color=color, label=label)[0]
    if fit and len(r.ds) > 3:
        try:
            f = path.fit(stress=stress)
            text = f"slope {f.exponent:.2f}" + ("" if stress else f", $D_f$ = 2/slope = {2 / f.exponent:.2f}")
            eye_guide(ax, f, color=line.get_color(), text=text)
        except ValueError:
            pass
    ax.set_xlabel(r"contour length $\Delta s$")
    ax.set_ylabel(r"$\langle\Delta\sigma^2\rangle$" if stress else r"$\Delta R^2$")
    plain_log_ticks(ax)
    return ax


def plot_modulus(omega, G_abs, ax=None, label: str | None = None, color=None):
    ax = _ax(ax)
    ax.loglog(omega, G_abs, "-", color=color, label=label)
    ax.set_xlabel(r"$\omega$")
    ax.set_ylabel(r"$|G^*(\omega)|$")
    plain_log_ticks(ax)
    return ax


def plot_drops(drops, ax=None, label: str | None = None, color=None):
    """Histogram of relative energy drops on log axes."""
    ax = _ax(ax)
    r = drops.results
    if len(r.bins):
        ax.loglog(r.bins, r.density, "o-", ms=3, color=color, label=label)
    ax.set_xlabel(r"$-\Delta U(\Delta t)/U(t)$")
    ax.set_ylabel("probability density")
    plain_log_ticks(ax)
    return ax
