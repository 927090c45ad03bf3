"""Fig. MSDs: strain (a) and stress (b) MSDs for several xi, with |G*(omega)| in the inset.

python examples/fig_msds.py                 # laptop scale (minutes)
python examples/fig_msds.py --scale paper   # N = 1000, 4 seeds, xi = 1e-4 .. 1 (days on 2 cores)
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import PAPER, SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import StrainMSD, StressMSD, mason_modulus  # noqa: E402
from ase_foam.analysis.plotting import eye_guide, plain_log_ticks  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(5.2, 7.5))
    inset = ax_b.inset_axes([0.6, 0.1, 0.37, 0.33])
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    for xi, color in zip(c["xis"], colors, strict=True):
        paths = ripen_paths(study, args.scale, xi)
        strain = StrainMSD(paths, t_min=c["t_min"]).run()
        stress = StressMSD(paths, t_min=c["t_min"]).run()
        strain.plot(ax=ax_a, color=color, label=f"xi = {xi:g}", fit=False)
        stress.plot(ax=ax_b, color=color, fit=False)
        if len(strain.results.lagtimes) > 3:
            fa, fb = strain.fit(), stress.fit()
            rows[f"strain MSD exponent a, xi={xi:g}"] = (fa.exponent, PAPER["strain_exponent"] if xi <= 1e-3 else "-")
            rows[f"stress MSD exponent b, xi={xi:g}"] = (fb.exponent, PAPER["stress_exponent"] if xi <= 1e-3 else "-")
            rows[f"beta = (a - b)/2, xi={xi:g}"] = (
                (fa.exponent - fb.exponent) / 2,
                PAPER["beta"] if xi <= 1e-3 else "-",
            )
            if xi == c["xis"][0]:
                eye_guide(ax_a, fa, color="k")
                eye_guide(ax_b, fb, color="k")
            omega, G = mason_modulus(strain.results.lagtimes, strain.results.msd, stress.results.msd)
            inset.loglog(omega, G, color=color)
    ax_a.legend(fontsize=8, frameon=False)
    ax_a.set_title(f"(a) strain MSD, N = {c['n']}, {len(c['seeds'])} seeds, t > {c['t_min']:g}", fontsize=9)
    ax_b.set_title("(b) stress MSD; inset |G*(w)| (Mason)", fontsize=9)
    inset.set_xlabel(r"$\omega$", fontsize=7)
    inset.set_ylabel(r"$|G^*|$", fontsize=7)
    inset.tick_params(which="both", labelsize=6)
    plain_log_ticks(inset)
    fig.tight_layout()
    save(fig, args.out, "fig_msds.png")
    report("fig_msds", args.scale, rows)


if __name__ == "__main__":
    main()
