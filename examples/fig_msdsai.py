"""SI Fig. MSDsai: strain (top) and stress (bottom) MSDs by radius tertile, for the smallest and largest xi.

python examples/fig_msdsai.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from campaign import SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import BubbleMSD, StrainMSD, StressMSD, fit_power_law  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    xis = [c["xis"][0], c["xis"][-1]]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    rows = {}
    for col, xi in enumerate(xis):
        paths = ripen_paths(study, args.scale, xi)
        t = BubbleMSD(StrainMSD(paths, t_min=c["t_min"]).run(), StressMSD(paths, t_min=c["t_min"]).run()).by_tertile()
        for row, key in enumerate(("strain", "stress")):
            ax = axes[row, col]
            for g, name in enumerate(("small", "medium", "large")):
                ax.loglog(t[key]["lagtimes"], t[key]["msd"][g], label=f"{name} bubbles")
                if len(t[key]["lagtimes"]) > 3:
                    rows[f"{key} exponent, {name} tertile, xi={xi:g}"] = (
                        fit_power_law(
                            t[key]["lagtimes"], t[key]["msd"][g], decades=1.0 if key == "strain" else 0.5
                        ).exponent,
                        "same for all tertiles",
                    )
            ax.set(xlabel=r"$\tau$", ylabel=f"{key} MSD", title=f"{key}, xi = {xi:g}")
            ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    save(fig, args.out, "fig_msdsai.png")
    report("fig_msdsai", args.scale, rows)


if __name__ == "__main__":
    main()
