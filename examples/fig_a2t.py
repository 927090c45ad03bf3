"""SI Fig. a2t: <a>^2(t) (dynamical scaling: linear in t) and the polydispersity std(a)/<a> for each xi.

python examples/fig_a2t.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import Coordination  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "qr"))
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ins = ax.inset_axes([0.58, 0.12, 0.38, 0.35])
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(c["xis"])))
    rows = {}
    series = [
        (f"xi = {xi:g}", ripen_paths(study, args.scale, xi)[0], col) for xi, col in zip(c["xis"], colors, strict=True)
    ]
    series.append(("QR (xi = 0)", find(study, "qr", seed=c["seeds"][0]) / "run.traj", "k"))
    for label, path, color in series:
        r = Coordination(path).run().results
        ax.plot(r.time[0], r.a2[0], color=color, label=label)
        ins.plot(r.time[0], r.polydispersity[0], color=color)
        late = r.time[0] >= c["t_min"] * 0.5
        if late.sum() > 3:
            slope = np.polyfit(r.time[0][late], r.a2[0][late], 1)[0]
            rows[f"d<a>^2/dt, {label}"] = (float(slope), "similar for all xi")
            rows[f"std(a)/<a> at the end, {label}"] = (float(r.polydispersity[0][-1]), "grows at large xi")
    ax.set(xlabel="t", ylabel=r"$\langle a\rangle^2$", title="radius evolution")
    ax.legend(fontsize=8, frameon=False)
    ins.set_title("std(a)/<a>", fontsize=7)
    ins.tick_params(which="both", labelsize=6)
    fig.tight_layout()
    save(fig, args.out, "fig_a2t.png")
    report("fig_a2t", args.scale, rows)


if __name__ == "__main__":
    main()
