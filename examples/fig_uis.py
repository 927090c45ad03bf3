"""SI Fig. UIS: U(t) and the inherent-structure energies U_IS(t) under runs at the two largest xi.

At xi = 1 FIRE finds unjammed minima (U_IS = 0): the polydispersity grown at high De
raises phi_J above 0.75.

    python examples/fig_uis.py [--scale quick|laptop|paper]
"""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, ripen_paths, save  # noqa: E402

from ase_foam.analysis import FoamTrajectory  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("ripen", "is"))
    xis = c["xis"][-2:]
    fig, axes = plt.subplots(len(xis), 1, figsize=(6, 3.2 * len(xis)), squeeze=False)
    rows = {}
    for ax, xi in zip(axes[:, 0], xis, strict=True):
        run = FoamTrajectory.load(ripen_paths(study, args.scale, xi)[0])
        data = json.loads((find(study, "is", xi=xi) / "is.json").read_text())
        n = np.interp(data["time"], run.times, run.n_bubbles)
        ax.plot(run.times, run.energy / run.n_bubbles, lw=0.8, label="U/N")
        u_is = np.array(data["U_IS"]) / n
        # late frames whose quench meets a double contact have no inherent structure (NaN rows)
        double = np.array(data.get("multiple_contacts", [False] * len(u_is)), dtype=bool)
        ok = np.isfinite(u_is) & ~double
        times = np.array(data["time"])
        ax.plot(times[ok], np.maximum(u_is[ok], 1e-12), "ko", ms=3, label=r"$U_{IS}/N$ (1e-12: unjammed)")
        if double.any():
            ax.plot(times[double], np.full(double.sum(), np.nanmax(run.energy / run.n_bubbles)), "rx", ms=4,
                    label="no IS: the quench meets a double periodic contact")  # fmt: skip
        ax.set(yscale="log", xlabel="t", title=f"xi = {xi:g}")
        ax.legend(fontsize=8, frameon=False)
        unjammed = np.array(data["unjammed"], dtype=bool)[ok]
        rows[f"fraction of unjammed IS, xi={xi:g}"] = (float(np.mean(unjammed)), "~1 at xi = 1")
        rows[f"mean U/U_IS gap per bubble, xi={xi:g}"] = (
            float(np.mean(np.array(data["U"])[ok] / n[ok] - u_is[ok])),
            "grows with xi",
        )
        rows[f"frames without an IS (double contact), xi={xi:g}"] = (
            f"{int(double.sum())} of {len(u_is)}, from t = {times[double].min():g}" if double.any() else 0,
            "the paper stops its runs there",
        )
    fig.tight_layout()
    save(fig, args.out, "fig_uis.png")
    report("fig_uis", args.scale, rows)


if __name__ == "__main__":
    main()
