"""SI Fig. dr2a: MSD of each bubble times its radius against its radius, at tau = 1 (a) and tau = 10 (b).

A homogeneous continuum (MSD ~ 1/a) gives a horizontal line.

    python examples/fig_dr2a.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import BubbleMSD, StrainMSD, fit_power_law  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    fig, axes = plt.subplots(2, 1, figsize=(5.2, 7.5))
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    for xi, color in zip(c["xis"], colors, strict=True):
        strain = StrainMSD(ripen_paths(study, args.scale, xi), t_min=c["t_min"]).run()
        bm = BubbleMSD(strain)
        for ax, tau in zip(axes, (1.0, 10.0), strict=True):
            if tau > strain.results.tau_max:  # this run is too short for the lag: say so, do not fake it
                if tau == 1.0:
                    rows[f"d log(MSD a)/d log a at tau=1, xi={xi:g}"] = (
                        f"n/a (tau_max = {strain.results.tau_max:g} < 1)",
                        "~0 (weak increase for low De)",
                    )
                ax.text(
                    0.5,
                    0.5,
                    f"tau = {tau:g} > tau_max = {strain.results.tau_max:g}\n(run too short)",
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                    color=color,
                )
                continue
            a, y = bm.msd_times_radius(tau)
            edges = np.quantile(a, np.linspace(0, 1, 9))
            idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, 7)
            centres = [a[idx == k].mean() for k in range(8) if np.any(idx == k)]
            means = [y[idx == k].mean() for k in range(8) if np.any(idx == k)]
            ax.plot(a, y, ".", ms=2, color=color, alpha=0.3)
            ax.plot(centres, means, "o-", color=color, label=f"xi = {xi:g}")
            if tau == 1.0 and len(a) > 3:
                rows[f"d log(MSD a)/d log a at tau=1, xi={xi:g}"] = (
                    fit_power_law(a, y, decades=None).exponent,
                    "~0 (weak increase for low De)",
                )
    for ax, tau in zip(axes, (1.0, 10.0), strict=True):
        ax.set(
            xscale="log",
            yscale="log",
            xlabel="bubble radius a",
            ylabel=r"$\langle\Delta r^2\rangle\,a$",
            title=f"tau = {tau:g}",
        )
    axes[0].legend(fontsize=8, frameon=False)
    fig.tight_layout()
    save(fig, args.out, "fig_dr2a.png")
    report("fig_dr2a", args.scale, rows)


if __name__ == "__main__":
    main()
