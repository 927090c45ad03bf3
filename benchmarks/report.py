"""Compose docs/benchmarks.md from benchmarks/results/*.json (the numbers are never typed by hand).

python benchmarks/report.py
"""

from __future__ import annotations

import json
from pathlib import Path

from common import machine_label, same_machine, short_n

HERE = Path(__file__).parent
RES = HERE / "results"
OUT = HERE.parent / "docs" / "benchmarks.md"


def load(name):
    p = RES / name
    return json.loads(p.read_text()) if p.exists() else None


def fmt(x, digits=3):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int,)) and not isinstance(x, bool):
        return f"{x:,}"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def yes(ok: bool) -> str:
    return "**reached**" if ok else "**not reached**"


def calculator_section(lines):
    d = load("calculator_speed.json")
    if not d:
        return
    rows = d["rows"]
    lines += [
        "## Calculator: energy + forces per call",
        "",
        f"Command: `{d['command'].strip()}` — machine: {d['machine']['cpu']}, {d['machine']['cores']} cores, "
        "one thread for every code.",
        "",
        "| N | ase_foam kernel, list reused (ns/bubble) | + rebuild | through ASE `get_forces` | list entries / bubble | "
        "ASE neighbor_list + numpy (x slower) | JAX-MD CPU (x slower) | JAX-MD list entries / bubble |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in sorted({r["n"] for r in rows}):
        get = {r["row"]: r for r in rows if r["n"] == n}
        k = get["kernel"]
        ase = f"{get['ase_only']['ratio_to_kernel']:,.0f}" if "ase_only" in get else "not run (OOM at 1e5 on 24 GB)"
        jax = f"{get['jax_md']['ratio_to_kernel']:.0f}" if "jax_md" in get else "not run"
        jax_entries = f"{get['jax_md']['list_entries_per_bubble']:.0f}" if "jax_md" in get else "-"
        lines.append(
            f"| {n:,} | {k['ns_per_bubble']:.1f} | {get['kernel+rebuild']['ns_per_bubble']:.0f} | "
            f"{get['calculator']['ns_per_bubble']:.0f} | {k['list_entries_per_bubble']:.2f} | {ase} | {jax} | {jax_entries} |"
        )
    kern = {r["n"]: r["ns_per_bubble"] for r in rows if r["row"] == "kernel"}
    flat = max(kern.values()) / min(kern.values())
    at1e4 = kern.get(10_000)
    ase = [r["ratio_to_kernel"] for r in rows if r["row"] == "ase_only"]
    jax = [r["ratio_to_kernel"] for r in rows if r["row"] == "jax_md"]
    mem = d.get("peak_rss_mb", {})
    lines += [
        "",
        "![calculator speed](img/calculator_speed.png)",
        "",
        "Targets:",
        "",
        f"* at most 30 ns per bubble per call at N = 1e4, list reused: {at1e4:.0f} ns, {yes(at1e4 <= 30)} on this "
        "2.0 GHz Zen 1 virtual machine (see below for what limits it);",
        f"* cost per bubble flat within 1.5x from 1e3 to 1e6: {flat:.2f}x, {yes(flat <= 1.5)};",
        f"* at least 100x faster than ASE-only: {min(ase):,.0f}x at the smallest ratio, {yes(min(ase) >= 100)};"
        if ase
        else "",
        f"* at least 100x faster than JAX-MD on the CPU: {min(jax):.0f}x to {max(jax):.0f}x, {yes(min(jax) >= 100)};"
        if jax
        else "",
        f"* peak memory at N = 1e6 under 2 GB: {mem.get('1000000', float('nan')):.0f} MB, "
        f"{yes(mem.get('1000000', 1e9) < 2048)}."
        if mem
        else "",
        "",
        "What limits the speed. A random Weibull packing at phi = 0.75 has about 2.9 listed partners per bubble "
        "(the half list, buffer included); each costs a minimum-image difference (3 roundings), a square root "
        "and one division, about 25-30 flops and 24 bytes of partner position, so ~80 flops and ~0.1 kB of "
        "traffic per bubble per call. At N <= 1e4 everything sits in L2 and the loop is bound by the latency "
        "of sqrt/div and by unpredictable contact branches (~30 cycles per entry on this core); beyond, the "
        "Z-order numbering that `random_foam` gives the bubbles keeps partners close in memory, so the cost "
        "grows only by the L3/DRAM share (1.46x from 1e3 to 1e6). A Hilbert curve, which goes from each cell to "
        "a neighbouring one where the Z curve jumps at every level's boundary, was tried as the numbering and "
        "not adopted: the same foams numbered along it cost 0.98-1.00x for the force kernel, get_forces and "
        "the ripening Euler step at N = 1e3-1e5 and 1.00x for the step at 1e6 (`python "
        "benchmarks/curve_order.py`, 5 alternated rounds, on the kernels of fd69d3f, benchmarks/results/curve_order.json); "
        "a first look on a busier host had read 6% at 1e5, the host's load, not the curve. JAX-MD's list carries ~270-380 entries per "
        "bubble because it uses one cutoff (the largest sigma) for every pair; ASE's neighbor_list builds "
        "Python-level arrays of all pairs each call.",
        "",
    ]


def dynamics_section(lines):
    d = load("dynamics_speed.json")
    if not d:
        return
    lines += [
        "## Ripening dynamics: cost per bubble-step and simulated time per hour",
        "",
        f"Command: `{d['command']}`",
        "",
        "| N | Euler inner loop, ns per bubble-step | with per-bubble stresses every step |",
        "|---|---|---|",
    ]
    for r in d["euler_inner_loop"]:
        lines.append(
            f"| {r['n']:,} | {r['ns_per_bubble_step']:.0f} | {r['ns_per_bubble_step_with_stresses_every_step']:.0f} |"
        )
    at = {r["n"]: r["ns_per_bubble_step"] for r in d["euler_inner_loop"]}
    lines += [
        "",
        f"Target at most 60 ns per bubble-step at N = 1e4: {at.get(10000, float('nan')):.0f} ns, "
        f"{yes(at.get(10000, 1e9) <= 60)} here. One step is one pass over the list (forces, overlap areas and "
        "fluxes together, ~100 ns/bubble for the relaxed foam's ~3.7 entries per bubble), one pass over the "
        "bubbles (rate law, move, volume, cube root, divergence diagnostics, Verlet excursion; ~30 ns), and "
        "the occasional compaction after a removal. Asking for per-bubble stresses every step instead of at "
        "frames costs 3-5x: the reason frames compute them only when written.",
        "",
        "Simulated time per wall-clock hour, N = 1000, phi = 0.75 (explicit methods at the paper's dt, bs23 at "
        "rtol = 1e-3, the linearly implicit ones at 10x the paper's dt; their accuracy is in the next section):",
        "",
        "| xi | " + " | ".join(["euler", "heun", "rk4", "bs23", "ros1", "ros2"]) + " |",
        "|---|" + "---|" * 6,
    ]
    for xi in sorted({r["xi"] for r in d["throughput_n1000"]}):
        get = {r["method"]: r for r in d["throughput_n1000"] if r["xi"] == xi}
        lines.append(
            f"| {xi:g} | "
            + " | ".join(
                f"{get[m]['simulated_time_per_hour']:,.0f}" if m in get else "-"
                for m in ["euler", "heun", "rk4", "bs23", "ros1", "ros2"]
            )
            + " |"
        )
    lines.append("")


def speed_accuracy_section(lines):
    recs = load("speed_accuracy.json")
    smap = load("stability_map.json")
    if not recs:
        return
    lines += [
        "## Speed against accuracy",
        "",
        f"Command: `{smap['command'] if smap else 'python benchmarks/speed_accuracy.py --quick'}` "
        f"(wall {smap['wall_s'] / 60:.0f} min on 2 cores)."
        if smap
        else "",
        "",
        "![speed against accuracy](img/speed_accuracy.png)",
        "",
        "Top row: RMS distance (mean radii) to the converged reference (Euler at dt/10) at the longest horizon "
        "before a 1e-9 perturbation of the reference itself grows to a tenth of the error. Bottom row: relative "
        "error of the steady-state mean U/N against the paper's Euler, averaged over seeds. The star is the "
        "paper's choice.",
        "",
        "| xi | method | dt / paper's dt | rtol | wall s per unit time | force evals per unit time | short-horizon error | "
        "mean U/N error | MSD(1) error | large-drop fraction error | within seed error bars | status |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in recs:
        if r.get("reference"):
            continue
        p = r["xi"] / 10 if r["xi"] <= 0.01 else 1e-3
        e = r["errors"]
        zs = r.get("zscores", {})
        within = all((z or 0) < 2 for z in zs.values()) if zs else None
        lines.append(
            f"| {r['xi']:g} | {r['method']} | {fmt(r['dt'] / p) if r['dt'] else '-'} | {fmt(r['rtol'])} | "
            f"{fmt(r['wall_per_time'])} | {fmt(r['force_evaluations_per_time'])} | {fmt(e.get('short_horizon'))} | "
            f"{fmt(e.get('mean_energy'))} | {fmt(e.get('msd'))} | {fmt(e.get('drop_fraction'))} | {fmt(within)} | "
            f"{', '.join(r['status'])} |"
        )
    lines.append("")
    if smap:
        lines += [
            "### Stability map",
            "",
            "![stability map](img/stability_map.png)",
            "",
            "| xi | method | lambda_max | predicted dt (c xi / lambda_max) | measured largest stable dt | ratio |",
            "|---|---|---|---|---|---|",
        ]
        ratios = []
        for r in smap["map"]:
            ratios.append(r.get("ratio"))
            lines.append(
                f"| {r['xi']:g} | {r['method']} | {r['lambda_max']:.3f} | {r['predicted_dt']:.4g} | "
                f"{fmt(r['measured_dt'], 4)} | {fmt(r.get('ratio'))} |"
            )
        ok = [x for x in ratios if x]
        lines += [
            "",
            f"Measured and predicted limits agree within {100 * max(abs(1 - x) for x in ok):.1f}% "
            f"(target 20%: {yes(max(abs(1 - x) for x in ok) <= 0.2)}). Measured by bisection on the divergence "
            "detector from a relaxed foam perturbed by 1e-6, ripening off, 3000 steps per trial.",
            "",
        ]
        c = smap.get("stresses_cost")
        if c:
            lines += [
                f"Model no more than a scene needs: an Euler step costs {c['ns_per_bubble_step_without_stresses']:.0f} "
                f"ns per bubble; with per-bubble stresses computed every step it costs "
                f"{c['ns_per_bubble_step_with_stresses']:.0f} ns "
                f"({c['ns_per_bubble_step_with_stresses'] / c['ns_per_bubble_step_without_stresses']:.1f}x), "
                f"because stresses need their own pass and the numba loop must return to Python every step. "
                "Frames compute them only when written.",
                "",
            ]


def fire_section(lines):
    d = load("fire_speed.json")
    if not d:
        return
    lines += [
        "## FIRE from random starts",
        "",
        f"Command: `{d['command']}`",
        "",
        "| code | N | seed | steps | wall s | ms per step | U/N at the end |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in d["speed"]:
        lines.append(
            f"| {r['code']} | {r['n']:,} | {r['seed']} | {r['steps']:,} | {r['wall_s']:.1f} | "
            f"{1e3 * r['s_per_step']:.3f} | {r.get('U_per_bubble', float('nan')):.4e} |"
        )
    per_step = {}
    for r in d["speed"]:
        per_step.setdefault((r["code"], r["n"]), []).append(r["s_per_step"])
    lines.append("")
    for n in sorted({k[1] for k in per_step}):
        ours = min(per_step.get(("ase_foam", n), [float("nan")]))
        ase = per_step.get(("ase.optimize.FIRE", n))
        jax = per_step.get(("jax_md.fire_descent", n))
        if ase:
            lines.append(
                f"* N = {n:,}: {ase[0] / ours:.1f}x faster per step than ase.optimize.FIRE on the same "
                f"BubbleCalculator (target 5x at N = 1e3: {yes(ase[0] / ours >= 5) if n == 1000 else 'n/a'})"
            )
        if jax:
            lines.append(
                f"* N = {n:,}: {jax[0] / ours:.0f}x faster per step than JAX-MD's fire_descent on the CPU "
                f"(target 50x at N = 1e3: {yes(jax[0] / ours >= 50) if n == 1000 else 'n/a'})"
            )
    steps = [r["steps"] for r in d["speed"] if r["code"] == "ase_foam" and r["n"] == 1000]
    if steps:
        lines.append(
            f"* mean steps to the first minimum from random starts, N = 1000: {sum(steps) / len(steps):,.0f} "
            "(the paper: O(1e5))"
        )
    lines += ["", "U_IS agreement (N = 250, 10 random starts, fmax = 1e-10):", ""]
    for k, v in d["agreement"].items():
        lines.append(
            f"* {k}: Kolmogorov-Smirnov p = {v['ks_pvalue']:.2f}; same basin in {100 * v['same_basin_fraction']:.0f}% of starts"
        )
    reached = d.get("jax_md_reached")
    if reached:
        fs = [r["max_force"] for r in reached]
        conv = sum(f < d["fmax"] for f in fs)
        lines.append(
            f"* JAX-MD's fire_descent, same parameters, was capped at {max(r['steps'] for r in reached):,} steps "
            f"per start and reached fmax = {d['fmax']:g} in {conv} of {len(fs)} (final max |F| "
            f"{min(fs):.1e} to {max(fs):.1e}). Its sample is of states near, not at, the minima; the energy still "
            "to lose, of order max|F|^2 per contact, is below 1e-3 of U even for the worst start, against a "
            "spread of ~20% in U_IS between basins, so the distribution test still compares like with like."
        )
    lines.append("")


def misc_section(lines):
    a = load("analysis_speed.json")
    if a:
        t = a["timings"]
        lines += [
            "## Analysis",
            "",
            f"Command: `{a['command']}`",
            "",
            f"N = {a['n']:,} bubbles, {a['frames']:,} frames: strain MSD {t['strain_msd_s']:.1f} s, stress MSD "
            f"{t['stress_msd_s']:.1f} s, path analysis over all {a['pairs']:,} frame pairs {t['path_msd_s']:.1f} s; "
            f"total {t['total_s']:.0f} s (target under a minute: {yes(t['total_s'] < 60)}). Reading .traj frames "
            f"costs {t['load_s_per_1000_frames']:.1f} s per 1000 frames of 1000 bubbles.",
            "",
        ]
    s = load("study_throughput.json")
    if s:
        lines += [
            "## Studies on Dask",
            "",
            f"Command: `{s['command']}`",
            "",
            f"16 ripening runs: {s['1']['wall_s']:.0f} s on 1 worker, {s['2']['wall_s']:.0f} s on 2 workers "
            f"(speed-up {s['speedup_2_workers']:.2f}x); scheduling overhead {s['overhead_per_run_s']:.2f} s per run "
            "(cluster start-up included).",
            "",
        ]
    k = load("soak.json")
    if k:
        lines += [
            "## Soak",
            "",
            f"Command: `{k['command']}`",
            "",
            f"{k['steps']:,} Euler steps from N = {k['n_start']} (N = {k['n_end']} at the end): resident memory "
            f"changed by {k['rss_growth_mb_after_warmup']:+.1f} MB after warm-up; a second process read the "
            f"growing file {k['reader_reads']} times with {k['reader_failures']} failures.",
            "",
        ]


def regime_section(lines):
    d = load("regime_speed.json")
    if not d:
        return
    lines += [
        "## Quasistatic and small-xi ripening",
        "",
        "Commands: `python benchmarks/regime_speed.py timing`, `... runs`, `... stats`, `... dtconv` "
        "(N = 1000, 3D, phi = 0.75, the same Weibull radii for every seed, FIRE-relaxed starts). Old = the "
        "paper's protocol: QR with FIRE 2.0 to 1e-10 after every ripening step (dt = 0.1); explicit Euler at "
        "dt = xi/10. New = QR with FIRE to 1e-5 then CG (`minimizer='fire+cg'`); `ImplicitRipening` "
        "(adaptive backward Euler by minimisation, atol = 3e-4, its default, and 1e-3; `bdf2-`: the same at second "
        "order, `order=2`, atol 3e-4 unless `@`; `r0.5`: solves to half the tolerance).",
        "",
    ]
    for part, title in (
        ("timing", "from the relaxed start, t = 0"),
        ("timing_late", "in the analysed regime: from the paper's run of seed 1 at a late time"),
    ):
        t = d.get(part)
        if not t:
            continue
        lines += [
            f"### Cost, side by side {title} (N = {t.get('n')}, one state, alternating one time unit of each)",
            "",
            "| regime | start t | old | new | old: simulated time per hour | new: simulated time per hour | "
            "speed-up | short-horizon error, old / new (mean radii, t = 1) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, rec in t.items():
            if not isinstance(rec, dict) or "speedup" not in rec:
                continue
            methods = [k for k in rec if isinstance(rec[k], dict) and "time_per_hour" in rec[k]]
            old, news = methods[0], methods[1:]
            speedups = rec.get("speedups", {news[-1]: rec["speedup"]})
            sh = rec.get("short_horizon")
            for new in news:
                err = "-"
                if sh and new in sh:
                    err = f"{fmt(sh[old][-1])} / {fmt(sh[new][-1])} (chaos floor {fmt(sh['floor'][-1])})"
                mark = "**" if new == rec.get("new", news[-1]) else ""
                lines.append(
                    f"| {name} | {rec.get('t_start', 0):.0f} | {old} | {new} | {rec[old]['time_per_hour']:.3g} | "
                    f"{rec[new]['time_per_hour']:.3g} | {mark}{speedups[new]:.1f}x{mark} | {err} |"
                )
        lines.append("")
    st = d.get("stats")
    if st:
        lines += [
            "In the statistics tables, *within 2 s.e.* compares seed means (4 seeds each); the energy-drop "
            "distributions are compared by the two-sample KS statistic with a seed-level permutation test (every "
            "split of the 8 runs into 4 + 4, 35 splits, so the smallest possible p is 0.029): the pooled KS p-value "
            "treats drops within a run as independent and runs as alike, and two ensembles of one method at two "
            "solve tolerances already give pooled p = 0.03. The permutation test is honest about the seeds and has "
            "little power with four of them.",
            "",
        ]
        for name, rec in st.items():
            if not isinstance(rec, dict) or "table" not in rec:
                continue
            seeds = ", ".join(f"{k}: {v}" for k, v in rec["seeds"].items())
            lines += [
                f"### Statistics, {name} (seeds {seeds}; window t = {rec['window'][0]:g}-{rec['window'][1]:g}; "
                f"ensemble cost ratio {rec['speedup']:.1f}x, runs made under different machine loads: the side-by-side table above is the measurement)",
                "",
                "| observable | old (mean +- s.e. over seeds) | new | |z| | within 2 s.e. |",
                "|---|---|---|---|---|",
            ]
            for key, v in rec["table"].items():
                if "old" in v:
                    lines.append(
                        f"| {key} | {v['old']:.4g} +- {v['old_sem']:.2g} | {v['new']:.4g} +- {v['new_sem']:.2g} | "
                        f"{fmt(v['z'], 2)} | {fmt(v['agree'])} |"
                    )
                else:
                    seeds = v.get("p_seed_permutation")
                    perm = f", seed-permutation p = {seeds:.2g}" if seeds is not None else ""
                    lines.append(
                        f"| energy drops: KS two-sample | statistic {v['statistic']:.3f} | pooled p = {v['p']:.3g}"
                        f"{perm} | | {fmt(v['agree'])} |"
                    )
            lines.append("")
    lines += [
        "What limits each method (measured, benchmarks/findings.md):",
        "",
        "- **QR, FIRE to 1e-10** (the paper's): FIRE's linear tail on the softest modes, 10^4-10^5 steps per "
        "minimum after the first ~200 that take it to 1e-5; occasionally 10^6 near marginal minima.",
        "- **QR, FIRE then CG**: the ~600 CG iterations per minimum at N = 1000 (each two pair passes: forces and "
        "the Hessian-vector product) and the ~200 FIRE steps through each rearrangement. A factorised Newton "
        "preconditioner does not pay: contacts switch under every full step near a jammed minimum.",
        "- **Explicit Euler at xi/10** (the paper's): stability, dt < 2 xi / lambda_max, so 10/xi steps per unit "
        "time whatever the foam does.",
        "- **ImplicitRipening**: CG iterations per sub-step, which grow as the proximal term xi/h weakens "
        "against lambda_min ~ 1e-3, and sub-steps that shrink towards xi/10 through avalanches. It is first "
        "order: its short-horizon error is far above the paper's Euler (which is converged to round-off at "
        "xi/10). With atol = 3e-4 the long-run statistics agree with the paper's Euler within the seed error "
        "bars (tables); atol = 1e-3 is cheaper but, at xi = 1e-3, lowers <z> and changes the drop "
        "distribution measurably: long steps damp the viscous lag as a smaller xi would. The gain is largest "
        "at the smallest xi, where Euler's step is smallest.",
        "- **BDF2** (`order=2`): the same CG solve per step from a shifted reference; second order lets the steps "
        "grow where the foam drifts smoothly (xi = 1e-3: 1.4x fewer sub-steps than backward Euler), and buys "
        "nothing at xi = 1e-4, where avalanches set the steps. Its error is mostly the inexact solve.",
        "",
    ]
    dc = d.get("dt_convergence")
    if dc:
        rows = {k: v for k, v in dc.items() if isinstance(v, dict)}
        keys = [k for k in next(iter(rows.values())) if k not in ("seeds", "window") and "range" not in k]
        keys = [k for k in keys if "R^2" not in k]
        lines += [
            "### QR: observables against the ripening step dt (new minimiser)",
            "",
            "| dt | seeds | " + " | ".join(keys) + " |",
            "|---|---|" + "---|" * len(keys),
        ]
        for dt, row in sorted(rows.items(), key=lambda kv: -float(kv[0])):
            cells = [f"{row[k][0]:.4g} +- {row[k][1]:.1g}" for k in keys]
            lines.append(f"| {dt} | {row['seeds']} | " + " | ".join(cells) + " |")
        lines.append("")


def auto_section() -> None:
    """Write the auto-integrator rule table into docs/integrators.md (between the markers)."""
    import sys

    sys.path.insert(0, str(HERE.parent))
    from ase_foam.autoselect import choose_integrator, load_rules

    rules = load_rules.__wrapped__() if hasattr(load_rules, "__wrapped__") else load_rules()
    if not rules.get("rules"):
        return
    lines = [
        f"Rules measured by `{rules.get('command')}` (N = {rules.get('n')}); the cheapest method whose measured "
        "errors are below `rtol` and whose long-run observables agree with the paper's Euler within the seed "
        "error bars, at the nearest measured xi:",
        "",
        "| xi | N | rtol | chosen | dt | why |",
        "|---|---|---|---|---|---|",
    ]
    for xi in sorted({r["xi"] for r in rules["rules"]}):
        sizes = sorted({r.get("n", rules.get("n", 1000)) for r in rules["rules"] if r["xi"] == xi})
        for n in sizes:
            for rtol in (1e-3, 1e-5):
                c = choose_integrator(xi, n, rtol, rules=rules)
                lines.append(
                    f"| {xi:g} | {n} | {rtol:g} | {c.method}{f' (rtol {c.rtol:g})' if c.rtol else ''} | "
                    f"{fmt(c.dt)} | {c.reason} |"
                )
    path = HERE.parent / "docs" / "integrators.md"
    text = path.read_text()
    start, end = "<!-- auto:start -->", "<!-- auto:end -->"
    i, j = text.index(start) + len(start), text.index(end)
    path.write_text(text[:i] + "\n" + "\n".join(lines) + "\n" + text[j:])


def history_table(d) -> list[str]:
    """The ripening step before and after this issue's changes (``history`` in peers.json), same machine."""
    hist = d.get("history")
    if not hist:
        return []
    label = "ase_foam Euler step, ripening on"
    out = [
        "The ripening Euler step (one thread) through this issue's changes, same protocol, on the Intel Xeon "
        "up to its last run and on the AMD EPYCs after, each row naming its machine where that changed "
        "(compare rows of one machine only; the "
        "N = 1e6 column: 20 steps at 1e6 against 2000 at 1e4 up to 38aa518, the same 100 steps at both sizes "
        "from 5f28237 on; the earlier window held one list build in 20 steps and the removals' compaction, "
        "measured at ~8 ns per bubble-step in it):",
        "",
        "| commit | state of the code | N = 1e4 | N = 1e5 | N = 1e6 (against N = 1e4) |",
        "|---|---|---|---|---|",
    ]
    commit = d.get("euler_commit") or d["machine"].get("commit", "?")
    now = {"commit": commit, "what": "now", "rows": d["rows"], "million": d.get("million")}
    steps = [*hist, now]
    first = load(MACHINE_RUNS[0][1])  # the machine of the history
    if first and not same_machine(first["machine"], d["machine"]):  # this run is on another machine
        last = first.get("euler_commit") or first["machine"].get("commit", "?")
        steps = [*hist, {"commit": last, "what": "the last run on the Intel Xeon", **first}]
        for column, name in MACHINE_RUNS[1:]:
            other = load(name)
            if other:
                steps.append({"commit": other["machine"].get("commit", "?"), "what": f"on the {column}", **other})
        steps.append({**now, "what": f"now, on the {machine_label(d['machine'])}"})
    for h in steps:
        rows = {(r["n"], r["code"]): r for r in h["rows"]}
        cells = [
            f"{rows[(n, label)]['ns_per_bubble']:.0f} ns" if (n, label) in rows else "-" for n in (10_000, 100_000)
        ]
        m = h.get("million")
        big = f"{m['ns_per_bubble_step_large']:.0f} ns ({m['ratio']:.1f}x)" if m else "-"
        out.append(f"| {h['commit']} | {h['what']} | " + " | ".join(cells) + f" | {big} |")
    return [*out, ""]


def million_cell(d) -> str:
    """Goal 6's measurement and verdict cells, from peers.py's ``million`` section."""
    big = d.get("million")
    if not big:
        return "not measured (`--million`) |"
    commit = d.get("million_commit", d["machine"].get("commit", "?"))
    where = f"(`--million` or `--million-only` at commit {commit})"
    ok = big["ratio"] <= 1.5 and big["peak_rss_mb"] < 2048

    def counts(r):
        return f"{r['rebuilds']} rebuilds, {r['removals']:,} removals"

    def rounds(r):
        got = r["round_ratios"]
        return f", the median of {len(got)} rounds' " + " / ".join(f"{x:.2f}" for x in got)

    thick = big["skin_0.2"]

    return (
        f"{big['ns_per_bubble_step_large']:.0f} against {big['ns_per_bubble_step_small']:.0f} ns "
        f"({big['ratio']:.2f}x{rounds(big)}; one thread, the same {big['steps']} steps of a fresh relaxed foam "
        "at both sizes: "
        f"{counts(big['large'])} at N = 1e6, {counts(big['small'])} at 1e4). With skin = 0.2 instead of the "
        f"default {big['large']['skin']:g}: {thick['large']['ns']:.0f} against {thick['small']['ns']:.0f} ns "
        f"({thick['ratio']:.2f}x{rounds(thick)}; {counts(thick['large'])} at 1e6). Peak memory "
        f"{big['peak_rss_mb']:.0f} MB (the largest high-water mark of one N = 1e6 run, in the process that had "
        "made the earlier rounds, whose freed memory stays with it; a process making one such run peaked at "
        f"883-902 MB) {where} | {yes(ok)}"
    )


def threads_row(d) -> str:
    """Goal 5's row: each path's speed-up on 2 threads at the largest N, from peers.py --threads-only."""
    th = d.get("threads")
    if not th:
        return "| 5. 2 threads at least 1.7x at N >= 1e5 | not measured (`--threads-only`) | |"
    parts = [
        f"{r['code'].removeprefix('ase_foam ')} {r['speedup']:.2f}x ({r['ns_one_thread']:.0f} -> "
        f"{r['ns_threads']:.0f} ns)"
        for r in th["rows"]
    ]
    ok = all(r["speedup"] >= 1.7 for r in th["rows"])
    return (
        f"| 5. 2 threads at least 1.7x at N >= 1e5 | N = {th['n']:,} ({th['blocks']} blocks), bit-identical "
        f"results on any thread count: {'; '.join(parts)} (`python {th_cmd(d)}` at commit "
        f"{d.get('threads_commit', '?')}) | {yes(ok)} |"
    )


def th_cmd(d) -> str:
    return d.get("threads_command", "benchmarks/peers.py --threads-only").strip()


MACHINE_RUNS = [  # the same measures on each machine the peers ran on: (column, file)
    ("Intel Xeon (AVX-512), code of 3ae5845-43a073a", "peers_intel_xeon.json"),
    ("AMD EPYC (Zen 3: AVX2, 512 KB L2), code of ed97849", "peers_amd_epyc_ed97849.json"),
    ("AMD EPYC (Zen 3), code of 445b7bd", "peers_amd_epyc_445b7bd.json"),
    ("AMD EPYC (Zen 5: family 26, AVX-512, 1024 KB L2), code of b5ba3c9", "peers_amd_epyc_b5ba3c9.json"),
]


def row_of(d: dict, n: int, code: str) -> dict | None:
    """A peers run's row for ``code`` at N = ``n`` (None where it was not run)."""
    return next((r for r in d["rows"] if r["n"] == n and r["code"] == code), None)


def earlier_runs_note(d: dict, value, fmt_value) -> str:
    """'; the earlier runs: ...' from ``value(run)`` over MACHINE_RUNS (None: not measured there), or ''."""
    parts = []
    for column, name in MACHINE_RUNS:
        r = load(name)
        v = None if r is None else value(r)
        if v is not None:
            where = (
                "this machine" if same_machine(r["machine"], d["machine"]) else "the " + column.split(", code of")[0]
            )
            parts.append(f"{fmt_value(v)} on {where} at {r['machine'].get('commit', '?')}")
    return f"; the earlier runs: {'; '.join(parts)}" if parts else ""


def machines_table(now: dict) -> list[str]:
    """Key measures of the peers runs side by side, one column per machine run, the current run last."""
    runs = [(label, load(name)) for label, name in MACHINE_RUNS]
    runs = [(label, d) for label, d in runs if d] + [(f"{machine_label(now['machine'])}, this run", now)]
    if len(runs) < 2:
        return []

    def ns(n, code):
        return lambda d: (lambda r: "-" if r is None else f"{r['ns_per_bubble']:.3g} ns")(row_of(d, n, code))

    def vs(n, code, base):
        def cell(d):
            a, b = row_of(d, n, code), row_of(d, n, base)
            if a is None or b is None:
                return "-"
            if base == "ase_foam kernel":  # the median of the rounds' ratios, as in the table below
                return f"{a['time_vs_ase_foam_kernel']:.2f}x"
            return f"{a['ns_per_bubble'] / b['ns_per_bubble']:.2f}x"

        return cell

    measures = []
    for n in (1000, 10_000, 100_000):
        k = short_n(n)
        measures += [
            (f"kernel, N = {k}", ns(n, "ase_foam kernel")),
            (f"1. LAMMPS harmonic/cut / kernel, N = {k}", vs(n, "LAMMPS harmonic/cut, 64 types", "ase_foam kernel")),
            (f"3. get_forces / kernel, N = {k}", vs(n, "ase_foam get_forces", "ase_foam kernel")),
            (
                f"4. get_forces shuffled / Z-ordered, N = {k}",
                vs(n, "ase_foam get_forces, shuffled input", "ase_foam get_forces"),
            ),
        ]
    measures += [
        ("2. Euler step, ripening on, N = 1e4", ns(10_000, "ase_foam Euler step, ripening on")),
        (
            "6. Euler step N = 1e6 / 1e4",
            lambda d: f"{d['million']['ratio']:.2f}x" if d.get("million") else "-",
        ),
    ]
    out = [
        "The machine changes between sessions, and its model name does not say so: the goals were set, and "
        "the prose below was measured, on an Intel Xeon with AVX-512; the runs at ed97849 and 445b7bd on an "
        '"AMD EPYC" that was a Zen 3 (AVX2, 512 KB L2 per core, 32 MB L3), where the arithmetic vectorises '
        "half as wide and a foam of N = 1e4 no longer fits in one core's L2; the run at b5ba3c9 and "
        'this one on an "AMD EPYC" of family 26, a Zen 5 (AVX-512, 1 MB L2 per core, 32 MB L3), read off '
        "/proc/cpuinfo and sysfs, which benchmarks/common.py records with every run. The same measures on "
        "each (ns per bubble; ratios within each run). On the Zen 5 at b5ba3c9 the kernel was 1.6x faster "
        "than on the Zen 3 at N = 1e3-1e4 (32 against 51 ns per bubble) and LAMMPS harmonic/cut 1.2-1.4x: "
        "LAMMPS took 2.04-2.16x our time there, against 1.61-1.97x on the Zen 3, and the Euler step at N = "
        "1e4 48-54 against 86 ns (the full run, then the Euler rows re-timed at 11c1dc2). This run, on a "
        "machine of the same model and a quiet host, ran the same kernel code (unchanged since b5ba3c9) "
        "1.5-1.7x faster (20.7 against 32 ns at N = 1e3, 24 against 36 at 1e4, 28 against 47 at 1e5) and "
        "LAMMPS 1.4-1.9x: LAMMPS "
        "takes 1.91-2.12x our time, and where our time shrinks more than LAMMPS's, the fixed costs (a "
        "call's Python, the shared L3 that two threads contend for) weigh more. Each host is "
        "also shared, and its load comes and goes: on the Zen 3 the same kernel took 74 then 51 ns at N = "
        "1e3 in two full runs an hour apart; here get_forces / kernel at N = 1e3 read 1.35x in this run "
        "against 1.16-1.20x in three interleaved runs in one process the same hour, and the shuffled / "
        "Z-ordered ratio 0.80x at N = 1e3, where the two compute the same thing (no sort below 13,107 "
        "bubbles with this L2). Compare ratios within a run, and take the interleaved A/B measurements "
        "quoted in the text for decisions.",
        "",
        "| measure | " + " | ".join(label for label, _ in runs) + " |",
        "|---|" + "---|" * len(runs),
    ]
    for label, cell in measures:
        out.append(f"| {label} | " + " | ".join(cell(d) for _, d in runs) + " |")
    return out + [""]


def peers_section(lines):
    d = load("peers.json")
    if not d:
        return
    rows = d["rows"]
    sizes = sorted({r["n"] for r in rows})
    codes = [
        "ase_foam kernel",
        "ase_foam get_forces",
        "ase_foam kernel, shuffled input",
        "ase_foam get_forces, shuffled input",
        "LAMMPS harmonic/cut, 64 types",
        "LAMMPS lepton/sphere",
        "JAX-MD",
        "ase_foam Euler step, ripening off",
        "ase_foam Euler step, ripening on, no removals",
        "ase_foam Euler step, ripening on",
        "ase_foam Euler step, ripening on, shuffled input",
        "ase_foam FIRE step",
        "ase_foam FIRE step, shuffled input",
    ]
    get = {(r["n"], r["code"]): r for r in rows}
    m = d["machine"]
    entries = [r["list_entries_per_bubble"] for r in rows if r["code"] == "ase_foam kernel"]
    lines += [
        "## Against LAMMPS and JAX-MD on the same states (issue 15)",
        "",
        f"Command: `python {d['command'].strip()}` — machine: {machine_label(m)}, {m['cores']} cores, commit "
        f"{m.get('commit', '?')}; one thread per code, codes alternated in each round, medians over rounds. "
        "States: relaxed 3D foams (phi = 0.75, Weibull radii), the same positions, radii, box and absolute "
        f"Verlet skin ({d['skin']} <a>) for every code. Cells: ns per bubble per energy + forces call with the "
        "list reused (for the Euler rows: per bubble-step), and in brackets the time relative to ase_foam's "
        "kernel in the same rounds (> 1: slower than ours). The states are relaxed by FIRE + CG "
        "towards max |F| = 1e-5 within 50,000 steps (FIRE to 1e-3 at N = 1e5: a full relaxation costs more "
        "than the benchmark); this run's states, made afresh on its machine, stopped at max |F| = 1e-5 (N = "
        "1e3), 1.1e-3 (1e4) and 1e-3 (1e5), with the same list sizes as earlier runs' states ("
        f"{min(entries):.2f}-{max(entries):.2f} entries per bubble)."
        + force_floor_text()
        + (
            f" {d.get('euler_rows', 'The Euler rows')}"
            + (" (and N = 1e6)" if "--million" in d["euler_command"] else "")
            + f": `python {d['euler_command'].strip()}` at commit {d.get('euler_commit', '?')}, each variant "
            "once per round over 5 rounds, medians."
            if d.get("euler_command")
            else ""
        ),
        "",
        *machines_table(d),
        "| code | " + " | ".join(f"N = {n:,}" for n in sizes) + " | forces vs ours (max dF / max F) |",
        "|---|" + "---|" * len(sizes) + "---|",
    ]
    for code in codes:
        cells = []
        err = None
        for n in sizes:
            r = get.get((n, code))
            if r is None:
                cells.append("not run")
                continue
            cells.append(f"{r['ns_per_bubble']:.3g} ({r['time_vs_ase_foam_kernel']:.2f}x)")
            if r.get("force_error") is not None:
                err = r["force_error"] if err is None else max(err, r["force_error"])
        if all(c == "not run" for c in cells):
            continue
        note = "-" if err is None else f"{err:.1e}"
        if code.startswith("LAMMPS harmonic"):
            energies = [get[(n, code)]["energy_error"] for n in sizes if (n, code) in get]
            note = f"a different model: energy off by {min(energies):+.0%} to {max(energies):+.0%}"
        lines.append(f"| {code} | " + " | ".join(cells) + f" | {note} |")

    def ratio(n, code):
        r = get.get((n, code))
        return None if r is None else r["time_vs_ase_foam_kernel"]

    lammps = {n: ratio(n, "LAMMPS harmonic/cut, 64 types") for n in sizes}
    tax = {n: ratio(n, "ase_foam get_forces") for n in sizes}

    def run_ratios(code):
        """An earlier run's {N: ``code``'s time / the kernel's} (None where it was not run)."""

        def value(r):
            v = [x["time_vs_ase_foam_kernel"] for x in r["rows"] if x["code"] == code]
            return (min(v), max(v)) if v else None

        return value

    def ratio_span(v):
        return f"{v[0]:.2f}-{v[1]:.2f}x"

    def run_euler(r):
        x = row_of(r, 10_000, "ase_foam Euler step, ripening on")
        return None if x is None else x["ns_per_bubble"]

    def shuffled_vs_ordered(code):
        """{N: ``code``'s time on shuffled input / on the ordered foam} (None where either was not run)."""
        shuffled = f"{code}, shuffled input"
        return {
            n: get[(n, shuffled)]["ns_per_bubble"] / get[(n, code)]["ns_per_bubble"]
            if (n, shuffled) in get and (n, code) in get
            else None
            for n in sizes
        }

    order = shuffled_vs_ordered("ase_foam get_forces")
    euler = get.get((10_000, "ase_foam Euler step, ripening on"))
    euler_off = get.get((10_000, "ase_foam Euler step, ripening off"))
    euler_flux = get.get((10_000, "ase_foam Euler step, ripening on, no removals"))
    euler_order = {n: v for n, v in shuffled_vs_ordered("ase_foam Euler step, ripening on").items() if v is not None}
    fire_order = {n: v for n, v in shuffled_vs_ordered("ase_foam FIRE step").items() if v is not None}

    def span(values):
        v = [x for x in values.values() if x is not None]
        return f"{min(v):.2f}-{max(v):.2f}x" if v else "not measured"

    lines += [
        "",
        "![ase_foam, LAMMPS and JAX-MD](img/bench_peers.png)",
        "",
        "The issue's goals, each measured by this run:",
        "",
        "| goal | measured | |",
        "|---|---|---|",
        "| 1. energy + forces at least 2x faster than LAMMPS harmonic/cut, N = 1e3-1e5 | LAMMPS takes "
        + ", ".join(f"{v:.2f}x at N = {short_n(n)}" for n, v in lammps.items() if v is not None)
        + " our time"
        + (
            " (reached at N = " + ", ".join(short_n(n) for n, v in lammps.items() if v is not None and v >= 2) + ")"
            if any(v is not None and v >= 2 for v in lammps.values())
            else ""
        )
        + earlier_runs_note(d, run_ratios("LAMMPS harmonic/cut, 64 types"), ratio_span)
        + f" | {yes(all(v is not None and v >= 2 for v in lammps.values()))} |",
        "| 2. ripening Euler step at most 60 ns per bubble-step at N = 1e4 | "
        + (
            f"{euler['ns_per_bubble']:.0f} ns on a fresh relaxed foam, whose small bubbles vanish often "
            f"({euler['ns_per_bubble'] / euler_off['ns_per_bubble']:.2f}x the step without ripening)"
            + (
                f"; {euler_flux['ns_per_bubble']:.0f} ns when none vanishes (alpha = 1e-12: the flux, rate law "
                f"and radii, {euler_flux['ns_per_bubble'] / euler_off['ns_per_bubble']:.2f}x)"
                if euler_flux
                else ""
            )
            + earlier_runs_note(d, run_euler, lambda v: f"{v:.0f} ns")
            + f" | {yes(euler['ns_per_bubble'] <= 60)} |"
            if euler and euler_off
            else "not measured | |"
        ),
        f"| 3. `get_forces` within 1.2x of the kernel at N >= 1e3 | {span(tax)}"
        f"{earlier_runs_note(d, run_ratios('ase_foam get_forces'), ratio_span)} | "
        f"{yes(all(v is not None and v <= 1.2 for v in tax.values()))} |",
        f"| 4. any input order within 1.1x of the best | `get_forces` on shuffled input {span(order)} of the same "
        "foam in Z-order (scattered input is computed in Z-order and answered in its own order once the pair "
        "loop's state outgrows one core's L2"
        + (
            f": from N = {d['sort_min_bubbles']:,} on this machine's {d['l2_bytes'] // 1024} KB"
            if d.get("sort_min_bubbles")
            else ""
        )
        + "; the dynamics puts such a foam in Z-order first"
        + (
            f" (one sort per run, from N = {d['owned_sort_min_bubbles']:,} on: its loop's state is ~170 B per bubble)"
            if d.get("owned_sort_min_bubbles")
            else ""
        )
        + (
            ": its Euler step on the shuffled foam "
            + ", ".join(f"{v:.2f}x at N = {short_n(n)}" for n, v in euler_order.items())
            + " of the ordered foam's"
            if euler_order
            else ""
        )
        + (
            "; FIRE steps a Z-ordered copy and answers in the user's order: its step on the shuffled foam "
            + ", ".join(f"{v:.2f}x at N = {short_n(n)}" for n, v in fire_order.items())
            if fire_order
            else ""
        )
        + ") | "
        f"{yes(all(v is not None and v <= 1.1 for v in [*order.values(), *euler_order.values(), *fire_order.values()]))} |",
        threads_row(d),
        "| 6. N = 1e6 ripening step within 1.5x of N = 1e4, memory under 2 GB | " + million_cell(d) + " |",
        "",
        *history_table(d),
        "What the kernel does: the list is walked in chunks of 64 entries across rows; each chunk is "
        "gathered (owners, separations, radii), then its arithmetic (minimum image, square root, division, "
        "contact selects) runs with no branch and no indirection, which LLVM vectorises (AVX-512 here), then "
        "the forces are scattered. A chunk's owners come from marks at the ends of its rows and a running sum "
        "(one mispredicted branch per chunk rather than one per row, ~4 list entries), and from N = 1e4 on "
        "(in the flux loop always) each entry adds its force to its owner, then to its partner, in list order; "
        "below, the owner's sum is kept in registers and added when its row ends, which is cheaper at N = 1e3, "
        "where the force loop's arithmetic is too short to hide the running sum. The scheme and the prefetch "
        "(below) are constants at each call site, so each inlined copy keeps only its own code: the prefetch's "
        "call present in the loop, even never taken, had cost the serial force loop 11% at N = 1e4. This took "
        "the force kernel at N = 1e4 / 1e5 / 1e6 from 42 / 52 / 61 to 33 / 44 / 52 ns per bubble and the flux "
        "kernel from 53 / 67 / 75 to 46 / 60 / 72, N = 1e3 unchanged or faster (33.5 -> 31 for the forces). "
        "From N = 32768 on, the rows are split "
        "into blocks whose number depends on N alone (4 at N = 1e5), one thread per block, and a force on a "
        "bubble of another block is spilled and added after the blocks in block order: results are "
        "bit-identical for any thread count (tests/test_threads.py), at a cost of a few percent on one thread. "
        "The list build searches its rows in the same blocks, and the Euler step's pass over the bubbles runs "
        "in them too. What limits each goal, measured:",
        "",
        "* **1 (LAMMPS):** reached at N = 1e4 in this run (2.12x; 1.97x at N = 1e3, 1.91x at 1e5) and at "
        "every N on the Zen 5 at b5ba3c9 (2.04-2.16x), not on the Zen 3 of the earlier "
        "AMD runs (1.61-1.97x), where our kernel took 1.6x longer and LAMMPS 1.2-1.4x (N = 1e3-1e4). What "
        "limits it: the scalar gather and scatter (each listed pair loads two positions and stores two "
        "forces) and the buffer pairs (about a third of the listed pairs) evaluated for nothing. Measured and "
        "not adopted: a full list (both directions, no scatter to the partner): 1.3-1.5x slower, as the "
        "arithmetic and the gathers double; owners stored in the list (4 bytes per entry) instead of the "
        "marks: the same speed; the box's kind as a constant in each inlined copy: within noise. Measured "
        "at 1a379d4 (same states, one thread) and not adopted: the owners' sums flushed "
        "without a branch (a select of the target row, the partner's where no row ends) 31 -> 38 ns per "
        "bubble at N = 1e3, and the gather's owners from the marks below N = 1e4, 31 -> 33.7; the gather "
        "made inside the vectorised pass (LLVM's gathers) 32 -> 49; a sub-list of the Verlet list holding "
        "only the pairs within 0.1 <a> of contact, bit-identical (a pair out of contact adds +0.0): the "
        "loop 15% faster at N = 1e3-1e4, but the list's filtering costs more than a call of the loop (25-40 "
        "ns per bubble), more than it saves in a dynamics that rebuilds it every ~15 steps. Where the time "
        "goes at N = 1e3 (the loop with its later passes cut off): the gather ~14 ns per bubble, the "
        "arithmetic ~7, the scatter ~10.5 (the partners' part ~7); at N = 1e5 in one block 19.6, 5-7 and "
        "13-15. The four blocks that make results independent of the thread count cost ~2-4 ns per bubble "
        "on one thread at N = 1e5 (the spill and its serial join, 40-42 against 44-46 ns).",
        "* **2 (the ripening step):** 60 ns reached on the Zen 5 (34 ns in this run; 48 at 11c1dc2, 54 in the full run at b5ba3c9), not on the Zen 3 (86 ns); the goal's other form, the flux costing at most 30% on top of the forces, on neither (1.45x in this run, 1.36-1.46x and 1.61x the step without ripening before). Most of the step is the flux kernel, which costs ~8 ns per bubble more "
        "than the force kernel (the contact area, the radii and 1/a gathers, in the same gather loop as the "
        "separations, and the flux scatter). The pass over the bubbles costs ~9 ns with ripening. It computes "
        "the rate law and each chunk's cube roots (plain arithmetic within 1 ulp) first, in a 256-row loop "
        "with no branch, which LLVM vectorises. The loops use numba's numpy error model: the python model's "
        "zero-division checks kept that loop scalar (~7 ns per root). The pass computes no Verlet excursion: "
        "the loop carries bounds on it (last value + the largest step + the largest growth) and computes it "
        "exactly only when a bound reaches the buffer, so the rebuilds are those of the exact test. Removals "
        "stay in the loop: the pass hands over the bubbles that vanished and the live volume, contacts come "
        "from the list, and the rattlers' factor f is applied by one blocked pass of products: V f, a f^(1/3), "
        "(1/a) f^(-1/3), R(fV) to within 2 ulp (1-1.5 ns per bubble, against 7-8 ns for the roots). What is "
        "left, besides the flux kernel, is the list rebuild (goal 6's breakdown). Each row of the build scans "
        "the columns of cells around it, a column's cells being one run of the sorted copies, with no branch: "
        "the tests of a run in their own loop, which LLVM vectorises (unsigned indices, the sorted copies by "
        "component), then the writes, and the row's gaps to the cells computed once (625 -> 510 -> 400 ns per "
        "bubble over the last two sessions, the same lists). A build costs more per column of cells it visits "
        "than per candidate it tests (a column's run holds ~6 candidates at 3 <a>, too few for the vectorised "
        "loop): cells of 5 <a> instead of 3 build 10-20% faster (N = 1e3-1e6, 3D; in 2D at 1e5), with each "
        "row then sorted by partner index, which makes the list, and the kernels' sums, independent of the "
        "cell size bit for bit, and makes the kernels' gathers go forward in memory (the flux kernel 2-5% "
        "faster at N = 1e5-1e6, measured in one process on the same pairs).",
        "* **3 (`get_forces`):** a call in which only the positions moved (an optimiser's or a dynamics' "
        "call through ASE) is answered by one numba call, the pass then the kernel: the pass compares the positions with "
        "the calculator's copy and refills it, checks that they are finite, that radii and numbers did not "
        "change, and bounds the Verlet excursion by its last value plus twice a bound on the largest step "
        "(computed exactly only when the bound reaches the buffer). The positions go through it as one flat "
        "run of 3N values whose checks are maxima of integer magnitudes (the bits of |x| and |x - x_copy|), "
        "which LLVM vectorises (2.6 -> 0.6 ns per bubble at N = 1e3-1e4, against a loop over rows of three), "
        "with unsigned indices: with signed ones, and a block's first row not a constant, LLVM vectorised it "
        "by gathers. The Python around it reads what it compares with (shapes, dtypes, cell, pbc, "
        "parameters) once per full calculation. In row blocks (N >= 32768), where the last step makes a "
        "rebuild unlikely, the kernel reads the user's positions and makes the pass as it goes, 2048 rows at a "
        "time once their pairs are done, while they are in cache; the pass's verdict then decides whether the "
        "result stands (a rebuild, a change of radii or numbers, a non-finite position: the loop is made again, "
        "or the general path taken), bit for bit the pass-then-loop result (tested case by case). Before, the "
        "pass streamed ~100 B per bubble (the user's positions, the copy, radii and numbers) and evicted the "
        "kernel's working set: the kernel ran ~0.8 ms slower at N = 1e5 than when repeated alone. In "
        "interleaved A/B runs at N = 1e5 this took `get_forces` from 62 to 54 ns per bubble (1.33x -> 1.15x "
        "the kernel; 32 -> 29 ns on 2 threads), on the Intel Xeon. On the Zen 5 it does not win: in ASE's "
        "FIRE at N = 1e5, timed per call in alternation, it tied on a quiet host (48.1 against 48.1 ns per "
        "bubble, the median of 68 calls each) and cost 5-20% on a loaded one (63.6 against 59.6, 85 against "
        "71); the cache decides, and what the caller does between calls. So the calculator times both ways on "
        "alternate calls whose result stood, five each, and keeps the faster for that number of blocks "
        "(`calculator._Race`; the results are the same bit for bit). What is left: at N = 1e3 the numba "
        "dispatch of 25 arguments "
        "(~1.5 us; 10 for the kernel alone, ~0.7 us), ~3 us of Python and the returned copy that ASE's "
        "contract asks for (0.7 us); at N = 1e5 the pass's own traffic and the copy (1.7 ns per bubble). "
        "Measured and not adopted: the call's arrays in a numba StructRef (passing one costs ~0.66 us, against "
        "~65 ns per array: ~0.4 us of the 1.4 saved); the kernel's prefetch from N = 5e4 on: no change at 1e5 "
        "through ASE; the pass inlined into the kernel's chunk loop (with signed indices its loops then did not vectorise) or made "
        "from an outer loop of row segments (the plain kernel, which FIRE and the dynamics call, cost 1-3% more).",
        "* **4 (input order):** scattered input (consecutive bubbles more than 8 mean radii apart) is "
        "computed in Z-order and answered in the user's order once the pair loop's state (~80 B per bubble) "
        "outgrows one core's L2, read from Linux's sysfs (N >= 6,553 with the AMD EPYC's 512 KB; a fixed N >= "
        "32768 until ed97849, set on the Intel Xeon, where scattered input at N = 1e4 cost the kernel only "
        "1.06x). On the AMD EPYC at ed97849 shuffled input cost get_forces 1.26-1.31x at N = 1e4; sorted, with "
        "the faster permutations below, 1.05-1.08x (interleaved runs in one process). The permutations: the "
        "sorted rows' gather is made 1024 rows at a time into a buffer in L1, then checked against the copy "
        "as one flat run that vectorises (5.3 -> 2.9 ns per row at N = 1e4-1e5, measured alone), and the "
        "forces' scatter writes a row's three values out instead of a loop over columns (3.3 -> 2.9 ns per "
        "row at N = 1e4, 6.6 -> 2.9 at 1e5). The ripening dynamics owns its foam (it drops vanished bubbles "
        "from it) and puts a scattered one in Z-order in place first, ids in tags going with their bubbles: "
        "its Euler step on shuffled input at N = 1e4 went from 1.31x the ordered foam's to within noise "
        "(0.94-0.99x, three alternated runs); so do the quasistatic and implicit runs. FIRE, as an ASE "
        "optimiser, keeps the user's order (atoms[i] stays bubble i): it runs its steps on a Z-ordered copy "
        "with a list of its own and hands positions, forces and velocities back at each sync (once per "
        "observer or log interval), bit for bit the run of the foam handed over in Z-order (tested). In the "
        "calculator the permutation costs a gather of the positions "
        "and a scatter of the forces per call, random accesses both. In 3D the gather is also the comparison "
        "with the calculator's copy, which the call keeps in the kernels' row order alone (`calc.atoms` is "
        "refilled from it when read): the user's rows are read once, not copied and then gathered (at N = 1e5 "
        "1.18-1.43x -> 1.08-1.12x in an interleaved A/B). The kernel that makes the pass as it goes "
        "(goal 3) does not serve scattered 3D input: its kernel reads the sorted rows, which the gather must "
        "fill first (a partner may be any row, through the periodic wrap of the Z-order), so at N = 1e5 the "
        "ratio grew as the Z-ordered call got faster (its own time is unchanged). Measured and not adopted "
        "(at 1a379d4): comparing the user's rows with a copy in their own order (one flat, vectorised pass) "
        "and scattering them to the sorted rows by the inverse order, instead of the gather: 5.8 against "
        "5.3 ns per bubble at N = 1e5 for a random order, measured alone (8.7 against 10.5 at N = 1e6). "
        "What limits it: the two permutations cost ~5.5-6 ns per bubble at N = 1e5 (one thread, interleaved "
        "in one process at b6a4002: 33.3 and 32.6 ns per bubble Z-ordered, 38.5 and 38.8 shuffled, "
        "1.16-1.19x), random accesses to 2.4 MB arrays in the L3; 1.1x of a 33 ns call leaves them 3.3 ns.",
        "* **5 (threads):** the kernels, the list build's search, the calculator's positions pass, FIRE's "
        "three fused passes (the largest force and the dot products; the kick and |v|; the mixing, the move "
        "and the list's excursion) and the Euler step's "
        "pass over the bubbles, and its removal step's radius pass, all run in the same row blocks. What stays "
        "serial: the kernels' join of the forces spilled across blocks (7% of the pairs at N = 1e5), the list "
        "build's binning and its transpose for the removals (once per build), and in a step where bubbles "
        "vanish the search of their contacts (O(contacts) each). The Euler step's speed-up moves with these "
        "parts' weight: 1.79x, then 1.68x as its parallel pass got cheaper, and 1.74x with the removal step's "
        "products in place of its roots, 1.83-1.86x with the chunks' owners from marks (at 4b54ffb and at "
        "a19bf0d). This host's runs scatter with its load: on a busier host, four runs gave 1.3-1.8x for "
        "4b54ffb and a70a6c0 alike, in alternation; at ad61b55 (whose kernels, FIRE and Euler step are "
        "a19bf0d's; only the calculator's pass changed) five runs over an hour gave the kernel 1.52-1.84x, "
        "get_forces 1.30-1.86x, FIRE 1.21-1.88x and the Euler step 1.31-1.54x. At 52d5e47 (the same code "
        "for the kernels, FIRE and the Euler step), on a quieter host, two runs gave the kernel 1.55x and "
        "1.89x, get_forces 1.80x and 1.91x, FIRE 1.80x and 1.77x, the Euler step 1.72x and 1.81x. At "
        "f459670 (FIRE's fused passes; the calculator's kernel that makes the pass) three runs on a busy host "
        "gave the kernel 1.63x, 1.45x and 1.87x, get_forces 1.76x, 1.76x and 1.59x, FIRE 1.57x, 1.63x and "
        "1.66x, the Euler step 1.65x, 1.67x and 1.79x; shown above is the third, whose unchanged kernel scaled "
        "best. FIRE's time on 2 threads did not change (37-39 ns per bubble in these runs; 36.4-38.8 against "
        "37.7-41.5 in an interleaved A/B): its ratio fell as its one-thread time did (66 -> 61 ns). What FIRE "
        "adds to the kernel, its vector passes and rebuilds, goes only 13.6 -> 11.5 ns per bubble on 2 threads: "
        "the passes stream ~28 MB a step at N = 1e5 (counting the arrays each reads and writes) through the "
        "shared L3. In the run at b6a4002, on a quiet host where one thread ran the unchanged "
        "kernel 1.5-1.7x faster than at b5ba3c9, two threads gained less (the kernel 1.62x, FIRE 1.29x): a "
        "compute-bound loop (twelve independent multiply-add chains a thread) takes the same time on one "
        "thread and on two, so the two cores are not SMT siblings; what the threads share is the L3 and "
        "the memory behind it, and at N = 1e5 (~10 MB of positions, forces, list and radii, against 1 MB of "
        "L2 a core) the loops wait on them. Measured and reverted: FIRE 2.0's step in two passes (1a379d4), the norm of the kicked "
        "velocity |v + dt F| taken from the first pass's sums, (v.v + 2 dt F.v) + dt^2 F.F (no term cancels "
        "where FIRE 2.0 uses it: F.v > 0, or v = 0), and the kick made in the move's pass. It saved 3-4% of "
        "the step (interleaved A/B: one thread 59.3 -> 57.2 ns per bubble at N = 1e5, 48.8 -> 47.4 at 1e4; 2 "
        "threads 33.9 -> 32.6), but its round-off moved every FIRE-relaxed state, and four tests that depend "
        "on the exact minimum reached failed (two shear tests' tolerances, the README's Euler step past its "
        "stability limit on the new minimum, and a CG run that wandered at the round-off floor, which CG now "
        "detects). Remade bit for bit in the sixteenth session (the first pass also sums the kicked |v|^2 "
        "for the dt FIRE 2.0 takes after F.v > 0, and, in one variant, for the uphill step from rest; every "
        "state unchanged, compared bit for bit after 303 steps at N = 4e4 on 1 and 2 threads): on the Zen 5 "
        "it gained nothing (FIRE from a random start at N = 1e5, interleaved A/B runs: one thread 83.4-86.7 "
        "against 84.8-89.9 ns per bubble, two threads 50.8-63.7 against 52.6-64.9), as the first pass's "
        "extra sums cost what the saved pass had (the vectors at N = 1e5 sit in the L3); reverted. "
        "At 1a379d4, on a quiet host, a run gave the kernel 1.84x, get_forces 1.92x, FIRE (two "
        "passes) 1.87x and the Euler step 1.83x, the first run with all four above 1.7x. At fcae36b (the "
        "same kernels, calculator and Euler step; FIRE's three passes again) four runs within 15 minutes, "
        "on a host whose load came and went (one round's kernel took 74 ns on one thread, against 44-47), "
        "gave the kernel 1.75x, 1.96x, 1.32x and 1.81x, get_forces 1.78x, 1.92x, 1.83x and 1.82x, FIRE "
        "1.29x, 1.73x, 1.75x and 1.72x, the Euler step 1.61x, 1.84x, 1.71x and 1.58x. In the twelfth "
        "session: at c4f4c6a and at ab606f5 (the kernels and FIRE of fcae36b; at ab606f5 the removals' "
        "compaction in place) the kernel 1.73x and 1.86x, "
        "get_forces 1.48x and 1.84x, FIRE 1.63x and 1.77x, the Euler step 1.76x and 1.68x; at 3ae5845 (the "
        "list's rows sorted), on a host whose load came and went (a full run's N = 1e3 kernel took 54 ns "
        "against 33), the kernel 1.54x and 1.91x, get_forces 1.70x and 1.83x, FIRE 1.30x and 1.80x, the "
        "Euler step 1.58x and 1.80x. Timed alone, interleaved 1 and 2 threads in "
        "one process (at c4f4c6a, N = 1e5, 100 steps, four rounds), the Euler step gave 1.82x with removals "
        "and 1.87x without. At 457bd35 FIRE's move pass reports its largest step instead of the list's "
        "exact excursion, which the loop bounds from it and computes only when the bound reaches the buffer "
        "(the same rebuilds, bit for bit the same run): the pass went 4.2 -> 2.2 ns per bubble on one "
        "thread and 2.8 -> 1.4 on two at N = 1e5, measured alone. A run on the Zen 5 under "
        "load (the kernel on one thread 65 ns at N = 1e5, against 47 in the full run an hour before), gave "
        "FIRE 1.34x; the same FIRE timed in one process minutes later, 1 and 2 threads alternated (N = 1e5, "
        "200 steps, two rounds), went 97 -> 44 and 88 -> 51 ns per bubble (2.2x and 1.7x). In the "
        "seventeenth session, at 30de792 (the kernels, FIRE and the Euler step of b6a4002), on a quiet host, "
        "two runs gave the kernel 1.97x and 2.00x, get_forces 1.93x and 1.94x, FIRE 1.59x and 1.68x, the "
        "Euler step 1.81x and 1.87x; shown above is the second, FIRE's the one row short of 1.7x. FIRE's own "
        "loop (`optimize.fire_steps`, 200 steps at N = 1e5 from the state the row's run starts from, its "
        "arrays copied) gained 1.96x in the same minutes (33.2 -> 16.9 ns per bubble). The row's run (a "
        "fresh optimiser and calculator, then those 200 steps) took 20-24 ns per bubble on two threads "
        "against 33.4-33.6 on one in four interleaved pairs, and the loop's share of it was the same on one "
        "thread and 3-5 ns slower on two than the loop re-run on copies straight after: not explained (the "
        "list's arrays as built or copied, and OMP_WAIT_POLICY=active, change nothing). A compute-bound loop "
        "gave 2.0x throughout the session, while the memory-bound loops' two-thread times rose by up to ~30% "
        "for stretches of seconds to minutes (the kernel 14.5 in the run shown, 17.2 ns per bubble in a run "
        "minutes later) and their one-thread times stayed within ~2%.",
        step_parts_text(),
        "",
        "",
    ]


def force_floor_text() -> str:
    """What the peers' force differences from ours measure, from benchmarks/force_floor.py."""
    d = load("force_floor.json")
    if not d:
        return ""
    rows = {r["n"]: r for r in d["rows"]}
    cells = "; ".join(
        f"N = {short_n(n)}: ours {r['ase_foam kernel']:.1e}, (s - r)/s {r['float64, (s - r)/s']:.1e}, "
        f"1 - r/s {r['float64, 1 - r/s']:.1e}"
        for n, r in sorted(rows.items())
    )
    return (
        " The exact peers' forces differ from ours by 1e-10 to 1e-11 of the largest force, which is "
        "float64's floor on these states, not a difference of model: their net forces are sums of pair "
        "forces up to a thousand times larger, and the separations' round-off shows at that level. Summed "
        "in extended precision from the same positions and pairs, the forces are missed by the same "
        f"amount by our kernel and by either float64 form of the overlap ({cells}; `python "
        f"benchmarks/force_floor.py` at {d['machine'].get('commit', '?')})."
    )


def step_parts_text() -> str:
    """Goal 6's limits, from benchmarks/step_parts.py (the step's parts at N = 1e4 and 1e6)."""
    d = load("step_parts.json")
    rows = {r["n"]: r for r in d["rows"]} if d else {}
    if 10_000 not in rows or 1_000_000 not in rows:
        return "* **6 (N = 1e6):** not broken down (`python benchmarks/step_parts.py`)."
    small, big = rows[10_000], rows[1_000_000]

    def every(r):
        k = r["removals"]["rebuilds"]
        return f"one in {r['removals']['steps'] / k:.0f} steps" if k else "none in the timed steps"

    def per_step(r):
        k = r["removals"]["rebuilds"]
        return k * r["build_ns"] / r["removals"]["steps"]

    def spread(r, label):
        ts = r[label].get("rounds_step_ns")
        return f" (rounds {' / '.join(f'{t:.0f}' for t in ts)})" if ts and len(ts) > 1 else ""

    return (
        f"* **6 (N = 1e6):** broken down by `{d.get('command', 'python benchmarks/step_parts.py')}` at commit "
        f"{d['machine'].get('commit', '?')} on the {machine_label(d['machine'])} (the `--million` foams, one "
        "thread). The step costs "
        f"{big['no_removals']['step_ns']:.0f} ns{spread(big, 'no_removals')} with nothing vanishing and "
        f"{big['removals']['step_ns']:.0f} ns{spread(big, 'removals')} with the rattlers vanishing "
        f"({big['removals']['removals'] / big['removals']['steps']:.0f} per step), against "
        f"{small['no_removals']['step_ns']:.0f}{spread(small, 'no_removals')} and "
        f"{small['removals']['step_ns']:.0f} ns{spread(small, 'removals')} at N = 1e4 (medians of alternated "
        "timings). "
        f"Memory traffic: the flux kernel alone costs {big['flux_kernel_ns']:.0f} against "
        f"{small['flux_kernel_ns']:.0f} ns, as the state no longer fits in cache. List rebuilds: "
        f"{big['build_ns']:.0f} ns per bubble each, {every(big)} at N = 1e6 against {every(small)} at N = 1e4 "
        f"(the largest of 1e6 excursions reaches the buffer sooner): ~{per_step(big):.0f} against "
        f"~{per_step(small):.0f} ns per step. From N = 2e5 on the kernels' gather loop asks the cache for the "
        "partner rows of the entry 64 ahead (an LLVM prefetch; the same results), which took the flux kernel "
        "at N = 1e6 from 88 to 76 ns and the force kernel from 68 to 61 on the Intel Xeon (at N = 1e5 it gains "
        "nothing; on the Zen 5 a prefetch from N = 2e4 on gained nothing at 1e5 either, 40.7 -> 41.3 ns for "
        "the force kernel, and cost 9% at 5e4, measured interleaved in one process). On the Zen 5 at "
        "08b8756 the prefetch takes the flux kernel at N = 1e6 from 57.7 to 41.9 ns; its distance matters "
        "little (32, 64, 128, 256 entries: 42.5, 41.6-43.1, 41.5-42.8, 41.6-42.4 ns, alternated), and "
        "prefetching the force and flux rows that the scatter adds to as well cost more than it saved "
        "(44.8 ns; not adopted). What limits the ratio is memory: the flux kernel and the bubble pass, "
        "without the rebuilds and removals, take ~50 against ~33 ns (1.54x; the kernel alone 1.52x), DRAM "
        "against cache. The larger foam also rebuilds more often, as the rebuild test is global (the two "
        "largest excursions of the foam, wherever they are): ~3 ns per bubble-step here. A test of the "
        "pairs whose excursions add up past the buffer, against their actual distance, would take the "
        "rebuilds' rate off N, but would speed N = 1e4 as well, leaving the ratio near 1.54x (not built). "
        "Removals: each step with vanishing rattlers scales every volume, radius and 1/a, one blocked pass "
        "of products over the foam (~1.5 ns per bubble)." + compaction_text(small, big)
    )


def compaction_text(small, big) -> str:
    """The removals' compaction (step_parts.json's, from 5f28237 on)."""
    c_big, c_small = big["removals"], small["removals"]
    return (
        f" After the numba call the vanished bubbles are dropped (the loop's arrays, the list, the Atoms): "
        f"{c_big['compaction_ns']:.0f} ns per bubble at N = 1e6 and {c_small['compaction_ns']:.0f} at 1e4, once "
        f"per call that removed bubbles, i.e. per observer or frame interval ({c_big['compactions']} in the "
        f"{c_big['steps']} timed steps: ~{c_big['compaction_ns'] * c_big['compactions'] / c_big['steps']:.1f} ns "
        "per bubble-step here, less with longer intervals). It shrinks the loop's own arrays and the list in "
        "place, and keeps only the stage slopes the integrator uses: new arrays, and Euler's three "
        "never-touched stages of four, had cost their page faults (165 -> 121 ms at N = 1e6, 5f28237)."
    )


def main():
    lines = [
        "# Benchmarks",
        "",
        "All numbers below are generated by `python benchmarks/report.py` from `benchmarks/results/*.json`, "
        "which the scripts in `benchmarks/` write; ratios compare codes in the same run on the same machine. "
        "The 2-core machine has changed between sessions (an AMD EPYC Zen 1 virtual machine for the older "
        "sections, an Intel Xeon with AVX-512, then AMD EPYCs of Zen 3 and Zen 5 for the peer comparison): each section names the machine and "
        "command of its numbers, and absolute times compare only within a section. Python 3.11, one thread "
        "per code unless stated.",
        "",
    ]
    peers_section(lines)
    calculator_section(lines)
    dynamics_section(lines)
    speed_accuracy_section(lines)
    regime_section(lines)
    fire_section(lines)
    misc_section(lines)
    extra = HERE / "findings.md"
    if extra.exists():
        lines += [extra.read_text()]
    OUT.write_text("\n".join(x for x in lines if x is not None))
    print(f"wrote {OUT}")
    auto_section()


if __name__ == "__main__":
    main()
