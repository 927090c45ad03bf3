"""Dynamical scaling over the analysis window: is P(a/<a>) stationary where the paper analyses (t > 180)?

(a) <a>^2(t) for each xi and QR (ensemble mean), with the paper's 0.49 and
t = 180 marked; (b) P(a/<a>) at four times of the window (QR, or the smallest
xi); (c) a_max/<a>(t); (d) U/N(t). The numbers (d<a>^2/dt, the drifts of U/N
and a_max/<a>, the KS distance of P(a/<a>) between the start and the end of
the window against the seed-to-seed distance) are
:class:`ase_foam.analysis.scaling.DynamicalScaling`'s.

    python examples/fig_scaling.py [--scale quick|laptop|medium|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis.scaling import DynamicalScaling  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "qr"))
    series = [(f"xi = {xi:g}", ripen_paths(study, args.scale, xi)) for xi in c["xis"]]
    series.append(("QR", [find(study, "qr", seed=s) / "run.traj" for s in c["seeds"]]))
    colors = dict(zip([s[0] for s in series], plt.cm.viridis(np.linspace(0, 0.85, len(series) - 1)), strict=False))
    colors["QR"] = "k"
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    (ax_a, ax_p), (ax_m, ax_u) = axes
    rows, shown = {}, None
    for label, paths in series:
        whole = DynamicalScaling(paths).run().results
        t_lo = min(c["t_min"], 0.5 * whole.window[1])
        d = DynamicalScaling(paths, t_min=t_lo).run()
        res, summary = d.results, d.summary()
        t, a2 = whole.a2_mean
        ax_a.plot(t, a2, color=colors[label], label=label)
        for key, ax in (("amax_ratio", ax_m), ("u_per_bubble", ax_u)):
            grid = whole.time[int(np.argmin([len(x) for x in whole.time]))]
            mean = np.nanmean([np.interp(grid, tt, y) for tt, y in zip(whole.time, whole[key], strict=True)], axis=0)
            ax.plot(grid, mean, color=colors[label], label=label)
        if label == "QR" or shown is None:
            shown = (label, res)
        rows[f"{label}: window"] = (f"{res.window[0]:g}-{res.window[1]:g}", "t > 180")
        rows[f"{label}: t at <a>^2 = 0.49"] = (whole.t_a2, "~0.49 at steady state")
        rows[f"{label}: d<a>^2/dt in the window"] = (summary["a2_slope"][0], "constant in scaling")
        rows[f"{label}: U/N drift per unit time"] = (summary["drift_per_time"]["u_per_bubble"][0], "0 in scaling")
        rows[f"{label}: a_max/<a> drift per unit time"] = (summary["drift_per_time"]["amax_ratio"][0], "0 in scaling")
        rows[f"{label}: KS of P(a/<a>), start vs end / between seeds"] = (
            f"{summary['ks_first_vs_last_fifth']:.3f} / {summary['ks_between_seeds_late']:.3f}",
            "start vs end within the seed noise",
        )
    label, res = shown
    centres = 0.5 * (res.histogram_edges[1:] + res.histogram_edges[:-1])
    shades = plt.cm.plasma(np.linspace(0.1, 0.8, len(res.histograms)))
    for (when, hist), col in zip(res.histograms.items(), shades, strict=True):
        ax_p.plot(centres, hist, color=col, label=f"t = {when:.0f}")
    ax_a.axhline(0.49, color="grey", ls=":", lw=1)
    ax_a.axvline(180, color="grey", ls="--", lw=1)
    ax_a.set(xlabel="t", ylabel=r"$\langle a\rangle^2$", title="(a) mean size (dotted: 0.49; dashed: t = 180)")
    ax_a.legend(fontsize=8, frameon=False)
    ax_p.set(xlabel=r"$a/\langle a\rangle$", ylabel="P", title=f"(b) scaled radii over the window, {label}")
    ax_p.legend(fontsize=8, frameon=False)
    ax_m.set(xlabel="t", ylabel=r"$a_{max}/\langle a\rangle$", title="(c) the largest bubble")
    ax_u.set(xlabel="t", ylabel="U/N", yscale="log", title="(d) energy per bubble (stationary in scaling)")
    for ax in axes.flat:
        ax.grid(alpha=0.25)
    fig.tight_layout()
    save(fig, args.out, "fig_scaling.png")
    report("fig_scaling", args.scale, rows)


if __name__ == "__main__":
    main()
