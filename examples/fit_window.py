"""Where the MSD exponents are read: local log-slopes of the strain and stress MSDs against the lag time.

python examples/fit_window.py --group "xi = 1e-4" run0.traj run1.traj run2.traj run3.traj \\
    --group QR qr0.traj qr1.traj --t-min 180 --out docs/img/paper/fit_window

Each group's runs are averaged as the paper does (one MSD per run over the
window t >= t_min, then the mean over runs). The slope of log MSD against
log tau is fitted over sliding half-decade windows [tau, 10^0.5 tau], and
the SI's own fit is marked: the strain MSD over [tau_max / 10, tau_max] and
the stress MSD over [tau_max / 10, tau_max / sqrt(10)], tau_max from its
statistics rule (3 x the non-overlapping lag intervals >= 100). A power
law has a flat local slope; a crossover shows where a fit window sits on
it. Writes OUT.png and OUT.json (the slopes, per group and per run).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ase_foam.analysis import FoamTrajectory, StrainMSD, StressMSD  # noqa: E402
from ase_foam.analysis.rheology import fit_power_law  # noqa: E402

PAPER = {"StrainMSD": (1.36, 0.04), "StressMSD": (0.88, 0.08)}  # exponent and the SI's stated uncertainty
WINDOW_DECADES = 0.5
STARTS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 20.0, 30.0, 40.0, 50.0)
TAU_MAX = (25.0, 50.0, 100.0, 150.0, 200.0, 300.0)  # the SI's windows placed at these tau_max instead


def local_slopes(lag: np.ndarray, msd: np.ndarray) -> list[tuple[float, float, float]]:
    """(tau_lo, tau_hi, slope) of log msd on log lag over [tau_lo, 10^0.5 tau_lo], for each start in STARTS."""
    rows = []
    for lo in STARTS:
        hi = lo * 10**WINDOW_DECADES
        slope = fit_over(lag, msd, lo, hi) if hi <= np.max(lag) else None
        if slope is not None:
            rows.append((lo, hi, slope))
    return rows


def fit_over(lag: np.ndarray, msd: np.ndarray, lo: float, hi: float) -> float | None:
    """The slope of log msd on log lag over [lo, hi] (None with fewer than 3 lags there)."""
    try:
        fit = fit_power_law(lag, msd, xmin=lo, xmax=hi)
    except ValueError:  # fewer than two lags
        return None
    return fit.exponent if fit.n_points >= 3 else None


def analyse(trajectories: list[FoamTrajectory], t_min: float) -> dict:
    """The SI fit and the local slopes of both MSDs, for the runs together and for each run."""
    out = {}
    for cls in (StrainMSD, StressMSD):
        m = cls(trajectories, t_min=t_min).run()
        try:
            fit = m.fit()
            si_fit = {"exponent": fit.exponent, "tau": list(fit.xrange), "r2": fit.r2}
        except ValueError as exc:  # a run too short for the SI's window: the local slopes still say something
            si_fit = {"error": str(exc)}
        per_run = []
        for t in trajectories:
            one = cls(t, t_min=t_min).run()
            per_run.append(local_slopes(np.asarray(one.results.uncut_lagtimes), np.asarray(one.results.uncut_msd)))
        lag, msd = np.asarray(m.results.uncut_lagtimes), np.asarray(m.results.uncut_msd)
        top = 1.0 if cls is StrainMSD else 10**-0.5  # the strain's last decade, the stress's half decade below it
        out[cls.__name__] = {
            "si_fit": si_fit,
            "si_windows_at": {tm: fit_over(lag, msd, tm / 10, tm * top) for tm in TAU_MAX if tm * top <= lag.max()},
            "tau_max": float(m.results.tau_max),
            "local": local_slopes(np.asarray(m.results.uncut_lagtimes), np.asarray(m.results.uncut_msd)),
            "local_runs": per_run,
        }
    return out


def draw(results: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True)
    colors = plt.cm.viridis(np.linspace(0.0, 0.75, max(len(results), 1)))
    for ax, name, title in zip(axes, ("StrainMSD", "StressMSD"), ("strain MSD", "stress MSD"), strict=True):
        value, err = PAPER[name]
        ax.axhspan(value - err, value + err, color="0.85", zorder=0)
        ax.axhline(value, color="0.4", lw=1, zorder=1)
        for (label, r), color in zip(results.items(), colors, strict=True):
            d = r[name]
            centre = [np.sqrt(lo * hi) for lo, hi, _ in d["local"]]
            ax.plot(centre, [s for *_, s in d["local"]], "o-", color=color, label=f"{label}, runs averaged")
            for rows in d["local_runs"]:
                ax.plot([np.sqrt(lo * hi) for lo, hi, _ in rows], [s for *_, s in rows], "-", color=color, lw=0.6,
                        alpha=0.5)  # fmt: skip
            ax.axvline(d["tau_max"], ls=":", color=color, lw=1, label=f"{label}, tau_max of the SI's statistics rule")
            if "tau" not in d["si_fit"]:
                continue
            lo, hi = d["si_fit"]["tau"]
            ax.errorbar(np.sqrt(lo * hi), d["si_fit"]["exponent"], xerr=[[np.sqrt(lo * hi) - lo], [hi - np.sqrt(lo * hi)]],
                        fmt="s", color=color, mfc="white", capsize=3, label=f"{label}, the SI's fit window")  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel(r"lag time $\tau$ (centre of a half-decade window)")
        ax.set_ylabel("local log-slope")
        ax.set_title(f"{title} (the paper: {value} +- {err}, grey)")
    axes[1].legend(fontsize=7, frameon=False, loc="lower left")  # the stress panel's empty corner
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--group", nargs="+", action="append", required=True, metavar=("LABEL", "TRAJ"),
                   help="a label and the trajectories of its runs")  # fmt: skip
    p.add_argument("--t-min", type=float, default=180.0, help="the analysis window's start (the paper's t > 180)")
    p.add_argument("--out", default="fit_window", help="OUT.png and OUT.json are written")
    args = p.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    results = {}
    for label, *paths in args.group:
        results[label] = analyse([FoamTrajectory.load(x) for x in paths], args.t_min)
        results[label]["runs"] = [Path(x).name for x in paths]
        for name in ("StrainMSD", "StressMSD"):
            d = results[label][name]
            f = d["si_fit"]
            if "error" in f:
                print(f"{label} {name}: no SI fit ({f['error']})")
            else:
                print(f"{label} {name}: SI fit {f['exponent']:.3f} over tau {f['tau'][0]:.3g}-{f['tau'][1]:.3g}")
            print("   the SI's window at tau_max = " + ", ".join(f"{k:g}: {v:.3f}" for k, v in d["si_windows_at"].items()
                                                               if v is not None))  # fmt: skip
            for lo, hi, s in d["local"]:
                spread = np.std([dict(((a, b), c) for a, b, c in run).get((lo, hi), np.nan) for run in d["local_runs"]])
                print(f"   tau {lo:5.1f}-{hi:6.1f}: {s:.3f} (runs' s.d. {spread:.3f})")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    draw(results, out.with_suffix(".png"))
    out.with_suffix(".json").write_text(json.dumps({"t_min": args.t_min, "groups": results}, indent=1))
    print(f"wrote {out.with_suffix('.png')} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
