"""Flow curves under steady shear, with and without ripening, and energy drops under slow shear (item 4).

A small-scale version (labelled as such in docs/rheology.md): one 3D foam of
the paper's Weibull radii at phi = 0.75 (N = 300), xi = 0.1:

* steady shear at rates over >= 2 decades to a total strain ``strain``; the
  steady stress is the mean sigma_xy over the second half of the strain;
  ripening off, and ripening on where the run stays within the paper's time
  range (t <= ``t_ripen_max``);
* a Herschel-Bulkley fit sigma = sigma_y + K gamma_dot^n (ripening off);
* quasistatic shear (xi -> 0, ase_foam.shear.QuasistaticShear) to the same
  strain: its mean stress is the yield stress of the xi -> 0 limit, and its
  relative energy drops per strain step, beside the drops of quasistatic
  ripening (QR) of the same foam per unit time.

Weissenberg number Wi = xi gamma_dot / eps (lengths in units of the mean
radius ~ 0.65 here); the ratio of shear to ripening is gamma_dot / alpha.

Writes benchmarks/results/rheology_flow.json and docs/img/rheology_flow.png.

python examples/rheology_flow.py [--scale quick|small]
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
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import curve_fit  # noqa: E402

from ase_foam.analysis.intermittency import relative_changes  # noqa: E402
from ase_foam.calculator import BubbleCalculator  # noqa: E402
from ase_foam.dynamics import QuasistaticRipening, RipeningDynamics  # noqa: E402
from ase_foam.minimize import minimize  # noqa: E402
from ase_foam.protocols import relaxed_foam  # noqa: E402
from ase_foam.shear import QuasistaticShear, SteadyShear, StressRecorder  # noqa: E402

SCALES = {
    "quick": dict(n=150, phi=0.8, xi=0.1, rates=[1e-2, 1e-1], strain=0.2, t_ripen_max=50.0, aqs_step=1e-2,
                  qr_dt=0.5, qr_t=5.0),
    "small": dict(n=300, phi=0.75, xi=0.1, rates=[1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1], strain=1.0,
                  t_ripen_max=200.0, aqs_step=2e-3, qr_dt=0.1, qr_t=30.0),
}  # fmt: skip


def steady(state, xi, rate, strain, ripening):
    atoms = state.copy()
    atoms.calc = BubbleCalculator()
    dt = 0.01
    dyn = RipeningDynamics(atoms, xi=xi, dt=dt, ripening=ripening, shear=SteadyShear(rate), stability="ignore")
    rec = StressRecorder(dyn)
    n_steps = int(round(strain / rate / dt))
    dyn.attach(rec, interval=max(1, n_steps // 400))
    w0 = time.perf_counter()
    dyn.run(n_steps)
    r = rec.arrays()
    half = r["strain"] >= 0.5 * strain
    a0 = float(np.mean(state.arrays["radii"]))
    # stress in units of eps / <a>^3 of the moment, relative to the start: removes plain coarsening
    scaled = r["stress"][half, 5] * (r["mean_radius"][half] / a0) ** 3
    return dict(rate=rate, ripening=ripening, strain=strain, sigma=float(np.mean(r["stress"][half, 5])),
                sigma_scaled=float(np.mean(scaled)), mean_radius_end=float(r["mean_radius"][-1]), mean_radius_start=a0,
                sigma_sem=float(np.std(r["stress"][half, 5]) / np.sqrt(max(half.sum() / 20, 1))),
                pressure=float(-np.mean(r["stress"][half, :3].sum(axis=1)) / 3), n_end=len(atoms),
                wall_s=time.perf_counter() - w0, stop=dyn.stop_reason,
                curve=dict(strain=r["strain"][::4].tolist(), sigma=r["stress"][::4, 5].tolist()))  # fmt: skip


def hb(rate, sy, k, n):
    return sy + k * rate**n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=tuple(SCALES), default="small")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=str(HERE.parent / "docs" / "img"))
    p.add_argument("--results", default=str(HERE.parent / "benchmarks" / "results" / "rheology_flow.json"))
    args = p.parse_args()
    c = SCALES[args.scale]
    state, _ = relaxed_foam(c["n"], phi=c["phi"], dim=3, seed=args.seed, fmax=1e-10)
    minimize(state, fmax=1e-12)
    state.info["time"] = 0.0
    xi = c["xi"]
    out = dict(scale=args.scale, n=c["n"], phi=c["phi"], xi=xi, strain=c["strain"], runs=[])
    for rate in c["rates"]:
        out["runs"].append(steady(state, xi, rate, c["strain"], False))
        # with ripening only within the time a small foam ripens before its bubbles span the box
        ripen_strain = min(c["strain"], rate * c["t_ripen_max"])
        if ripen_strain >= 0.3 * c["strain"]:
            out["runs"].append(steady(state, xi, rate, ripen_strain, True))
        for r in out["runs"][-2:]:
            if r["rate"] == rate:
                print(
                    f"rate {rate:g} ripening={r['ripening']}: sigma_xy = {r['sigma']:.4g}, "
                    f"x (<a>/<a>_0)^3: {r['sigma_scaled']:.4g} ({r['wall_s']:.1f} s)"
                )
    off = [r for r in out["runs"] if not r["ripening"]]
    rates = np.array([r["rate"] for r in off])
    sig = np.array([r["sigma"] for r in off])
    try:
        popt, pcov = curve_fit(
            hb, rates, sig, p0=(sig.min(), sig.max(), 0.5), bounds=([0, 0, 0.05], [np.inf, np.inf, 2])
        )
        out["herschel_bulkley"] = dict(sigma_y=popt[0], K=popt[1], n=popt[2], err=np.sqrt(np.diag(pcov)).tolist())
    except (RuntimeError, ValueError) as exc:
        out["herschel_bulkley"] = dict(error=str(exc))
    print("Herschel-Bulkley:", out["herschel_bulkley"])
    # quasistatic shear (xi -> 0, no ripening) and quasistatic ripening (no shear) from the same state
    a = state.copy()
    a.calc = BubbleCalculator()
    n_aqs = int(round(c["strain"] / c["aqs_step"]))
    w0 = time.perf_counter()
    qs = QuasistaticShear(a, SteadyShear(c["aqs_step"]), dt=1.0, fmax=1e-10)
    energy, stress = [a.get_potential_energy()], [a.get_stress()[5]]

    def record():
        energy.append(a.get_potential_energy())
        stress.append(a.get_stress()[5])

    qs.attach(record, interval=1)
    qs.run(n_aqs)
    energy, stress = np.array(energy[1:]), np.array(stress[1:])
    strain = c["aqs_step"] * np.arange(len(stress))
    half = strain >= 0.5 * c["strain"]
    drops_shear = -relative_changes(energy)
    drops_shear = drops_shear[drops_shear > 0]
    out["quasistatic_shear"] = dict(step=c["aqs_step"], sigma=float(np.mean(stress[half])), wall_s=time.perf_counter() - w0,
                                    strain=strain.tolist(), stress=stress.tolist(), energy=energy.tolist())  # fmt: skip
    b = state.copy()
    b.calc = BubbleCalculator()
    qr = QuasistaticRipening(b, dt=c["qr_dt"], fmax=1e-10)
    e_qr = [b.get_potential_energy()]
    qr.attach(lambda: e_qr.append(b.get_potential_energy()), interval=1)
    qr.run(int(round(c["qr_t"] / c["qr_dt"])))
    e_qr = np.array(e_qr[1:])
    lag = max(1, int(round(1.0 / c["qr_dt"])))  # the paper's Delta t = 1
    drops_qr = -relative_changes(e_qr, lag=lag)
    drops_qr = drops_qr[drops_qr > 0]
    out["drops"] = dict(
        shear=dict(n=int(len(drops_shear)), per_strain=c["aqs_step"], mean=float(np.mean(drops_shear)) if len(drops_shear) else 0,
                   p90=float(np.quantile(drops_shear, 0.9)) if len(drops_shear) else 0,
                   max=float(drops_shear.max()) if len(drops_shear) else 0, values=drops_shear.tolist()),
        ripening=dict(n=int(len(drops_qr)), per_time=1.0, mean=float(np.mean(drops_qr)) if len(drops_qr) else 0,
                      p90=float(np.quantile(drops_qr, 0.9)) if len(drops_qr) else 0,
                      max=float(drops_qr.max()) if len(drops_qr) else 0, values=drops_qr.tolist()),
    )  # fmt: skip
    print(f"AQS sigma_y ~ {out['quasistatic_shear']['sigma']:.4g}; drops: shear {out['drops']['shear']['mean']:.3g}, "
          f"QR {out['drops']['ripening']['mean']:.3g}")  # fmt: skip
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(14, 4))
    for rip, mk in ((False, "o"), (True, "s")):
        rr = [r for r in out["runs"] if r["ripening"] == rip]
        ax1.loglog(
            [xi * r["rate"] for r in rr], [r["sigma"] for r in rr], mk + "-", label=f"ripening {'on' if rip else 'off'}"
        )
    rr = [r for r in out["runs"] if r["ripening"]]
    ax1.loglog([xi * r["rate"] for r in rr], [r["sigma_scaled"] for r in rr], "s:", mfc="none", color="C1",
               label=r"ripening on $\times (\langle a\rangle/\langle a\rangle_0)^3$")  # fmt: skip
    ax1.axhline(out["quasistatic_shear"]["sigma"], color="gray", ls=":", label="quasistatic shear")
    hbf = out["herschel_bulkley"]
    if "sigma_y" in hbf:
        g = np.logspace(np.log10(rates.min()), np.log10(rates.max()), 50)
        ax1.loglog(xi * g, hb(g, hbf["sigma_y"], hbf["K"], hbf["n"]), "k--", lw=0.8,
                   label=f"HB: $\\sigma_y$={hbf['sigma_y']:.2g}, n={hbf['n']:.2f}")  # fmt: skip
    ax1.set(
        xlabel=r"Wi = $\xi\dot\gamma/\epsilon$",
        ylabel=r"steady $\sigma_{xy}$",
        title=f"flow curve, N={c['n']}, xi={xi:g}",
    )
    ax1.legend(fontsize=7, frameon=False)
    for r in out["runs"]:
        if not r["ripening"]:
            ax2.plot(r["curve"]["strain"], r["curve"]["sigma"], lw=0.7, label=f"{r['rate']:g}")
    ax2.plot(strain, stress, "k", lw=0.7, label="quasistatic")
    ax2.set(xlabel=r"$\gamma$", ylabel=r"$\sigma_{xy}$", title="stress-strain (ripening off)")
    ax2.legend(fontsize=6, frameon=False, title="rate", title_fontsize=6)
    for name, d in (("quasistatic shear, per strain step", drops_shear), ("QR ripening, per unit time", drops_qr)):
        if len(d) > 1:
            edges = np.logspace(np.log10(d.min()), np.log10(d.max()) + 1e-9, 15)
            h, e = np.histogram(d, bins=edges, density=True)
            ax3.loglog(np.sqrt(e[1:] * e[:-1]), np.where(h > 0, h, np.nan), "o-", ms=3, label=name)
    ax3.set(xlabel=r"$-\Delta U / U$", ylabel="pdf", title="energy drops")
    ax3.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax3.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    fig.savefig(Path(args.out) / "rheology_flow.png", dpi=120)
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    Path(args.results).write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
