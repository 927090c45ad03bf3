"""Speed against accuracy for every integrator, and where the explicit ones fail.

Usage::

    python benchmarks/speed_accuracy.py --quick      # N = 250, 2 seeds, t = 10  (< 10 min on 2 cores)
    python benchmarks/speed_accuracy.py --medium     # N = 250, 2 seeds, t = 25  (~25 min; the charted run)
    python benchmarks/speed_accuracy.py              # N = 1000, 4 seeds, t = 200 (hours; see docs/benchmarks.md)

For xi in {1e-4, 1e-3, 1e-2, 1e-1} every integrator runs from the same
relaxed starting states (same radii, seeded positions; 3D, phi = 0.75).

Cost: wall time, force evaluations, neighbour rebuilds.

Accuracy, two ways, because the dynamics is chaotic:

1. short horizon: RMS configuration distance (in mean radii) to a converged
   reference, explicit Euler at a tenth of the paper's dt, at t = 0.1, 0.3,
   1, 3; next to it the distance between that reference and a copy started
   1e-9 away, the floor below which no method can be judged. The error
   reported is the one at the longest horizon where the floor is still below
   a tenth of it;
2. long run: the steady-state mean energy per bubble, the strain MSD at lag
   1, and the fraction of relative energy drops (Delta t = 1) above 1e-3,
   against Euler at the paper's dt, with standard errors over seeds.

Also: the stability map (largest stable dt of euler, heun and rk4 per xi,
measured by bisection on the divergence detector and predicted from
lambda_max), the cost of per-bubble stresses every step, and the rule table
that ``integrator="auto"`` reads (ase_foam/data/integrator_rules.json).

Output: benchmarks/results/speed_accuracy.json (one record per run),
benchmarks/results/stability_map.json, docs/img/speed_accuracy.png,
docs/img/stability_map.png.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import DOCS_IMG, RESULTS, machine, single_thread, write_json  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

XIS = (1e-4, 1e-3, 1e-2, 1e-1)
HORIZONS = (0.1, 0.3, 1.0, 3.0)
STATE_CACHE = RESULTS / "states"


def paper_dt(xi: float) -> float:
    return xi / 10 if xi <= 0.01 else 1e-3


def method_grid(xi: float, quick: bool) -> list[dict]:
    """Runs per xi: several steps for the fixed-step methods, several tolerances for bs23."""
    p = paper_dt(xi)
    runs = [dict(method="euler", dt=p, rtol=None)]
    runs += [dict(method="euler", dt=f * p, rtol=None) for f in ((2.0,) if quick else (2.0, 4.0))]
    runs += [dict(method="heun", dt=f * p, rtol=None) for f in ((2.0,) if quick else (1.0, 2.0))]
    runs += [dict(method="rk4", dt=f * p, rtol=None) for f in ((4.0,) if quick else (2.0, 4.0))]
    runs += [dict(method="bs23", dt=None, rtol=r) for r in ((1e-2, 1e-3) if quick else (1e-2, 1e-3, 1e-4))]
    ros = (10.0, 100.0) if quick else (3.0, 10.0, 30.0, 100.0)
    runs += [dict(method="ros2", dt=f * p, rtol=None) for f in ros if f * p <= 0.05]
    runs += [dict(method="ros1", dt=f * p, rtol=None) for f in ros[:1]]
    if xi <= 1e-2:  # adaptive backward Euler by minimisation; rtol is its atol
        runs += [dict(method="implicit", dt=None, rtol=r) for r in ((1e-3,) if quick else (1e-3, 3e-4, 1e-4))]
    return runs


def starting_states(n: int, seeds: list[int]):
    from ase_foam import io as fio
    from ase_foam.build import weibull_radii
    from ase_foam.protocols import relaxed_foam

    STATE_CACHE.mkdir(parents=True, exist_ok=True)
    radii = weibull_radii(n, seed=12345)
    states = []
    for s in seeds:
        path = STATE_CACHE / f"n{n}_seed{s}.traj"
        if path.exists():
            states.append(fio.read(path))
            continue
        atoms, _ = relaxed_foam(n, seed=s, radii=radii)
        fio.write(path, atoms)
        states.append(atoms)
    return states


def _record_run(state, xi, method, dt, rtol, t_end, frame_dt, perturb=0.0):
    """Run in memory; return frames (times, ids, positions, energy/N), cost."""
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics

    atoms = state.copy()
    atoms.calc = BubbleCalculator()
    if perturb:
        atoms.positions += perturb * np.random.default_rng(99).standard_normal(atoms.positions.shape)
    if method == "implicit":
        from ase_foam.quasistatic import ImplicitRipening

        dyn = ImplicitRipening(atoms, xi=xi, atol=rtol, frame_dt=frame_dt)
    else:
        kw = dict(xi=xi, integrator=method, stability="ignore")
        if dt is not None:
            kw["dt"] = dt
        if rtol is not None:
            kw.update(rtol=rtol, dt=paper_dt(xi))
        dyn = RipeningDynamics(atoms, **kw)
    times = np.round(np.arange(0.0, t_end + 1e-9, frame_dt), 10)
    frames = []
    t0 = time.perf_counter()
    status = "ok"
    for t in times:
        try:
            if t > 0:
                dyn.run_until(t)
        except Exception as exc:  # divergence is a result here, not a crash
            status = f"failed: {type(exc).__name__}"
            break
        frames.append(
            (
                dyn.get_time(),
                atoms.get_tags().copy(),
                atoms.positions.copy(),
                atoms.get_potential_energy() / len(atoms),
                atoms.arrays["radii"].mean(),
            )
        )
        if dyn.terminated:
            status = dyn.stop_reason
            break
    wall = time.perf_counter() - t0
    return {
        "frames": frames,
        "wall_s": wall,
        "force_evaluations": dyn.n_force_evaluations,
        "rebuilds": dyn.n_rebuilds,
        "rejected": dyn.n_rejected,
        "cg_iterations": dyn.n_cg_iterations,
        "status": status,
    }


def _task(args):
    state, xi, spec, t_end, frame_dt, perturb, tag = args
    out = _record_run(state, xi, spec["method"], spec["dt"], spec["rtol"], t_end, frame_dt, perturb)
    out.update(spec=spec, xi=xi, tag=tag)
    return out


def _distance(fa, fb) -> float:
    """RMS distance per common bubble in mean radii between two frames."""
    _, ida, pa, _, abar = fa
    _, idb, pb, _, _ = fb
    common, ia, ib = np.intersect1d(ida, idb, return_indices=True)
    return float(np.sqrt(np.mean(np.sum((pa[ia] - pb[ib]) ** 2, axis=1))) / abar)


def _frame_at(run, t):
    for f in run["frames"]:
        if abs(f[0] - t) < 1e-9:
            return f
    return None


def _observables(run, t_window: float) -> dict:
    frames = [f for f in run["frames"] if f[0] >= t_window - 1e-9]
    if len(frames) < 5:
        return {}
    e = np.array([f[3] for f in frames])
    times = np.array([f[0] for f in frames])
    dt = times[1] - times[0]
    ids_all = frames[0][1]
    for f in frames:
        ids_all = np.intersect1d(ids_all, f[1])
    pos = np.stack([f[2][np.searchsorted(f[1], ids_all)] for f in frames])
    lag = max(int(round(1.0 / dt)), 1)
    msd1 = float(np.mean(np.sum((pos[lag:] - pos[:-lag]) ** 2, axis=-1))) if len(pos) > lag else np.nan
    k = max(int(round(1.0 / dt)), 1)
    rel = (e[k:] - e[:-k]) / e[:-k]
    drops = -rel[rel < 0]
    return {
        "mean_energy": float(e.mean()),
        "msd": msd1,
        "drop_fraction": float(np.mean(drops > 1e-3)) if len(rel) else np.nan,
    }


def speed_accuracy(
    n: int,
    seeds: list[int],
    t_end: float,
    t_window: float,
    frame_dt: float,
    quick: bool,
    pool,
    xis=XIS,
    methods: tuple[str, ...] | None = None,
) -> list[dict]:
    states = starting_states(n, seeds)
    records = []
    for xi in xis:
        grid = method_grid(xi, quick)
        if methods is not None:  # the paper's Euler (grid[0]) is always kept: it is the long-run reference
            grid = [grid[0]] + [g for g in grid[1:] if g["method"] in methods]
        p = paper_dt(xi)
        short_t = min(HORIZONS[-1], t_end)
        tasks = [
            (states[0], xi, dict(method="euler", dt=p / 10, rtol=None), short_t, 0.1, 0.0, "short_ref"),
            (states[0], xi, dict(method="euler", dt=p / 10, rtol=None), short_t, 0.1, 1e-9, "short_floor"),
        ]
        for spec in grid:
            tasks.append((states[0], xi, spec, short_t, 0.1, 0.0, "short"))
            for k, st in enumerate(states):
                tasks.append((st, xi, spec, t_end, frame_dt, 0.0, f"long{k}"))
        t0 = time.time()
        results = pool.map(_task, tasks, chunksize=1)
        print(f"xi={xi:g}: {len(tasks)} runs in {time.time() - t0:.0f} s", flush=True)
        ref = next(r for r in results if r["tag"] == "short_ref")
        floor = next(r for r in results if r["tag"] == "short_floor")
        ref_long = [r for r in results if r["tag"].startswith("long") and r["spec"] == grid[0]]
        ref_obs = [_observables(r, t_window) for r in ref_long]
        for spec in grid:
            short = next(r for r in results if r["tag"] == "short" and r["spec"] == spec)
            errs_h, floors_h = [], []
            for h in HORIZONS:
                fr, fm, ff = _frame_at(ref, h), _frame_at(short, h), _frame_at(floor, h)
                errs_h.append(_distance(fm, fr) if fr and fm else None)
                floors_h.append(_distance(ff, fr) if fr and ff else None)
            usable = [
                e for e, f in zip(errs_h, floors_h, strict=True) if e is not None and f is not None and f < 0.1 * e
            ]
            long_runs = [r for r in results if r["tag"].startswith("long") and r["spec"] == spec]
            obs = [_observables(r, t_window) for r in long_runs]
            errors = {"short_horizon": usable[-1] if usable else None}
            zscores = {}
            for key in ("mean_energy", "msd", "drop_fraction"):
                a = np.array([o.get(key, np.nan) for o in obs])
                b = np.array([o.get(key, np.nan) for o in ref_obs])
                if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and abs(b.mean()) > 0:
                    errors[key] = float(abs(a.mean() - b.mean()) / abs(b.mean()))
                    sem = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)) if len(a) > 1 else np.nan
                    zscores[key] = float(abs(a.mean() - b.mean()) / sem) if sem > 0 else None
                else:
                    errors[key] = None
            records.append(
                {
                    "method": spec["method"],
                    "xi": xi,
                    "dt": spec["dt"],
                    "rtol": spec["rtol"],
                    "n": n,
                    "reference": False,
                    "paper_choice": spec == grid[0],
                    "force_evaluations": int(np.mean([r["force_evaluations"] for r in long_runs])),
                    "force_evaluations_per_time": float(np.mean([r["force_evaluations"] for r in long_runs])) / t_end,
                    "wall_s": float(np.mean([r["wall_s"] for r in long_runs])),
                    "wall_per_time": float(np.mean([r["wall_s"] for r in long_runs])) / t_end,
                    "rebuilds": int(np.mean([r["rebuilds"] for r in long_runs])),
                    "cg_iterations": int(np.mean([r["cg_iterations"] for r in long_runs])),
                    "status": sorted({r["status"] for r in long_runs}),
                    "errors": errors,
                    "zscores": zscores,
                    "short_horizon_profile": {"t": list(HORIZONS), "error": errs_h, "floor": floors_h},
                    "observables": obs,
                }
            )
        records.append(
            {
                "method": "euler",
                "xi": xi,
                "dt": p / 10,
                "rtol": None,
                "n": n,
                "reference": True,
                "paper_choice": False,
                "force_evaluations": int(ref["force_evaluations"]),
                "wall_s": ref["wall_s"],
                "rebuilds": int(ref["rebuilds"]),
                "errors": {"short_horizon": 0.0, "mean_energy": None, "msd": None},
                "note": f"short-horizon reference to t = {short_t}; long-run reference is euler at the paper's dt",
            }
        )
    return records


def stability_map(n: int, seed: int, pool) -> list[dict]:
    """Largest stable dt / (c xi / lambda_max) for the explicit methods, by bisection."""
    states = starting_states(n, [seed])
    tasks = [(states[0], xi, m) for xi in XIS for m in ("euler", "heun", "rk4")]
    return pool.map(_bisect_task, tasks, chunksize=1)


def _bisect_task(args):
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import DynamicsDivergedError, RipeningDynamics
    from ase_foam.stability import REAL_STABILITY_EXTENT

    state, xi, method = args
    probe = state.copy()
    probe.calc = BubbleCalculator()
    probe.rattle(1e-6, seed=1)
    lam = RipeningDynamics(probe, xi=xi, ripening=False, stability="ignore").lambda_max()
    predicted = REAL_STABILITY_EXTENT[method] * xi / lam

    def stable(factor: float) -> bool:
        a = state.copy()
        a.calc = BubbleCalculator()
        a.rattle(1e-6, seed=1)
        dyn = RipeningDynamics(a, xi=xi, dt=factor * predicted, integrator=method, ripening=False, stability="ignore")
        try:
            dyn.run(3000)
        except DynamicsDivergedError:
            return False
        return True

    lo, hi = 0.5, 2.0
    if not stable(lo):
        return {"xi": xi, "method": method, "lambda_max": lam, "predicted_dt": predicted, "measured_dt": None}
    while hi - lo > 0.01:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return {
        "xi": xi,
        "method": method,
        "lambda_max": lam,
        "predicted_dt": predicted,
        "measured_dt": lo * predicted,
        "ratio": lo,
    }


def stresses_cost(n: int, pool) -> dict:
    return pool.apply(_stresses_task, (n,))


def _stresses_task(n):
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics

    state = starting_states(n, [0])[0]
    out = {}
    for every in (None, 1):
        a = state.copy()
        a.calc = BubbleCalculator()
        dyn = RipeningDynamics(a, xi=1e-3, properties=("energy", "stresses"))
        if every:
            dyn.attach(dyn._frame_results, interval=every)
        dyn.run(10)
        t0 = time.perf_counter()
        dyn.run(2000)
        out["with" if every else "without"] = 1e9 * (time.perf_counter() - t0) / (2000 * n)
    return {
        "n": n,
        "ns_per_bubble_step_without_stresses": out["without"],
        "ns_per_bubble_step_with_stresses": out["with"],
    }


def rules(records: list[dict]) -> list[dict]:
    """The measured table ``integrator="auto"`` chooses from: cost and errors per (xi, method, dt/rtol)."""
    out = []
    for r in records:
        if r.get("reference"):
            continue
        err = [v for k, v in r["errors"].items() if v is not None and k in ("short_horizon", "mean_energy", "msd")]
        ok = all(s in ("ok", None) for s in r["status"])
        out.append(
            {
                "xi": r["xi"],
                "method": r["method"],
                "dt_over_paper": (r["dt"] / paper_dt(r["xi"])) if r["dt"] else None,
                "rtol": r["rtol"],
                "evals_per_time": r["force_evaluations_per_time"],
                "wall_per_time": r["wall_per_time"],
                "short_horizon": r["errors"]["short_horizon"],
                "statistics_error": max(err) if err else None,
                "within_error_bars": all((z or 0) < 2 for z in r["zscores"].values()),
                "stable": ok,
            }
        )
    return out


def charts(records: list[dict], smap: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator, NullFormatter

    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    colors = {"euler": "C0", "heun": "C1", "rk4": "C2", "bs23": "C3", "ros1": "C5", "ros2": "C4", "implicit": "C6"}
    for col, xi in enumerate(XIS):
        paper = next((r for r in records if r["xi"] == xi and r.get("paper_choice")), None)
        for row, key in enumerate(("short_horizon", "mean_energy")):
            ax = axes[row, col]
            for method, color in colors.items():
                sel = [
                    r
                    for r in records
                    if r["xi"] == xi
                    and r["method"] == method
                    and not r.get("reference")
                    and r["errors"].get(key) is not None
                    and not (row == 1 and r.get("paper_choice"))
                ]
                if not sel:
                    continue
                sel.sort(key=lambda r: r["wall_per_time"])
                x = [r["wall_per_time"] for r in sel]
                y = [max(r["errors"][key], 1e-16) for r in sel]
                ax.loglog(x, y, "-", color=color, label=method, lw=1)
                for r, xx, yy in zip(sel, x, y, strict=True):
                    failed = any(s.startswith("failed") for s in r["status"])
                    ax.plot(xx, yy, "x" if failed else "o", color=color, ms=6 if failed else 4)
            if paper is not None:
                if row == 0 and paper["errors"].get("short_horizon") is not None:
                    ax.plot(
                        paper["wall_per_time"],
                        paper["errors"]["short_horizon"],
                        "*",
                        ms=15,
                        color="k",
                        zorder=5,
                        label="paper: euler, dt = xi/10",
                    )
                else:  # the paper's run is the long-run reference: mark its cost
                    ax.axvline(
                        paper["wall_per_time"], color="k", ls=":", lw=1, label="paper's cost" if col == 0 else None
                    )
            ax.set_title(f"xi = {xi:g}" if row == 0 else "", fontsize=10)
            if col == 0:
                ax.set_ylabel("short-horizon error (mean radii)" if row == 0 else "rel. error of mean U/N vs paper")
            if row == 1:
                ax.set_xlabel("wall s per unit simulated time (x: run failed)")
            ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0), numticks=12))
            ax.xaxis.set_major_formatter(LogFormatterSciNotation(labelOnlyBase=False))
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="major", alpha=0.25)
    handles, labels = [], []
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="upper center", ncol=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    DOCS_IMG.mkdir(parents=True, exist_ok=True)
    fig.savefig(DOCS_IMG / "speed_accuracy.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for method, color in (("euler", "C0"), ("heun", "C1"), ("rk4", "C2")):
        sel = sorted((r for r in smap if r["method"] == method), key=lambda r: r["xi"])
        ax.loglog(
            [r["xi"] for r in sel],
            [r["predicted_dt"] for r in sel],
            "--",
            color=color,
            label=f"{method}: c xi / lambda_max",
        )
        meas = [r for r in sel if r["measured_dt"]]
        ax.loglog(
            [r["xi"] for r in meas], [r["measured_dt"] for r in meas], "o", color=color, label=f"{method}: measured"
        )
    ax.loglog(XIS, [paper_dt(x) for x in XIS], "k*-", label="paper's dt")
    ax.set(xlabel="xi", ylabel="largest stable dt")
    ax.legend(fontsize=7, frameon=False)
    ax.grid(True, which="both", alpha=0.2)
    fig.tight_layout()
    fig.savefig(DOCS_IMG / "stability_map.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the < 10 minute check (N = 250, t = 10)")
    parser.add_argument("--medium", action="store_true", help="N = 250, 2 seeds, t = 25 (~25 minutes); the charted run")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--chart-only", action="store_true", help="redraw the charts from the saved results")
    parser.add_argument("--xis", type=float, nargs="+", default=None, help="only these xi (merged into the results)")
    parser.add_argument("--methods", nargs="+", default=None, help="only these methods (merged into the results)")
    args = parser.parse_args()
    if args.chart_only:
        charts(
            json.loads((RESULTS / "speed_accuracy.json").read_text()),
            json.loads((RESULTS / "stability_map.json").read_text())["map"],
        )
        return
    global HORIZONS
    if args.quick:
        n, seeds, t_end, t_window, frame_dt = 250, [0, 1], 10.0, 3.0, 0.5
        HORIZONS = (0.1, 0.3, 1.0)
    elif args.medium:
        n, seeds, t_end, t_window, frame_dt = 250, [0, 1], 25.0, 5.0, 0.5
    else:
        n, seeds, t_end, t_window, frame_dt = 1000, [0, 1, 2, 3], 200.0, 50.0, 0.5
    t0 = time.time()
    mode = "--quick" if args.quick else "--medium" if args.medium else ""
    command = f"python benchmarks/speed_accuracy.py {mode}".strip()
    suffix = "_quick" if args.quick else ""  # the quick check never overwrites the charted results
    if args.xis or args.methods:  # a partial rerun: replace those records, keep the rest and the stability map
        xis = tuple(args.xis or XIS)
        with Pool(args.processes) as pool:
            new = speed_accuracy(n, seeds, t_end, t_window, frame_dt, args.quick, pool, xis, args.methods)
        path = RESULTS / f"speed_accuracy{suffix}.json"
        old = json.loads(path.read_text()) if path.exists() else []
        done = {(r["xi"], r["method"], r["dt"], r["rtol"], r.get("reference", False)) for r in new}
        records = [r for r in old if (r["xi"], r["method"], r["dt"], r["rtol"], r.get("reference", False)) not in done]
        records += new
        write_json(f"speed_accuracy{suffix}.json", records)
        if not args.quick:
            smap = json.loads((RESULTS / "stability_map.json").read_text())["map"]
            table = rules(records)
            data = Path(__file__).parent.parent / "ase_foam" / "data"
            (data / "integrator_rules.json").write_text(
                json.dumps({"command": command, "n": n, "rules": table}, indent=1)
            )
            charts(records, smap)
        print(f"done in {time.time() - t0:.0f} s")
        return
    with Pool(args.processes) as pool:
        starting_states(n, seeds)
        smap = stability_map(n, seeds[0], pool)
        print("stability map done", flush=True)
        records = speed_accuracy(n, seeds, t_end, t_window, frame_dt, args.quick, pool)
        cost = stresses_cost(n, pool)
    write_json(f"speed_accuracy{suffix}.json", records)
    write_json(
        f"stability_map{suffix}.json",
        {"command": command, "machine": machine(), "map": smap, "stresses_cost": cost, "wall_s": time.time() - t0},
    )
    if not args.quick:
        table = rules(records)
        data = Path(__file__).parent.parent / "ase_foam" / "data"
        data.mkdir(exist_ok=True)
        (data / "integrator_rules.json").write_text(json.dumps({"command": command, "n": n, "rules": table}, indent=1))
        charts(records, smap)
    print(f"done in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
