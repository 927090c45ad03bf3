"""SI Fig. dsdt: the mean contour length <Delta s> of the 3N-dimensional path against lag time tau.

A unit slope means Delta s and tau are interchangeable, which is why the
high-dimensional MSDs look like the ordinary ones.

    python examples/fig_dsdt.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import PathMSD, fit_power_law  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    for xi, color in zip(c["xis"], colors, strict=True):
        p = PathMSD(ripen_paths(study, args.scale, xi), t_min=c["t_min"], stress=False).run().results
        ax.loglog(p.lag_times, p.ds_vs_tau, color=color, label=f"xi = {xi:g}")
        rows[f"slope of <Delta s> vs tau, xi={xi:g}"] = (
            fit_power_law(p.lag_times, p.ds_vs_tau, decades=None).exponent,
            1.0,
        )
    ax.set(xlabel=r"lag time $\tau$", ylabel=r"$\langle\Delta s\rangle$")
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    save(fig, args.out, "fig_dsdt.png")
    report("fig_dsdt", args.scale, rows)


if __name__ == "__main__":
    main()
