"""What one ripening Euler step costs, by part, at N = 1e4 and N = 1e6 (goal 6 of the speed issue).

Usage::

    python benchmarks/step_parts.py                  # N = 1e4 and 1e6 (~10 min, ~1.2 GB)
    python benchmarks/step_parts.py --sizes 10000    # a quick look

For each N, on the foam of ``peers.py --million`` (``random_foam``, phi =
0.75, relaxed by 300 FIRE steps, cached in benchmarks/_runs/million_states/),
one thread:

* the whole Euler step (dt = xi / 10, xi = 1e-3; steps 5-105; the median of ``--rounds`` alternated
  timings) with ripening but nothing
  vanishing (alpha = 1e-12) and with the rattlers vanishing (alpha = 0.05),
  ns per bubble-step, and the rebuilds and removals in the timed steps;
* the flux kernel alone (:func:`ase_foam.kernels.forces_flux`, list reused, the dynamics' skin 0.1);
* one list build (:func:`ase_foam.neighbors.build_half_list`), ns per bubble;
* the removals' compaction (``RipeningDynamics._compact``, once per numba
  call that removed bubbles: once per observer or frame interval), ns per
  bubble each.

The step less the kernel is the bubble pass, the rebuilds (their count times
the build) and the removals. Writes benchmarks/results/step_parts.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from common import machine, single_thread, write_json

single_thread()  # before numba is imported
import numpy as np  # noqa: E402

HERE = Path(__file__).parent
STATES = HERE / "_runs" / "million_states"
STEPS = 100  # the same window of steps at every size: a fresh foam's early steps move fastest (peers.MILLION_STEPS)


def relaxed(n: int):
    from ase_foam import io as fio
    from ase_foam import random_foam
    from ase_foam.protocols import relax

    path = STATES / f"relaxed_{n}.traj"
    if path.exists():
        return fio.read(path)
    atoms = random_foam(n, phi=0.75, dim=3, seed=0)
    relax(atoms, fmax=1e-3, steps=300)  # off the worst overlaps of a random start
    atoms.calc = None
    STATES.mkdir(parents=True, exist_ok=True)
    fio.write(path, atoms)
    return atoms


def parts(n: int, rounds: int = 3) -> dict:
    from ase_foam import kernels
    from ase_foam.geometry import box_of
    from ase_foam.neighbors import VerletList

    atoms = relaxed(n)
    box = box_of(atoms)
    pos = np.ascontiguousarray(atoms.positions)
    radii = atoms.arrays["radii"].copy()
    nl = VerletList(skin=0.1)  # the dynamics' default
    nl.build(pos, radii, box)
    f, q, st = np.zeros((n, 3)), np.zeros(n), np.full(2, -1, dtype=np.int64)
    args = (pos, radii, 1.0 / radii, box.H, box.Hinv, box.ortho, 3, nl.offsets, nl.partners, 1.0, f, q, st, 1.0)
    kernels.forces_flux(*args)
    reps = max(3, int(1e7 // n))
    t0 = time.perf_counter()
    for _ in range(reps):
        kernels.forces_flux(*args)
    kernel_ns = (time.perf_counter() - t0) / reps * 1e9 / n
    builds = []
    for _ in range(3):
        t0 = time.perf_counter()
        nl.build(pos, radii, box)
        builds.append((time.perf_counter() - t0) * 1e9 / n)
    out = {"n": n, "flux_kernel_ns": kernel_ns, "build_ns": min(builds)}
    for label in ("no_removals", "removals"):
        out[label] = {"rounds": []}
    for _ in range(rounds):  # the two variants alternated: this host's load comes and goes
        for label, alpha in (("no_removals", 1e-12), ("removals", 0.05)):
            out[label]["rounds"].append(timed_steps(atoms, alpha))
    for label in ("no_removals", "removals"):
        runs = out[label]["rounds"]
        median = sorted(runs, key=lambda r: r["step_ns"])[len(runs) // 2]  # one round's counts with its time
        out[label] = {**median, "rounds_step_ns": [r["step_ns"] for r in runs]}
    return out


def timed_steps(atoms, alpha: float, steps: int = STEPS) -> dict:
    """One timing of ``steps`` Euler steps (after 5 untimed) from ``atoms``, with its rebuilds, removals and
    the removals' compaction (Python, after the numba call, once per call that removed bubbles)."""
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics

    n = len(atoms)
    a = atoms.copy()
    a.calc = BubbleCalculator()
    dyn = RipeningDynamics(a, xi=1e-3, integrator="euler", ripening=True, alpha=alpha, stability="ignore")
    dyn.run(5)
    b0, r0 = dyn.n_rebuilds, len(dyn.removals)
    compact, spent = dyn._compact, []

    def timed(*args):
        t = time.perf_counter()
        compact(*args)
        spent.append(time.perf_counter() - t)

    dyn._compact = timed
    t0 = time.perf_counter()
    dyn.run(steps)
    return {
        "step_ns": (time.perf_counter() - t0) / steps * 1e9 / n,
        "steps": steps,
        "rebuilds": dyn.n_rebuilds - b0,
        "removals": len(dyn.removals) - r0,
        "compactions": len(spent),
        "compaction_ns": 1e9 * sum(spent) / max(len(spent), 1) / n,  # per bubble, each
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 1_000_000])
    parser.add_argument("--rounds", type=int, default=3, help="alternated timings of each step variant")
    args = parser.parse_args()
    rows = []
    for n in args.sizes:
        rows.append(parts(n, args.rounds))
        print(json.dumps(rows[-1]), flush=True)
    cmd = "python benchmarks/step_parts.py" + (
        "" if args.sizes == [10_000, 1_000_000] else f" --sizes {' '.join(map(str, args.sizes))}"
    )
    print(f"wrote {write_json('step_parts.json', {'machine': machine(), 'command': cmd, 'rows': rows})}")


if __name__ == "__main__":
    main()
