"""Direct G*(omega) from small-amplitude oscillatory shear, beside Mason's estimate from the same foam (item 3).

A small-scale version (labelled as such in docs/rheology.md): one 3D foam of
the paper's Weibull radii at phi = 0.75, aged by ripening to t_age, then,
from that same state, for each xi:

* an unsheared ripening run over the window (frames every ``frame_dt``):
  strain and stress MSDs -> Mason's |G*(omega)| (ase_foam.analysis);
* oscillatory shear gamma0 sin(omega t) with ripening on, over >= 2 decades
  of omega: G', G'' by lock-in on sigma_xy(t) (ase_foam.shear.lock_in);
  the same with ripening off (the frozen landscape);
* the linear response of the aged minimum, G*(omega) = (1/V)[B - Xi^T
  (H + i omega xi)^-1 Xi] (ase_foam.elasticity.dynamic_moduli);
* an amplitude sweep at one omega (linear regime);
* the noise floor: the lock-in applied to the unsheared stress series.

Writes benchmarks/results/rheology_oscillatory.json and docs/img/rheology_oscillatory.png.

python examples/rheology_oscillatory.py [--scale quick|small]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ase_foam.analysis import StrainMSD, StressMSD, fit_power_law, mason_modulus  # noqa: E402
from ase_foam.calculator import BubbleCalculator  # noqa: E402
from ase_foam.dynamics import RipeningDynamics  # noqa: E402
from ase_foam.elasticity import dynamic_moduli, static_moduli  # noqa: E402
from ase_foam.minimize import minimize  # noqa: E402
from ase_foam.protocols import relaxed_foam  # noqa: E402
from ase_foam.shear import OscillatoryShear, StressRecorder, lock_in  # noqa: E402

SCALES = {
    "quick": dict(n=150, phi=0.8, t_age=5.0, window=40.0, xis=[1e-1], omegas=[0.3, 3.0], periods=3,
                  gamma0=1e-3, sweep=[1e-3, 1e-2], sweep_omega=1.0, frame_dt=0.5),
    "small": dict(n=1000, phi=0.75, t_age=30.0, window=300.0, xis=[1e-2, 1e-1], omegas=list(np.logspace(-1.0, 1.0, 5)),
                  periods=4, gamma0=1e-2, sweep=[1e-4, 1e-3, 1e-2, 3e-2, 1e-1], sweep_omega=10**-0.5, frame_dt=0.5),
}  # fmt: skip


def dt_for(xi: float) -> float:
    return min(0.1 * xi, 0.01) if xi <= 0.01 else 0.01


def oscillate(state, xi, omega, gamma0, periods, ripening, dt):
    atoms = state.copy()
    atoms.calc = BubbleCalculator()
    t0 = float(atoms.info.get("time", 0.0))
    # phase chosen so that gamma(t0) = 0: the run starts from the unstrained aged state
    dyn = RipeningDynamics(atoms, xi=xi, dt=dt, ripening=ripening, shear=OscillatoryShear(gamma0, omega, -omega * t0),
                           stability="ignore")  # fmt: skip
    period = 2 * np.pi / omega
    rec = StressRecorder(dyn)
    dyn.attach(rec, interval=max(1, int(period / dt / 200)))
    w0 = time.perf_counter()
    dyn.run(int(round(periods * period / dt)))
    wall = time.perf_counter() - w0
    r = rec.arrays()
    keep = r["t"] >= t0 + period  # drop the first period (transient)
    li = lock_in(r["t"][keep], r["stress"][keep, 5], gamma0, omega, -omega * t0)
    # the same in units of eps / <a>(t)^3 relative to the start: removes the plain coarsening of a ripening run
    a0 = float(np.mean(state.arrays["radii"]))
    scaled = r["stress"][keep, 5] * (r["mean_radius"][keep] / a0) ** 3
    ls = lock_in(r["t"][keep], scaled, gamma0, omega, -omega * t0)
    return dict(G_storage_scaled=ls.G_storage, G_loss_scaled=ls.G_loss, G_abs_scaled=ls.G_abs,
                mean_radius_growth=float(r["mean_radius"][-1] / a0),omega=omega, gamma0=gamma0, ripening=ripening, G_storage=li.G_storage, G_loss=li.G_loss,
                G_abs=li.G_abs, phase_deg=li.phase_deg, residual=li.residual, wall_s=wall,
                steps=int(dyn.nsteps - atoms.info.get("step", 0) * 0), stop=dyn.stop_reason)  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=tuple(SCALES), default="small")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workdir", default=str(HERE / "_runs" / "rheology"))
    p.add_argument("--out", default=str(HERE.parent / "docs" / "img"))
    p.add_argument("--results", default=str(HERE.parent / "benchmarks" / "results" / "rheology_oscillatory.json"))
    args = p.parse_args()
    c = SCALES[args.scale]
    work = Path(args.workdir) / args.scale
    work.mkdir(parents=True, exist_ok=True)
    atoms, _ = relaxed_foam(c["n"], phi=c["phi"], dim=3, seed=args.seed, fmax=1e-10)
    # age the foam by ripening (xi = 0.1), then relax it: the common starting state
    age = RipeningDynamics(atoms, xi=0.1, dt=0.01)
    age.run_until(c["t_age"])
    aged = atoms.copy()
    aged.calc = BubbleCalculator()
    minimize(aged, fmax=1e-12)
    aged.info["time"] = c["t_age"]
    aged.info.pop("step", None)
    static = static_moduli(aged)
    print(f"aged state: N={len(aged)}, G={static.G:.4g} (G_mean {static.G_mean:.4g}), B={static.B:.4g}")
    out = dict(scale=args.scale, n=len(aged), phi=c["phi"], t_age=c["t_age"], window=c["window"],
               static=static.asdict(), xi={})  # fmt: skip
    fig, axes = plt.subplots(1, len(c["xis"]), figsize=(5.2 * len(c["xis"]), 4.3), squeeze=False)
    for xi, ax in zip(c["xis"], axes[0], strict=True):
        dt = dt_for(xi)
        res = dict(dt=dt)
        # unsheared continuation from the aged state: Mason's estimate and the noise floor
        traj = work / f"unsheared_xi{xi:g}.traj"
        a = aged.copy()
        a.calc = BubbleCalculator()
        dyn = RipeningDynamics(a, xi=xi, dt=dt, trajectory=traj, frame_dt=c["frame_dt"], stability="ignore")
        rec = StressRecorder(dyn)
        dyn.attach(rec, interval=max(1, int(0.05 / dt)))
        dyn.run_until(c["t_age"] + c["window"])
        dyn.close()
        r = rec.arrays()
        t_min = c["t_age"]
        s = StrainMSD(str(traj), t_min=t_min).run().results
        g = StressMSD(str(traj), t_min=t_min).run().results
        mean_a = float(np.mean(a.arrays["radii"]))
        om_m, G_m = mason_modulus(s.lagtimes, s.msd, g.msd)
        _, G_m_a = mason_modulus(s.lagtimes, s.msd, g.msd, mean_radius=mean_a)
        fs = fit_power_law(s.lagtimes, s.msd, decades=1.0)
        fg = fit_power_law(g.lagtimes, g.msd, decades=0.5)
        res["mason"] = dict(omega=om_m.tolist(), G_abs=G_m.tolist(), G_abs_mean_radius=G_m_a.tolist(), mean_radius=mean_a,
                            strain_exponent=fs.exponent, stress_exponent=fg.exponent,
                            beta=0.5 * (fs.exponent - fg.exponent), n_reduced=[int(v) for v in np.atleast_1d(s.n_reduced)])  # fmt: skip
        noise = {}
        for om in c["omegas"]:
            li = lock_in(r["t"], r["stress"][:, 5], c["gamma0"], om, -om * c["t_age"])
            noise[f"{om:.4g}"] = li.G_abs
        res["noise_floor_G_abs"] = noise
        # oscillatory shear, ripening on and off
        res["direct"] = [oscillate(aged, xi, om, c["gamma0"], c["periods"], True, dt) for om in c["omegas"]]
        res["frozen"] = [oscillate(aged, xi, om, c["gamma0"], c["periods"], False, dt) for om in c["omegas"]]
        res["sweep"] = [oscillate(aged, xi, c["sweep_omega"], g0, c["periods"], True, dt) for g0 in c["sweep"]]
        res["sweep_frozen"] = [oscillate(aged, xi, c["sweep_omega"], g0, c["periods"], False, dt) for g0 in c["sweep"]]
        wl = np.logspace(np.log10(min(c["omegas"]) / 3), np.log10(max(c["omegas"]) * 3), 30)
        lr = dynamic_moduli(aged, wl, xi)
        res["linear_response"] = dict(omega=wl.tolist(), G_storage=lr.real.tolist(), G_loss=lr.imag.tolist())
        om = np.array([d["omega"] for d in res["direct"]])
        Gd = np.array([d["G_abs"] for d in res["direct"]])
        beta_direct = fit_power_law(om, Gd, decades=None).exponent
        res["beta_direct"] = beta_direct  # over all omegas
        low = om <= 1.0 + 1e-9
        # the low-frequency decade
        res["beta_direct_low"] = fit_power_law(om[low], Gd[low], decades=None).exponent if low.sum() > 1 else None
        mlow = (om_m >= om[low].min()) & (om_m <= 1.0)
        res["beta_mason_low"] = fit_power_law(om_m[mlow], G_m[mlow], decades=None).exponent if mlow.sum() > 1 else None
        # ratio direct / Mason at the omegas both cover
        inside = (om >= om_m.min()) & (om <= om_m.max())
        ratio = Gd[inside] / np.interp(np.log(om[inside]), np.log(om_m), G_m) if inside.any() else np.array([])
        res["ratio_direct_over_mason"] = dict(omega=om[inside].tolist(), ratio=ratio.tolist())
        # Mason with the <a> factor: the 3 pi that would make it agree is 3 pi / ratio_a^2
        ratio_a = ratio / mean_a
        res["ratio_direct_over_mason_with_mean_radius"] = ratio_a.tolist()
        res["effective_3pi"] = (3 * np.pi / ratio_a**2).tolist()
        out["xi"][f"{xi:g}"] = res
        Gs = np.array([d["G_abs_scaled"] for d in res["direct"]])
        res["beta_direct_low_scaled"] = (
            fit_power_law(om[low], Gs[low], decades=None).exponent if low.sum() > 1 else None
        )
        print(f"xi={xi:g}: beta direct {beta_direct:.3f}, Mason beta {res['mason']['beta']:.3f}; ratio {ratio}")
        for d in res["direct"]:
            print(f"   w={d['omega']:.3g} G'={d['G_storage']:.4g} G''={d['G_loss']:.4g} res={d['residual']:.2g}")
        pos = np.ma.masked_less_equal  # a negative G' (noise-dominated) cannot be drawn on log axes
        ax.loglog(om, pos([d["G_storage"] for d in res["direct"]], 0), "o-", color="C0", label="G' (ripening)")
        ax.loglog(om, [abs(d["G_loss"]) for d in res["direct"]], "s-", color="C1", label="|G''| (ripening)")
        ax.loglog(om, pos([d["G_storage_scaled"] for d in res["direct"]], 0), "o:", color="C2", ms=3,
                  label=r"G' (ripening) $\times (\langle a\rangle/\langle a\rangle_0)^3$")  # fmt: skip
        ax.loglog(
            om, pos([d["G_storage"] for d in res["frozen"]], 0), "o", mfc="none", color="C0", label="G' (no ripening)"
        )
        ax.loglog(
            om, [abs(d["G_loss"]) for d in res["frozen"]], "s", mfc="none", color="C1", label="|G''| (no ripening)"
        )
        ax.loglog(wl, lr.real, "-", color="C0", lw=0.8, alpha=0.6, label="linear response G'")
        ax.loglog(wl, lr.imag, "-", color="C1", lw=0.8, alpha=0.6, label="linear response G''")
        ax.loglog(om_m, G_m, "k--", label=r"Mason $|G^*|$ ($\langle a\rangle$ = 1)")
        ax.loglog(
            list(noise and [float(k) for k in noise]), list(noise.values()), "x", color="gray", label="noise floor"
        )
        ax.axhline(static.G, color="gray", lw=0.6, ls=":")
        ax.set(
            xlabel=r"$\omega$", ylabel=r"modulus ($\epsilon/\mathrm{length}^3$)", title=f"xi = {xi:g}, N = {len(aged)}"
        )
        ax.legend(fontsize=6, frameon=False, loc="upper left")
        ins = ax.inset_axes([0.62, 0.1, 0.34, 0.3])
        for key, mk, lab in (("sweep", "o-", "ripening"), ("sweep_frozen", "s--", "no ripening")):
            ins.semilogx([d["gamma0"] for d in res[key]], [d["G_storage"] for d in res[key]], mk, ms=3, label=lab)
        ins.set_title(f"G' vs amplitude at omega = {c['sweep_omega']:.2g}", fontsize=6)
        ins.tick_params(labelsize=5)
        ins.set_ylim(bottom=0)
        ins.legend(fontsize=5, frameon=False)
    fig.tight_layout()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    fig.savefig(Path(args.out) / "rheology_oscillatory.png", dpi=120)
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    Path(args.results).write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
