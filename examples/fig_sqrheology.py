"""Fig. sqrheology: random quench (RQ) versus quasistatic ripening (QR).

(a) Delta R^2 versus Delta s of RQ relaxation paths (early part with
U/U_IS > 10 dropped) beside the QR path; (b) distributions of U/N of RQ and
QR minima; (c) distributions of <z> - z_c.

    python examples/fig_sqrheology.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import PAPER, SCALES, campaign, find, parser, report, save  # noqa: E402

from ase_foam import io as fio  # noqa: E402
from ase_foam.analysis import PathMSD, minima_statistics  # noqa: E402
from ase_foam.protocols import random_quench, snapshots_near_a2  # noqa: E402


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("qr", "rq"))
    qr_folder = find(study, "qr", seed=c["seeds"][0])
    rq_folders = [study.folder(r) for r in study.runs if r.protocol == "rq"]
    rq_folder = rq_folders[0]
    qr_frames = fio.read(qr_folder / "run.traj", ":")
    # a few recorded relaxation paths from the last QR snapshot (seeded, cached)
    paths = []
    for k in range(2):
        p = rq_folder / f"path_{k}.traj"
        if not p.exists():
            random_quench(qr_frames[-1], seed=100 + k, trajectory=p, interval=50)
        paths.append(p)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    rows = {}
    rq_path = PathMSD(paths, t_min=None, drop_above=10.0, stress=False).run()
    rq_path.plot(ax=axes[0], label="RQ (FIRE from random)", color="C3", fit=False)
    qr_path = PathMSD([qr_folder / "run.traj"], t_min=None, stress=False).run()
    qr_path.plot(ax=axes[0], label="QR", color="C0", fit=False)
    for k, (name, res, color) in enumerate((("RQ", rq_path, "C3"), ("QR", qr_path, "C0"))):
        d_f = res.results.fractal_dimension
        if d_f:  # the fits in a corner: drawn on the curves, the two guides' labels collide
            axes[0].text(0.97, 0.06 + 0.07 * k, f"{name}: slope {2 / d_f:.2f}, $D_f$ = 2/slope = {d_f:.2f}",
                         transform=axes[0].transAxes, ha="right", fontsize=8, color=color)  # fmt: skip
    axes[0].legend(fontsize=8, frameon=False)
    axes[0].set_title("(a) path geometry", fontsize=9)
    for name, res in (("RQ", rq_path), ("QR", qr_path)):
        if res.results.fractal_dimension:
            rows[f"{name}: D_f"] = (res.results.fractal_dimension, PAPER["fractal_dimension"])
    rq = minima_statistics([m for f in rq_folders for m in fio.read(f / "minima.traj", ":")])
    if "rq_a2" in c:  # the paper's comparison: the QR minima the RQ ensemble was built from (matched <a>^2)
        qr_states = [
            snap
            for s in c["seeds"]
            for snap in snapshots_near_a2(
                fio.read(find(study, "qr", seed=s) / "run.traj", ":"), a2=c["rq_a2"], n=c["rq_snapshots"]
            )
        ]
    else:
        qr_states = qr_frames[len(qr_frames) // 2 :]
    qr = minima_statistics(qr_states)
    rows["RQ minima / QR states compared"] = (f"{len(rq['U_per_bubble'])} / {len(qr_states)}", "1000 / ~50")
    rows["mean U/N: RQ"] = (float(rq["U_per_bubble"].mean()), "above QR")
    rows["mean U/N: QR"] = (float(qr["U_per_bubble"].mean()), "near the lower bound of RQ")
    bins = np.linspace(
        min(rq["U_per_bubble"].min(), qr["U_per_bubble"].min()),
        max(rq["U_per_bubble"].max(), qr["U_per_bubble"].max()),
        15,
    )
    axes[1].hist(rq["U_per_bubble"], bins=bins, alpha=0.6, color="C3", label="RQ minima", density=True)
    axes[1].hist(qr["U_per_bubble"], bins=bins, alpha=0.6, color="C0", label="QR states", density=True)
    axes[1].set(xlabel="U/N", title="(b) energies of minima")
    axes[1].legend(fontsize=8, frameon=False)
    axes[2].hist(rq["z_minus_zc"], bins=12, alpha=0.6, color="C3", density=True)
    axes[2].hist(qr["z_minus_zc"], bins=12, alpha=0.6, color="C0", density=True)
    axes[2].set(xlabel=r"$\langle z\rangle - z_c$ (non-rattlers)", title="(c) coordination")
    rows["mean U/N: QR below RQ"] = (
        bool(qr["U_per_bubble"].mean() < rq["U_per_bubble"].mean()),
        "QR near the lower bound of RQ",
    )
    rows["<z>-z_c: QR minus RQ"] = (float(qr["z_minus_zc"].mean() - rq["z_minus_zc"].mean()), "slightly negative")
    fig.tight_layout()
    save(fig, args.out, "fig_sqrheology.png")
    report("fig_sqrheology", args.scale, rows)


if __name__ == "__main__":
    main()
