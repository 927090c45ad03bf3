"""Fig. QSreset: scrambling a quasistatic (QR) foam changes neither its coordination nor its radius statistics.

(a) <z>(t) with and without a positional scramble, and (inset) the
autocorrelation of the fluctuating mean coordination; (b) <a>^2(t) and
(inset) std(a)/<a>.

    python examples/fig_qsreset.py [--scale quick|laptop|paper]
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from campaign import SCALES, campaign, find, parser, report, save  # noqa: E402

from ase_foam import io as fio  # noqa: E402
from ase_foam.analysis import Coordination  # noqa: E402
from ase_foam.dynamics import QuasistaticRipening  # noqa: E402


def scrambled_qr(qr_traj, out, t_s, t_end, dt):
    if out.exists() and fio.count_frames(out) > 0 and fio.read(out).info["time"] >= t_end - 1e-9:
        return out
    frames = fio.read(qr_traj, ":")
    times = np.array([f.info["time"] for f in frames])
    start = frames[int(np.argmin(np.abs(times - t_s)))]
    qr = QuasistaticRipening(start, dt=dt, trajectory=out)
    qr.scramble(seed=7)
    qr.run_until(t_end)
    qr.close()
    return out


def main():
    args = parser(__doc__).parse_args()
    c = SCALES[args.scale]
    study = campaign(args.scale, args.scheduler, args.workers, needs=("qr",))
    qr_traj = find(study, "qr", seed=c["seeds"][0]) / "run.traj"
    t_s = 0.5 * c["qr_t"]
    scr = scrambled_qr(qr_traj, qr_traj.parent / "scrambled.traj", t_s, c["qr_t"], c["qr_dt"])
    base = Coordination(qr_traj).run().results
    pert = Coordination(scr).run().results
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(5.2, 7.5))
    ax_a.plot(base.time[0], base.mean_z[0], color="C0", alpha=0.5, label="unscrambled")
    ax_a.plot(pert.time[0], pert.mean_z[0], color="C0", label=f"scrambled at t = {t_s:g}")
    ax_a.axvline(t_s, color="grey", ls=":")
    ax_a.set(xlabel="t", ylabel=r"$\langle z\rangle$", title="(a) QR coordination")
    ax_a.legend(fontsize=8, frameon=False)
    ins = ax_a.inset_axes([0.62, 0.55, 0.35, 0.4])
    after = base.time[0] >= t_s
    ins.semilogx(base.lags[0][1:], base.z_autocorrelation[0][1:], color="C0", alpha=0.5)
    ins.semilogx(pert.lags[0][1:], pert.z_autocorrelation[0][1:], color="C0")
    ins.set_title("C(tau)", fontsize=7)
    ins.tick_params(which="both", labelsize=6)
    ax_b.plot(base.time[0], base.a2[0], color="C1", alpha=0.5)
    ax_b.plot(pert.time[0], pert.a2[0], color="C1")
    ax_b.axvline(t_s, color="grey", ls=":")
    ax_b.set(xlabel="t", ylabel=r"$\langle a\rangle^2$", title="(b) mean radius squared")
    ins2 = ax_b.inset_axes([0.1, 0.55, 0.35, 0.4])
    ins2.plot(base.time[0], base.polydispersity[0], color="C1", alpha=0.5)
    ins2.plot(pert.time[0], pert.polydispersity[0], color="C1")
    ins2.set_title("std(a)/<a>", fontsize=7)
    ins2.tick_params(which="both", labelsize=6)
    fig.tight_layout()
    save(fig, args.out, "fig_qsreset.png")
    z_base = base.mean_z[0][after].mean()
    z_pert = pert.mean_z[0][1:].mean() if len(pert.mean_z[0]) > 1 else pert.mean_z[0].mean()
    report(
        "fig_qsreset",
        args.scale,
        {
            "<z> after t_s: scrambled minus unscrambled": (float(z_pert - z_base), "no significant change"),
            "<a>^2 at the end: scrambled / unscrambled": (float(pert.a2[0][-1] / base.a2[0][-1]), "~1"),
        },
    )


if __name__ == "__main__":
    main()
