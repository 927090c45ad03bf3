"""Fig. reset: viscous foams scrambled at t_s relax slowly back to their steady state, with or without ripening.

(a) U/N(t) after the scramble (ripening on: light; off: dark) against the
unscrambled run (dashed); (b) <z>(t).

    python examples/fig_reset.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import Coordination, FoamTrajectory  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "scramble"))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(6, 7.5), sharex=True)
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    for xi, color in zip(c["xis"], colors, strict=True):
        base = FoamTrajectory.load(ripen_paths(study, args.scale, xi)[0])
        zb = Coordination(base).run().results
        ax_a.plot(base.times, base.energy / base.n_bubbles, "--", color=color, lw=0.8)
        ax_b.plot(zb.time[0], zb.mean_z[0], "--", color=color, lw=0.8)
        for ripening, alpha in ((True, 0.5), (False, 1.0)):
            run = FoamTrajectory.load(find(study, "scramble", xi=xi, ripening_after=ripening) / "run.traj")
            z = Coordination(run).run().results
            label = f"xi = {xi:g}, ripening {'on' if ripening else 'off'}"
            ax_a.plot(run.times, run.energy / run.n_bubbles, color=color, alpha=alpha, label=label)
            ax_b.plot(z.time[0], z.mean_z[0], color=color, alpha=alpha)
            # compare where both runs exist: either may stop early when two bubbles span the box
            t_cmp = min(run.times[-1], base.times[-1])
            u_run = np.interp(t_cmp, run.times, run.energy / run.n_bubbles)
            u_base = np.interp(t_cmp, base.times, base.energy / base.n_bubbles)
            rows[f"U/N at the end / baseline, xi={xi:g}, ripening {'on' if ripening else 'off'}"] = (
                f"{u_run / u_base:.3g} at t = {t_cmp:.0f}",
                "> 1, slower recovery at larger xi",
            )
    ax_a.axvline(c["scramble_at"], color="grey", ls=":")
    ax_a.set(yscale="log", ylabel="U/N", title="(a) energy after a scramble (dashed: unscrambled)")
    ax_a.legend(fontsize=6, frameon=False, ncol=2)
    ax_b.axvline(c["scramble_at"], color="grey", ls=":")
    ax_b.set(xlabel="t", ylabel=r"$\langle z\rangle$", title="(b) coordination")
    fig.tight_layout()
    save(fig, args.out, "fig_reset.png")
    report("fig_reset", args.scale, rows)


if __name__ == "__main__":
    main()
