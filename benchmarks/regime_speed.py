"""Quasistatic and small-xi ripening: the new methods against the paper's, in speed and in statistics.

Usage::

    python benchmarks/regime_speed.py timing    # side-by-side cost (~15 min on one core)
    python benchmarks/regime_speed.py runs      # the ensembles (resumable; hours of CPU at full size)
    python benchmarks/regime_speed.py stats     # statistics of whatever runs exist
    python benchmarks/regime_speed.py dtconv    # QR observables and exponents against its step dt
    python benchmarks/regime_speed.py rules     # N = 1000 records for integrator="auto" (ase_foam/data)
    python benchmarks/regime_speed.py all       # all three
    options: --n 1000 --seeds 1 2 3 4 --t-qr 100 --t-xi 200 --runs benchmarks/_runs --quick

Protocols (N = 1000, 3D, phi = 0.75, Weibull radii, the same radii for every
seed, FIRE-relaxed starts that differ by seeded random positions):

* QR, the paper's: ripening step dt = 0.1, FIRE 2.0 to max|F| < 1e-10 (``minimizer="fire"``);
* QR, new: the same FIRE to 1e-5, then CG to 1e-10 (``minimizer="fire+cg"``);
* xi = 1e-3 and 1e-4, the paper's: explicit Euler at dt = xi / 10;
* xi = 1e-3 and 1e-4, new: :class:`~ase_foam.quasistatic.ImplicitRipening`
  (adaptive backward Euler, each step a CG minimisation), atol = 3e-4 (its default; also 1e-3).

``timing`` runs each pair from the same state, alternating one time unit of
each, and reports simulated time per wall-clock hour (and its ratio); for
xi it also reports the short-horizon error of both against a converged
reference (Euler at dt = xi / 40), RMS in mean radii at t = 0.3 and 1.
``runs`` makes the ensembles: seeds x t_end per protocol, frames every 0.1,
resumable (re-running continues each run from its last frame).
``stats`` compares, per pair, over the seeds: mean U/N, <z>, rattler
fraction, removal rate, strain and stress MSDs at lags 0.1, 1 and 10, the
energy-drop distribution (two-sample Kolmogorov-Smirnov on the pooled
relative drops, Delta t = 1) and the drop tail fraction; "agree" means the
difference is within twice the combined seed-to-seed standard error.

Output: benchmarks/results/regime_speed.json (parts merged).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, single_thread  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

OUT = RESULTS / "regime_speed.json"
RUNS = Path(__file__).parent / "_runs"
RADII_SEED = 0
ATOL = 3e-4  # ImplicitRipening's default; '@1e-3' in a protocol name overrides it
LAGS = (0.1, 1.0, 10.0)


# ------------------------------------------------------------------ states
def start_state(n: int, seed: int):
    """The relaxed starting foam of one seed (cached under the runs folder)."""
    from ase_foam import io as fio
    from ase_foam.build import random_foam, weibull_radii
    from ase_foam.protocols import relax

    path = RUNS / f"start_n{n}_s{seed}.traj"
    if path.exists():
        return fio.read(path)
    atoms = random_foam(n, phi=0.75, dim=3, seed=seed, radii=weibull_radii(n, seed=RADII_SEED))
    relax(atoms)
    atoms.info["time"] = 0.0
    RUNS.mkdir(parents=True, exist_ok=True)
    fio.write(path, atoms)
    return atoms


def make(protocol: str, atoms, trajectory=None):
    """The dynamics object of a protocol name: qr-fire, qr-fire+cg, euler-<xi>, implicit-<xi>, bdf2-<xi>."""
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.quasistatic import ImplicitRipening, QuasistaticRipening

    atoms.calc = BubbleCalculator()
    kind, _, arg = protocol.partition("-")
    if kind == "qr":
        dt = 0.1
        if "@" in arg:
            arg, dt = arg.split("@")[0], float(arg.split("@")[1])
        return QuasistaticRipening(atoms, dt=dt, minimizer=arg, trajectory=trajectory)
    arg, _, atol = arg.partition("@")  # implicit-<xi>@<atol>[r<solve_rtol>]
    atol, _, solve_rtol = atol.partition("r")
    xi, atol = float(arg), float(atol) if atol else None
    solve = {"solve_rtol": float(solve_rtol)} if solve_rtol else {}
    if kind == "euler":
        return RipeningDynamics(atoms, xi=xi, integrator="euler", frame_dt=0.1, trajectory=trajectory)
    if kind in ("implicit", "bdf2"):
        order = 2 if kind == "bdf2" else 1
        return ImplicitRipening(
            atoms, xi=xi, atol=atol or ATOL, frame_dt=0.1, trajectory=trajectory, order=order, **solve
        )
    if kind == "ref":
        return RipeningDynamics(atoms, xi=xi, integrator="euler", dt=xi / 40, frame_dt=0.1, stability="ignore")
    raise ValueError(protocol)


def work_of(dyn) -> dict:
    out = {}
    for key in ("fire_steps_total", "cg_steps_total", "n_substeps", "n_rejected", "n_cg_iterations"):
        if hasattr(dyn, key):
            out[key] = int(getattr(dyn, key))
    if hasattr(dyn, "n_force_evaluations"):
        out["force_evaluations"] = int(dyn.n_force_evaluations)
    return out


# ------------------------------------------------------------------ timing
def late_state(protocol: str, n: int, t_start: float):
    """The state at t_start of seed 1's run of ``protocol`` (the paper's method), to time the analysed regime."""
    from ase_foam import io as fio

    path = RUNS / f"{protocol}_n{n}_s1.traj"
    if not path.exists():
        raise SystemExit(
            f"--t-start needs {path}: make it with `regime_speed.py runs --protocols {protocol} --seeds 1`"
        )
    frames = fio.read(path, ":")
    times = np.array([f.info["time"] for f in frames])
    k = int(np.argmin(np.abs(times - t_start)))
    if abs(times[k] - t_start) > 0.05:
        raise SystemExit(f"{path} has no frame near t = {t_start:g} (it ends at {times[-1]:g})")
    atoms = frames[k]
    atoms.info = {"time": float(times[k])}
    return atoms


def timing(n: int, t_end: float, only: list[str] | None = None, t_start: float = 0.0) -> dict:
    """Side by side from one state, alternating one time unit of each protocol.

    QR and xi = 1e-3 run for ``t_end``, xi = 1e-4 (whose Euler is 10x dearer)
    for a quarter of it. From t = 0 (the relaxed start) unless ``t_start``:
    then from the state of seed 1's run of the paper's method at that time,
    where the foam has coarsened into the regime the paper analyses.
    """
    out = {}
    pairs = {"qr": ("qr-fire", ["qr-fire+cg"], t_end)}
    pairs["xi=0.001"] = ("euler-0.001", ["implicit-0.001", "bdf2-0.001@5e-4", "bdf2-0.001"], t_end)
    pairs["xi=0.0001"] = ("euler-0.0001", ["implicit-0.0001", "bdf2-0.0001"], max(t_end / 4, 1.0))
    for name, (old, news, span) in pairs.items():
        if only and name not in only:
            continue
        runs = {}
        for p in (old, *news):
            atoms = late_state(old, n, t_start) if t_start > 0 else start_state(n, 1)
            t0 = time.perf_counter()
            dyn = make(p, atoms)
            runs[p] = {"dyn": dyn, "atoms": atoms, "wall": 0.0, "setup": time.perf_counter() - t0}
        t = t0_sim = runs[old]["dyn"].get_time()
        while t < t0_sim + span - 1e-9:
            t = min(t + 1.0, t0_sim + span)
            for p in runs:
                r = runs[p]
                t0 = time.perf_counter()
                r["dyn"].run_until(t)
                r["wall"] += time.perf_counter() - t0
            print(f"  {name}: t = {t:g}  " + "  ".join(f"{p} {runs[p]['wall']:.1f} s" for p in runs), flush=True)
        rec = {"t_start": float(t0_sim)}
        for p, r in runs.items():
            span_done = float(r["dyn"].get_time()) - t0_sim
            rec[p] = {
                "t": float(r["dyn"].get_time()),
                "wall_s": r["wall"],
                "time_per_hour": 3600.0 * span_done / r["wall"],
                "n_end": len(r["atoms"]),
                **work_of(r["dyn"]),
            }
        rec["speedups"] = {p: rec[p]["time_per_hour"] / rec[old]["time_per_hour"] for p in news}
        rec["new"] = news[-1]  # the default method of the regime (last listed)
        rec["speedup"] = rec["speedups"][rec["new"]]
        if name.startswith("xi") and t_start == 0:
            rec["short_horizon"] = short_horizon(n, old, news)
        out[name] = rec
        print(f"{name}: " + ", ".join(f"{p} / {old} = {v:.1f}x" for p, v in rec["speedups"].items()), flush=True)
    return out


def _distance(a, b) -> float:
    common, ia, ib = np.intersect1d(a.get_tags(), b.get_tags(), return_indices=True)
    d = a.positions[ia] - b.positions[ib]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))) / b.arrays["radii"].mean())


def short_horizon(n: int, old: str, news: list[str], horizons=(0.3, 1.0)) -> dict:
    """RMS distance (mean radii) of each method to Euler at dt = xi/40, and the chaos floor."""
    xi = float(old.split("-", 1)[1])
    runs = {}
    for p in (old, *news, f"ref-{xi:g}", "floor"):
        atoms = start_state(n, 1)
        if p == "floor":
            atoms.positions += 1e-9 * np.random.default_rng(9).standard_normal(atoms.positions.shape)
        runs[p] = (make(f"ref-{xi:g}" if p == "floor" else p, atoms), atoms)
    out = {"t": list(horizons)}
    for key in (old, *news, "floor"):
        out[key] = []
    for h in horizons:
        snaps = {}
        for p, (dyn, atoms) in runs.items():
            dyn.run_until(h)
            snaps[p] = atoms.copy()
        ref = snaps[f"ref-{xi:g}"]
        for key in (old, *news, "floor"):
            out[key].append(_distance(snaps[key], ref))
    return out


# -------------------------------------------------------------------- runs
def run_one(protocol: str, n: int, seed: int, t_end: float) -> dict:
    """Make or continue one ensemble member; returns its wall time and state."""
    from ase_foam import io as fio
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.quasistatic import ImplicitRipening, QuasistaticRipening

    path = RUNS / f"{protocol}_n{n}_s{seed}.traj"
    side = path.with_suffix(".wall.json")
    book = json.loads(side.read_text()) if side.exists() else {"wall_s": 0.0}
    if path.exists() and fio.count_frames(path) > 0:
        kind = protocol.split("-")[0]
        cls = {
            "qr": QuasistaticRipening,
            "euler": RipeningDynamics,
            "implicit": ImplicitRipening,
            "bdf2": ImplicitRipening,
        }[kind]
        dyn = cls.resume(path)
    else:
        dyn = make(protocol, start_state(n, seed), trajectory=path)
    t = dyn.get_time()
    while t < t_end - 1e-9 and not dyn.terminated:
        t = min(np.floor(t + 1.0 + 1e-9), t_end)
        t0 = time.perf_counter()
        dyn.run_until(t)
        book["wall_s"] += time.perf_counter() - t0
        book["t"] = float(dyn.get_time())
        book.update(work_of(dyn))
        side.write_text(json.dumps(book))
    book["stop"] = dyn.stop_reason
    side.write_text(json.dumps(book))
    dyn.close()
    return book


# ------------------------------------------------------------------- stats
def _mean_sem(values) -> tuple[float, float]:
    v = np.asarray(values, dtype=float)
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def _frames(path: Path, t_min: float, t_max: float, every: int = 1):
    from ase_foam import io as fio

    for k, atoms in enumerate(fio.iread(path)):
        t = atoms.info.get("time", 0.0)
        if t_min - 1e-9 <= t <= t_max + 1e-9 and k % every == 0:
            yield atoms


def observables(paths: list[Path], t_min: float, t_max: float, lags=LAGS) -> dict:
    """Per-run observables over t in [t_min, t_max] (lists over runs)."""
    from ase_foam import BubbleCalculator
    from ase_foam.analysis import Coordination, EnergyDrops, FoamTrajectory, StrainMSD, StressMSD

    runs = [FoamTrajectory.load(p).window(t_min, t_max) for p in paths]
    obs = {"U/N": [], "<z>": [], "rattler_fraction": [], "removal_rate": []}
    for r in runs:
        obs["U/N"].append(float(np.mean(r.energy / r.n_bubbles)))
        obs["removal_rate"].append(float((r.n_bubbles[0] - r.n_bubbles[-1]) / (r.times[-1] - r.times[0])))
    coord = Coordination(runs).run().results
    obs["<z>"] = [float(np.mean(z)) for z in coord.mean_z]
    obs["rattler_fraction"] = [float(np.mean(f)) for f in coord.rattler_fraction]
    for name, cls in (("strain", StrainMSD), ("stress", StressMSD)):
        res = cls(runs, t_min=None).run().results
        for lag in lags:
            k = int(np.argmin(np.abs(res.lagtimes - lag)))
            if abs(res.lagtimes[k] - lag) < 1e-6:
                obs[f"{name}_msd({lag:g})"] = [float(m[k]) for m in res.msd_runs]
    # Contacts whose force is below the minimiser's resolution (10 fmax) are not resolved by a minimum
    # at fmax = 1e-10: FIRE stops with many such marginal overlaps, CG with almost none (measured).
    obs["<z> resolved"], obs["rattler_fraction resolved"] = [], []
    for p in paths:
        z_frames, ratt = [], []
        for atoms in _frames(p, t_min, t_max, every=10):
            atoms.calc = BubbleCalculator()
            z = atoms.calc.get_coordination(atoms, min_force=1e-9)
            z_frames.append(z.mean())
            ratt.append(np.mean(z < 4))
        obs["<z> resolved"].append(float(np.mean(z_frames)))
        obs["rattler_fraction resolved"].append(float(np.mean(ratt)))
    drops = [EnergyDrops([r], delta_t=1.0).run().results for r in runs]
    obs["drop_tail_fraction"] = [float(d.tail_fraction) for d in drops]
    # for the distribution test, non-overlapping intervals only: the sliding windows of EnergyDrops are
    # strongly correlated, and a KS test on them overstates the evidence by the overlap factor
    independent = []
    for r in runs:
        u = r.energy[:: max(int(round(1.0 / r.frame_dt)), 1)]
        rel = np.diff(u) / u[:-1]
        independent.append(-rel[rel < 0])
    obs["_drops"] = np.concatenate(independent)
    obs["_drops_runs"] = independent
    return obs


def seed_permutation_ks(old_runs: list[np.ndarray], new_runs: list[np.ndarray]) -> tuple[float, float]:
    """KS distance of the pooled drops of two ensembles and its p-value under relabelling whole seeds.

    Drops within one run are correlated and runs differ from each other, so
    the pooled two-sample KS p-value overstates the evidence (measured: two
    ensembles of the same method at two solve tolerances give p = 0.03). Here
    the null distribution is that of the same statistic over every split of
    the 2k runs into two groups of k (35 splits for 4 + 4 seeds).
    """
    from itertools import combinations

    from scipy.stats import ks_2samp

    runs = list(old_runs) + list(new_runs)
    k = len(old_runs)

    def d(group):
        a = np.concatenate([runs[i] for i in group])
        b = np.concatenate([runs[i] for i in range(len(runs)) if i not in group])
        return float(ks_2samp(a, b).statistic)

    observed = d(tuple(range(k)))
    splits = [g for g in combinations(range(len(runs)), k) if 0 in g]  # each split once
    null = np.array([d(g) for g in splits])
    return observed, float(np.mean(null >= observed - 1e-12))


def compare(old: dict, new: dict) -> dict:
    from scipy.stats import ks_2samp

    table = {}
    for key in old:
        if key.startswith("_") or key not in new:
            continue
        mo, so = _mean_sem(old[key])
        mn, sn = _mean_sem(new[key])
        se = float(np.hypot(so, sn))
        table[key] = {
            "old": mo,
            "old_sem": so,
            "new": mn,
            "new_sem": sn,
            "z": abs(mn - mo) / se if se > 0 else None,
            "agree": bool(abs(mn - mo) <= 2 * se) if se > 0 else bool(mn == mo),
        }
    ks = ks_2samp(old["_drops"], new["_drops"])
    _, p_seeds = seed_permutation_ks(old["_drops_runs"], new["_drops_runs"])
    table["drop_distribution_ks"] = {
        "n": [len(old["_drops"]), len(new["_drops"])],
        "statistic": float(ks.statistic),
        "p": float(ks.pvalue),
        # the verdict is the seed-level test's (the pooled p-value is reported, not trusted)
        "p_seed_permutation": p_seeds,
        "agree": bool(p_seeds > 0.05),
    }
    return table


def stats(n: int, seeds: list[int], t_qr: float, t_xi: float, only: list[str] | None = None) -> dict:
    out = {}
    pairs = {"qr": ("qr-fire", "qr-fire+cg", t_qr)}
    for xi in (1e-3, 1e-4):
        pairs[f"xi={xi:g}"] = (f"euler-{xi:g}", f"implicit-{xi:g}", t_xi)
        pairs[f"xi={xi:g}, atol=1e-3"] = (f"euler-{xi:g}", f"implicit-{xi:g}@1e-3", t_xi)
        pairs[f"xi={xi:g}, BDF2"] = (f"euler-{xi:g}", f"bdf2-{xi:g}", t_xi)
        pairs[f"xi={xi:g}, BDF2, solves to atol/2"] = (f"euler-{xi:g}", f"bdf2-{xi:g}@3e-4r0.5", t_xi)
        pairs[f"xi={xi:g}, BDF2, atol=5e-4"] = (f"euler-{xi:g}", f"bdf2-{xi:g}@5e-4", t_xi)
    for name, (old, new, t_max) in pairs.items():
        if only and name not in only:
            continue
        paths = {p: [RUNS / f"{p}_n{n}_s{s}.traj" for s in seeds] for p in (old, new)}
        have = {p: [q for q in v if q.exists()] for p, v in paths.items()}
        if min(len(v) for v in have.values()) < 2:
            print(f"{name}: fewer than 2 runs of each protocol under {RUNS}; skipped")
            continue
        from ase_foam.analysis import FoamTrajectory

        reach = min(FoamTrajectory.load(q).times[-1] for v in have.values() for q in v)
        t_hi = min(t_max, reach)
        t_min = round(0.1 * t_hi, 6)  # the start-up transient is left out
        o = observables(have[old], t_min, t_hi)
        m = observables(have[new], t_min, t_hi)
        books = {p: [json.loads(q.with_suffix(".wall.json").read_text()) for q in v] for p, v in have.items()}
        cost = {p: 3600.0 * sum(b["t"] for b in bs) / sum(b["wall_s"] for b in bs) for p, bs in books.items()}
        table = compare(o, m)
        out[name] = {
            "window": [t_min, t_hi],
            "seeds": {p: len(v) for p, v in have.items()},
            "time_per_hour": cost,
            "speedup": cost[new] / cost[old],
            "table": table,
            "all_agree": all(v["agree"] for v in table.values()),
        }
        print(f"{name}: window {t_min:g}-{t_hi:g}, {out[name]['seeds']}, all agree: {out[name]['all_agree']}")
        for key, v in table.items():
            if "old" in v:
                print(f"   {key:22s} {v['old']:.4g} +- {v['old_sem']:.2g}   {v['new']:.4g} +- {v['new_sem']:.2g}")
            else:
                print(f"   {key:22s} KS p = {v['p']:.3g} (pooled), {v['p_seed_permutation']:.3g} (seed permutation)")
    return out


def dt_convergence(n: int, seeds: list[int], t_max: float, dts=(0.4, 0.2, 0.1, 0.05)) -> dict:
    """QR observables and MSD exponents against the ripening step dt (new minimiser), over the same window."""
    from ase_foam.analysis import FoamTrajectory, StrainMSD, StressMSD

    rows = {}
    for dt in dts:
        name = "qr-fire+cg" if dt == 0.1 else f"qr-fire+cg@{dt:g}"
        paths = [q for q in (RUNS / f"{name}_n{n}_s{s}.traj" for s in seeds) if q.exists()]
        if not paths:
            continue
        runs = [FoamTrajectory.load(p) for p in paths]
        t_hi = min(t_max, min(r.times[-1] for r in runs))
        t_lo = round(0.1 * t_hi, 6)
        windows = [r.window(t_lo, t_hi) for r in runs]
        obs = observables(paths, t_lo, t_hi, lags=(2.0, 10.0))
        strain = StrainMSD(windows, t_min=None).run()
        stress = StressMSD(windows, t_min=None).run()
        row = {k: _mean_sem(v) for k, v in obs.items() if not k.startswith("_")}
        for label, m in (("a (strain exponent)", strain), ("b (stress exponent)", stress)):
            per_run = []
            for k in range(len(windows)):
                one = type(m)([windows[k]], t_min=None).run()
                per_run.append(one.fit().exponent)
            f = m.fit()
            row[label] = (f.exponent, float(np.std(per_run, ddof=1) / np.sqrt(len(per_run))) if len(per_run) > 1 else 0)
            row[label + " fit range"] = f.xrange
            row[label + " R^2"] = f.r2
        row["seeds"] = len(paths)
        row["window"] = [t_lo, t_hi]
        rows[f"{dt:g}"] = row
        print(
            f"dt = {dt:g}: a = {row['a (strain exponent)'][0]:.3f}, b = {row['b (stress exponent)'][0]:.3f}, "
            f"U/N = {row['U/N'][0]:.4g}, <z> = {row['<z>'][0]:.3f}",
            flush=True,
        )
    return rows


def rules(data: dict) -> list[dict]:
    """N = 1000 records for ``integrator="auto"`` from the side-by-side cost and the 4-seed statistics.

    A method qualifies where every long-run observable agreed with the paper's
    Euler within the seed error bars (``stats``); its cost is the side-by-side
    wall time per unit of simulated time, in the analysed regime where measured
    (``timing_late``). ``statistics_error`` is left out: between independent
    chaotic trajectories it is the seed noise, which the error-bar test covers.
    """
    out = []
    n = data.get("stats", {}).get("n", 1000)
    for xi in (1e-3, 1e-4):
        name = f"xi={xi:g}"
        timing = data.get("timing_late", {}).get(name) or data.get("timing", {}).get(name)
        short = data.get("timing", {}).get(name, {}).get("short_horizon", {})
        if not timing:
            continue
        stats = data.get("stats", {})
        entries = [
            (f"euler-{xi:g}", "euler", 1.0, None, True),
            (f"implicit-{xi:g}", "implicit", None, ATOL, stats.get(name, {}).get("all_agree")),
            (f"bdf2-{xi:g}", "bdf2", None, ATOL, stats.get(f"{name}, BDF2", {}).get("all_agree")),
            (f"bdf2-{xi:g}@5e-4", "bdf2", None, 5e-4, stats.get(f"{name}, BDF2, atol=5e-4", {}).get("all_agree")),
        ]
        for protocol, method, dt_over_paper, rtol, agree in entries:
            if protocol not in timing or agree is None:
                continue
            sh = short.get(protocol)
            out.append(
                {
                    "xi": xi,
                    "n": n,
                    "method": method,
                    "dt_over_paper": dt_over_paper,
                    "rtol": rtol,
                    "evals_per_time": timing[protocol].get("force_evaluations", 0)
                    / max(timing[protocol]["t"] - timing.get("t_start", 0.0), 1e-12),
                    "wall_per_time": 3600.0 / timing[protocol]["time_per_hour"],
                    "short_horizon": sh[-1] if sh else None,
                    "statistics_error": None,
                    "within_error_bars": bool(agree),
                    "stable": True,
                    "source": "benchmarks/regime_speed.py rules",
                }
            )
    return out


def install_rules(records: list[dict]) -> Path:
    """Replace the N = 1000 regime records in ase_foam/data/integrator_rules.json by ``records``."""
    path = Path(__file__).parent.parent / "ase_foam" / "data" / "integrator_rules.json"
    table = json.loads(path.read_text())
    keep = [r for r in table["rules"] if r.get("source") != "benchmarks/regime_speed.py rules"]
    table["rules"] = keep + records
    path.write_text(json.dumps(table, indent=1))
    return path


def merge(part: str, payload) -> None:
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[part] = payload
    data.setdefault("machine", {}).update(machine())
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(data, indent=1, default=float))


def main(argv=None) -> None:
    global RUNS
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=("timing", "runs", "stats", "dtconv", "rules", "all"))
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--t-qr", type=float, default=100.0)
    ap.add_argument("--t-xi", type=float, default=200.0)
    ap.add_argument("--t-timing", type=float, default=20.0, help="simulated time of each QR timing run")
    ap.add_argument(
        "--t-start", type=float, default=0.0,
        help="timing: start from seed 1's run of the paper's method at this time (the analysed regime)",
    )  # fmt: skip
    ap.add_argument("--protocols", nargs="+", default=None, help="runs: only these protocols")
    ap.add_argument(
        "--only", nargs="+", default=None, help="timing, stats: only these pairs (e.g. qr, xi=0.001, 'xi=0.001, BDF2')"
    )
    ap.add_argument("--runs", type=Path, default=RUNS)
    ap.add_argument("--quick", action="store_true", help="N = 250, 2 seeds, short runs (a smoke test)")
    a = ap.parse_args(argv)
    RUNS = a.runs
    if a.quick:
        a.n, a.seeds, a.t_qr, a.t_xi, a.t_timing = 250, a.seeds[:2], 5.0, 5.0, 2.0
    if a.part in ("timing", "all"):
        part = "timing" if a.t_start == 0 else "timing_late"
        old = json.loads(OUT.read_text()).get(part, {}) if (OUT.exists() and a.only) else {}
        merge(part, {**old, "n": a.n, **timing(a.n, a.t_timing, a.only, a.t_start)})
    if a.part in ("runs", "all"):
        protocols = a.protocols or ["qr-fire", "qr-fire+cg", "euler-0.001", "implicit-0.001"]
        for p in protocols:
            t_end = a.t_qr if p.startswith("qr") else a.t_xi
            for s in a.seeds:
                book = run_one(p, a.n, s, t_end)
                print(f"{p} seed {s}: t = {book.get('t', 0):g}, {book['wall_s']:.0f} s", flush=True)
    if a.part in ("stats", "all"):
        old = json.loads(OUT.read_text()).get("stats", {}) if (OUT.exists() and a.only) else {}
        merge("stats", {**old, "n": a.n, **stats(a.n, a.seeds, a.t_qr, a.t_xi, a.only)})
    if a.part in ("rules", "all"):
        records = rules(json.loads(OUT.read_text()))
        print(f"{len(records)} N = {a.n} records written to {install_rules(records)}")
    if a.part in ("dtconv", "all"):
        merge("dt_convergence", {"n": a.n, **dt_convergence(a.n, a.seeds, a.t_qr)})
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
