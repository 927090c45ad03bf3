"""Cost of the ripening dynamics: ns per bubble-step, and simulated time per wall-clock hour.

Usage::

    python benchmarks/dynamics_speed.py            # N = 1e3 and 1e4, all integrators
    python benchmarks/dynamics_speed.py --quick    # N = 1e3 only, shorter timings

Part 1: the explicit Euler inner loop (forces, fluxes, update, neighbour
bookkeeping, removals) at xi = 1e-3, dt = xi/10, N = 1e3 and 1e4, one thread,
in ns per bubble per step, with and without per-bubble stresses every step
("model no more than a scene needs": frames normally ask for them only every
1/dt steps). Part 2: the paper's set-up (N = 1000, phi = 0.75, relaxed
Weibull foam) at xi = 1e-4 .. 1e-1, simulated time per wall-clock hour for
each integrator at the step it would be used with: the paper's dt for the
explicit fixed-step methods, rtol = 1e-3 for bs23, 10x the paper's dt for the
linearly implicit ones (their accuracy is the speed-accuracy benchmark's job).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, single_thread, write_json  # noqa: E402

single_thread()


def relaxed(n: int, seed: int = 0):
    from ase_foam.protocols import relaxed_foam

    atoms, res = relaxed_foam(n, seed=seed)
    return atoms


def euler_cost(atoms, xi: float, steps: int, stresses_every_step: bool = False) -> float:
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics

    a = atoms.copy()
    a.calc = BubbleCalculator()
    dyn = RipeningDynamics(a, xi=xi, integrator="euler")
    if stresses_every_step:
        dyn.attach(lambda: a.get_stresses(), interval=1)
    dyn.run(10)  # compile + warm
    n = len(a)
    t0 = time.perf_counter()
    dyn.run(steps)
    wall = time.perf_counter() - t0
    return 1e9 * wall / (steps * n)


def throughput(atoms, xi: float, method: str, wall_budget: float) -> dict:
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics, default_dt

    a = atoms.copy()
    a.calc = BubbleCalculator()
    dt = default_dt(xi) * (10 if method in ("ros1", "ros2") else 1)
    kwargs = dict(xi=xi, integrator=method, dt=dt, stability="ignore")
    if method == "bs23":
        kwargs.update(rtol=1e-3)
    dyn = RipeningDynamics(a, **kwargs)
    dyn.run(5)
    t_sim0, evals0 = dyn.get_time(), dyn.n_force_evaluations
    t0 = time.perf_counter()
    chunk = 50
    while time.perf_counter() - t0 < wall_budget and not dyn.terminated:
        dyn.run(chunk)
        chunk = min(chunk * 2, 200_000)
    wall = time.perf_counter() - t0
    sim = dyn.get_time() - t_sim0
    return {
        "xi": xi,
        "method": method,
        "dt": dt if method != "bs23" else None,
        "rtol": 1e-3 if method == "bs23" else None,
        "wall_s": wall,
        "simulated_time": sim,
        "simulated_time_per_hour": sim / wall * 3600,
        "force_evaluations_per_time_unit": (dyn.n_force_evaluations - evals0) / sim if sim > 0 else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    sizes = [1000] if args.quick else [1000, 10_000]
    budget = 3.0 if args.quick else 10.0

    foams = {n: relaxed(n) for n in sizes}
    part1 = []
    for n in sizes:
        steps = 2000 if n <= 1000 else 400
        row = {
            "n": n,
            "xi": 1e-3,
            "ns_per_bubble_step": euler_cost(foams[n], 1e-3, steps),
            "ns_per_bubble_step_with_stresses_every_step": euler_cost(foams[n], 1e-3, steps // 4, True),
        }
        print(row, flush=True)
        part1.append(row)
    part2 = []
    for xi in (1e-4, 1e-3, 1e-2, 1e-1):
        for method in ("euler", "heun", "rk4", "bs23", "ros1", "ros2"):
            r = throughput(foams[1000], xi, method, budget)
            print(f"xi={xi:g} {method:>5}: {r['simulated_time_per_hour']:10.1f} time units / hour", flush=True)
            part2.append(r)
    payload = {
        "command": "python benchmarks/dynamics_speed.py" + (" --quick" if args.quick else ""),
        "machine": machine(),
        "euler_inner_loop": part1,
        "throughput_n1000": part2,
    }
    print("wrote", write_json("dynamics_speed.json", payload))


if __name__ == "__main__":
    main()
