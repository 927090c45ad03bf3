"""SI Fig. rheology: |J(omega)| (a) and |G*(omega)| (b) for each xi; inset: the local exponent of G* near omega = 0.02 versus De.

python examples/fig_rheology.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import StrainMSD, StressMSD, compliance, local_slopes, mason_modulus  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen",))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(5.2, 7.5))
    ins = ax_b.inset_axes([0.6, 0.12, 0.36, 0.33])
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows, slopes = {}, []
    for xi, color in zip(c["xis"], colors, strict=True):
        paths = ripen_paths(study, args.scale, xi)
        s = StrainMSD(paths, t_min=c["t_min"]).run().results
        g = StressMSD(paths, t_min=c["t_min"]).run().results
        if len(s.lagtimes) < 3:
            continue
        omega, G = mason_modulus(s.lagtimes, s.msd, g.msd)
        ax_a.loglog(omega, compliance(omega, G), color=color, label=f"xi = {xi:g}")
        ax_b.loglog(omega, G, color=color)
        w0 = 0.02 if omega.min() <= 0.02 <= omega.max() else omega.min()
        beta = float(np.interp(np.log(w0), np.log(omega), local_slopes(omega, G)))
        slopes.append((xi * 0.05, beta))
        rows[f"local exponent of |G*| at w = {w0:.3g}, xi={xi:g}"] = (
            beta,
            "~0.2-0.3 at low De, -> 0 (elastic) at high De",
        )
    if slopes:
        sl = np.array(slopes)
        ins.semilogx(sl[:, 0], sl[:, 1], "ko-", ms=3)
    ins.set_xlabel("De", fontsize=7)
    ins.set_ylabel("slope", fontsize=7)
    ins.tick_params(which="both", labelsize=6)
    ax_a.set(xlabel=r"$\omega$", ylabel=r"$|J(\omega)|$", title="(a) creep compliance")
    ax_a.legend(fontsize=8, frameon=False)
    ax_b.set(xlabel=r"$\omega$", ylabel=r"$|G^*(\omega)|$", title="(b) dynamic modulus")
    fig.tight_layout()
    save(fig, args.out, "fig_rheology.png")
    report("fig_rheology", args.scale, rows)


if __name__ == "__main__":
    main()
