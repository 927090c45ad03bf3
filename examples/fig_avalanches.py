"""Fig. avalanches: relative energy drops (a), their distribution (b), mean U versus xi (c), U and U_IS (d-f).

python examples/fig_avalanches.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import json  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import EnergyDrops, FoamTrajectory, relative_changes  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "is"))
    xis = c["xis"]
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(xis)))
    fig = plt.figure(figsize=(13, 7))
    gs = fig.add_gridspec(3, 3)
    ax_a = fig.add_subplot(gs[0, :2])
    ax_b = fig.add_subplot(gs[1:, 0])
    ax_c = fig.add_subplot(gs[1:, 1])
    ax_def = [fig.add_subplot(gs[k, 2]) for k in range(3)]
    rows = {}
    means = []
    for k, (xi, color) in enumerate(zip(xis, colors, strict=True)):
        paths = ripen_paths(study, args.scale, xi)
        run = FoamTrajectory.load(paths[0]).window(c["t_min"])
        lag = max(int(round(1.0 / run.frame_dt)), 1)
        x = relative_changes(run.energy, lag)
        ax_a.plot(run.times[lag:], np.where(x < 0, -x, np.nan), lw=0.7, color=color, label=f"xi = {xi:g}")
        drops = EnergyDrops(paths, delta_t=1.0, t_min=c["t_min"]).run()
        drops.plot(ax=ax_b, color=color, label=f"xi = {xi:g}")
        rows[f"drop excess kurtosis, xi={xi:g}"] = (drops.results.excess_kurtosis, "heavy tail for xi <= 1e-3")
        rows[f"largest drop, xi={xi:g}"] = (drops.results.max_drop, "~0.1 at xi = 1e-4")
        windows = [FoamTrajectory.load(p).window(c["t_min"]) for p in paths]
        u = [np.nanmean(w.energy / w.n_bubbles) for w in windows]
        means.append((xi, np.mean(u), np.std(u) / np.sqrt(len(u)) if len(u) > 1 else 0.0))
        data = json.loads((find(study, "is", xi=xi) / "is.json").read_text())
        if k < 3:
            ax = ax_def[k]
            full = FoamTrajectory.load(paths[0])
            ax.plot(full.times, full.energy / full.n_bubbles, color=color, lw=0.8, label="U/N")
            n = np.interp(data["time"], full.times, full.n_bubbles)
            ax.plot(data["time"], np.array(data["U_IS"]) / n, "o", ms=3, color="k", label=r"$U_{IS}/N$")
            ax.set_yscale("log")
            ax.set_title(f"({'def'[k]}) xi = {xi:g}", fontsize=9)
            if k == 0:
                ax.legend(fontsize=7, frameon=False)
    ax_a.set(yscale="log", xlabel="t", ylabel=r"$-\Delta U(\Delta t=1)/U$")
    ax_a.set_title("(a) energy drops", fontsize=9)
    ax_a.legend(fontsize=7, frameon=False, ncol=len(xis))
    ax_b.set_title("(b) distribution of drops", fontsize=9)
    m = np.array(means)
    ax_c.errorbar(m[:, 0], m[:, 1], yerr=m[:, 2], fmt="o-", color="k")
    ax_c.set(
        xscale="log",
        yscale="log",
        xlabel=r"$\xi$",
        ylabel=r"$\langle U/N\rangle$",
    )
    ax_c.set_title("(c) mean energy rises with xi", fontsize=9)
    rows["mean U/N increases with xi"] = (bool(np.all(np.diff(m[:, 1]) > 0)), "yes")
    ax_def[-1].set_xlabel("t")
    fig.tight_layout()
    save(fig, args.out, "fig_avalanches.png")
    report("fig_avalanches", args.scale, rows)


if __name__ == "__main__":
    main()
