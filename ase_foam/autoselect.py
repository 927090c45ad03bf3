"""``integrator="auto"``: the cheapest integrator that the measurements say meets an accuracy target.

The rules are not guessed: ``benchmarks/speed_accuracy.py`` runs every
integrator at several steps or tolerances for xi = 1e-4 .. 1e-1 from the same
relaxed foams and records, per (xi, method, dt or rtol), the wall time per
unit of simulated time, the short-horizon trajectory error (RMS distance to a
converged reference, in mean radii) and the relative errors of the long-run
observables (mean U/N, strain MSD at lag 1, fraction of large energy drops)
against the paper's Euler. That table ships as
``ase_foam/data/integrator_rules.json``; docs/integrators.md charts it.

:func:`choose_integrator` takes the measurements at the xi nearest (in log)
to the requested one (records of several sizes compare by cost per bubble:
``benchmarks/regime_speed.py rules`` adds N = 1000 records judged on 4-seed
statistics), keeps the runs that were stable, whose long-run
observables agree with the paper's Euler within the seed-to-seed error bars,
and whose errors are all below ``rtol``, and returns the cheapest. If none
qualifies it returns the paper's choice (explicit Euler, dt = xi/10 or
0.001), and says so.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

RULES_FILE = Path(__file__).parent / "data" / "integrator_rules.json"


@dataclass(frozen=True)
class Choice:
    method: str
    dt: float | None
    rtol: float | None
    reason: str


def paper_dt(xi: float) -> float:
    return xi / 10 if xi <= 0.01 else 1e-3


@lru_cache(maxsize=1)
def load_rules(path: str | None = None) -> dict:
    p = Path(path) if path else RULES_FILE
    if not p.exists():
        return {"rules": []}
    return json.loads(p.read_text())


def choose_integrator(
    xi: float, n: int, rtol: float = 1e-3, rules: dict | None = None, methods: tuple[str, ...] | None = None
) -> Choice:
    """Pick (method, dt, rtol) for damping ``xi``, ``n`` bubbles and accuracy target ``rtol``.

    ``methods`` restricts the candidates (RipeningDynamics itself cannot be
    "implicit", which is :class:`~ase_foam.quasistatic.ImplicitRipening`; use
    :func:`ase_foam.dynamics.make_ripening` to let "auto" choose it). For
    "implicit" the record's ``rtol`` is its ``atol``.
    """
    if not (xi > 0 and math.isfinite(xi)):
        raise ValueError(f"xi={xi!r}: integrator='auto' needs a finite xi > 0")
    if not (0 < rtol < 1):
        raise ValueError(f"rtol={rtol!r}: the accuracy target must lie in (0, 1)")
    table = (rules or load_rules())["rules"]
    fallback = Choice(
        "euler", paper_dt(xi), None, "no measurement meets the target: the paper's explicit Euler at dt = xi/10"
    )
    if not table:
        return Choice("euler", paper_dt(xi), None, "no speed-accuracy measurements installed: the paper's Euler")
    xis = sorted({r["xi"] for r in table})
    near = min(xis, key=lambda x: abs(math.log10(x) - math.log10(xi)))
    # records measured at several sizes compare by cost per bubble (every method's cost is linear in N)
    size = (rules or load_rules()).get("n", 1000)
    candidates = []
    for r in table:
        if r["xi"] != near or not r.get("stable") or not r.get("within_error_bars"):
            continue
        if methods is not None and r["method"] not in methods:
            continue
        errors = [e for e in (r.get("short_horizon"), r.get("statistics_error")) if e is not None]
        if not errors or max(errors) > rtol:
            continue
        cost = r.get("wall_per_time") or r.get("evals_per_time")
        candidates.append((cost / r.get("n", size) if cost else cost, r))
    if not candidates:
        return fallback
    cost, best = min(candidates, key=lambda c: c[0])
    dt = best["dt_over_paper"] * paper_dt(xi) if best.get("dt_over_paper") else None
    n_best = best.get("n", size)
    base = [
        r
        for r in table
        if r["xi"] == near and r["method"] == "euler" and r.get("dt_over_paper") == 1.0 and r.get("n", size) == n_best
    ]
    speedup = ""
    if base and cost:
        cost = best.get("wall_per_time") or best.get("evals_per_time")
        ref_cost = base[0].get("wall_per_time") or base[0].get("evals_per_time")
        speedup = f", {ref_cost / cost:.1f}x cheaper than the paper's Euler"
    worst = max(e for e in (best.get("short_horizon"), best.get("statistics_error")) if e is not None)
    reason = (
        f"measured at xi = {near:g} (N = {n_best}): errors <= {worst:.2g} "
        f"(target rtol = {rtol:g}) and long-run observables within the seed error bars{speedup}"
    )
    return Choice(best["method"], dt, best.get("rtol"), reason)
