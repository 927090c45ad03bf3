"""Fig. MSDs: strain (a) and stress (b) MSDs for several xi, with |G*(omega)| in the inset.

python examples/fig_msds.py                 # laptop scale (minutes)
python examples/fig_msds.py --scale paper   # N = 1000, 4 seeds, xi = 1e-4 .. 1 (days on 2 cores)
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import PAPER, SCALES, campaign, find, parser, pm, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import StrainMSD, StressMSD, mason_modulus  # noqa: E402
from ase_foam.analysis.plotting import eye_guide, plain_log_ticks  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "qr"))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(5.2, 7.5))
    inset = ax_b.inset_axes([0.6, 0.1, 0.37, 0.33])
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    series = [
        (f"xi={xi:g}", ripen_paths(study, args.scale, xi), color, c["t_min"], xi <= 1e-3)
        for xi, color in zip(c["xis"], colors, strict=True)
    ]
    # QR, the paper's low-xi limit: its frames every qr_dt, its window as the others' where the run reaches it
    qr_paths = [find(study, "qr", seed=s) / "run.traj" for s in c["seeds"]]
    series.append(("QR", qr_paths, "k", min(c["t_min"], 0.5 * c["qr_t"]), True))
    rows = {}
    for label, paths, color, t_min, low in series:
        strain = StrainMSD(paths, t_min=t_min).run()
        stress = StressMSD(paths, t_min=t_min).run()
        strain.plot(ax=ax_a, color=color, label=label.replace("=", " = "), fit=False)
        stress.plot(ax=ax_b, color=color, fit=False)
        if len(strain.results.lagtimes) > 3:
            fa, fb = strain.fit(), stress.fit()
            paper = {k: PAPER[k] if low else "-" for k in ("strain_exponent", "stress_exponent", "beta")}
            rows[f"strain MSD exponent a, {label}"] = (fa.exponent, paper["strain_exponent"])
            rows[f"stress MSD exponent b, {label}"] = (fb.exponent, paper["stress_exponent"])
            rows[f"beta = (a - b)/2, {label}"] = ((fa.exponent - fb.exponent) / 2, paper["beta"])
            if len(paths) > 1:  # seed-to-seed error bars: each seed fitted over the ensemble's window
                a_k, b_k = strain.fit_runs(), stress.fit_runs()
                rows[f"a per seed (mean +- s.e.), {label}"] = (pm(a_k), paper["strain_exponent"])
                rows[f"b per seed (mean +- s.e.), {label}"] = (pm(b_k), paper["stress_exponent"])
                rows[f"beta per seed (mean +- s.e.), {label}"] = (pm((a_k - b_k) / 2), paper["beta"])
            rows[f"fit window (tau), {label}"] = (f"{fa.xrange[0]:.3g}-{fa.xrange[1]:.3g}", "lags up to ~10")
            if label == series[0][0]:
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
