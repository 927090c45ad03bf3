"""Fig. stressMSDs: high-dimensional MSDs, Delta R^2 (a) and Delta sigma^2 (b) versus contour length Delta s.

python examples/fig_stress_msds.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import PAPER, SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import PathMSD  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(5.2, 7.5))
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    for xi, color in zip(c["xis"], colors, strict=True):
        path = PathMSD(ripen_paths(study, args.scale, xi), t_min=c["t_min"]).run()
        path.plot(ax=ax_a, color=color, label=f"xi = {xi:g}", fit=xi == c["xis"][0])
        path.plot(ax=ax_b, stress=True, color=color, fit=xi == c["xis"][0])
        if path.results.fractal_dimension:
            rows[f"D_f = 2/slope, xi={xi:g}"] = (
                path.results.fractal_dimension,
                PAPER["fractal_dimension"] if xi <= 1e-3 else "-",
            )
            try:
                rows[f"stress slope vs Delta s, xi={xi:g}"] = (
                    path.fit(stress=True, decades=0.5).exponent,
                    0.9 if xi <= 1e-3 else "-",
                )
            except ValueError:
                pass
    ax_a.legend(fontsize=8, frameon=False)
    ax_a.set_title("(a) configuration path: $\\Delta R^2$ vs $\\Delta s$", fontsize=9)
    ax_b.set_title("(b) stress along the path", fontsize=9)
    fig.tight_layout()
    save(fig, args.out, "fig_stress_msds.png")
    report("fig_stress_msds", args.scale, rows)


if __name__ == "__main__":
    main()
