"""FIRE from random positions to the minimum: ase_foam's fast path against ase.optimize.FIRE and JAX-MD.

Usage::

    python benchmarks/fire_speed.py            # N = 1e3 (10 seeds) and 1e4 (2 seeds); U_IS check at N = 250
    python benchmarks/fire_speed.py --quick

3D, phi = 0.75, Weibull radii, uniformly random starts, fmax = 1e-10, all
FIRE parameters equal (dt = 0.1, dt_max = 1.0, N_min = 5, f_inc = 1.1,
f_dec = 0.5, alpha_start = 0.1, f_alpha = 0.99; the original FIRE, which is
what ase.optimize.FIRE and JAX-MD implement; ASE's whole-step cap is lifted).

* speed: wall time per FIRE step of each code on the same starting states
  (peers timed over a fixed number of steps, ase_foam to convergence), and
  ase_foam's full relaxations (steps, wall time, U/N);
* agreement: at N = 250 all three relax the same 10 random starts to
  convergence; their U_IS/N samples are compared with two-sample
  Kolmogorov-Smirnov tests (two float paths drift apart by round-off, so
  the minima are compared as distributions, and per start: how often all
  three land in the same basin).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, single_thread, write_json  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

PARAMS = dict(dt=0.1, dt_max=1.0, n_min=5, f_inc=1.1, f_dec=0.5, alpha_start=0.1, f_alpha=0.99)
FMAX = 1e-10


def start(n: int, seed: int):
    from ase_foam import BubbleCalculator, random_foam

    atoms = random_foam(n, seed=seed)
    atoms.calc = BubbleCalculator()
    return atoms


def ours(atoms, steps=10_000_000) -> dict:
    from ase_foam.optimize import FIRE

    opt = FIRE(atoms, variant="fire", **{k: v for k, v in PARAMS.items()})
    t0 = time.perf_counter()
    opt.run(fmax=FMAX, steps=steps)
    wall = time.perf_counter() - t0
    return {
        "steps": opt.nsteps,
        "wall_s": wall,
        "s_per_step": wall / max(opt.nsteps, 1),
        "reason": opt.stop_reason,
        "U_per_bubble": atoms.get_potential_energy() / len(atoms),
    }


def ase_fire(atoms, steps) -> dict:
    from ase.optimize import FIRE as AseFIRE

    opt = AseFIRE(
        atoms,
        dt=PARAMS["dt"],
        dtmax=PARAMS["dt_max"],
        Nmin=PARAMS["n_min"],
        finc=PARAMS["f_inc"],
        fdec=PARAMS["f_dec"],
        astart=PARAMS["alpha_start"],
        fa=PARAMS["f_alpha"],
        maxstep=1e9,
        logfile=None,
    )
    t0 = time.perf_counter()
    converged = opt.run(fmax=FMAX, steps=steps)
    wall = time.perf_counter() - t0
    return {
        "steps": opt.nsteps,
        "wall_s": wall,
        "s_per_step": wall / max(opt.nsteps, 1),
        "converged": bool(converged),
        "U_per_bubble": atoms.get_potential_energy() / len(atoms),
    }


def jax_fire(atoms, steps, chunk=500) -> dict | None:
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, minimize, partition, space
    except ImportError:
        return None
    L = float(atoms.cell.lengths()[0])
    displacement, shift = space.periodic(L)
    sigma = jnp.asarray(2.0 * atoms.arrays["radii"], dtype=jnp.float64)
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        displacement,
        L,
        sigma=sigma,
        alpha=2.0,
        dr_threshold=0.3 * float(np.mean(atoms.arrays["radii"])),
        format=partition.Dense,
    )
    init_fn, apply_fn = minimize.fire_descent(
        energy_fn,
        shift,
        dt_start=PARAMS["dt"],
        dt_max=PARAMS["dt_max"],
        n_min=PARAMS["n_min"],
        f_inc=PARAMS["f_inc"],
        f_dec=PARAMS["f_dec"],
        alpha_start=PARAMS["alpha_start"],
        f_alpha=PARAMS["f_alpha"],
    )
    R = jnp.asarray(atoms.positions % L, dtype=jnp.float64)
    nbrs = neighbor_fn.allocate(R)
    force_fn = jax.jit(lambda r, nb: -jax.grad(energy_fn)(r, neighbor=nb))

    def body(_, carry):
        st, nb = carry
        st = apply_fn(st, neighbor=nb)
        nb = nb.update(st.position)
        return st, nb

    @jax.jit
    def run_chunk(st, nb):
        return jax.lax.fori_loop(0, chunk, body, (st, nb))

    state = init_fn(R, neighbor=nbrs)
    done, t_compile, extra, overflows = 0, None, 0, 0
    t0 = time.perf_counter()
    while done < steps:
        new_state, new_nbrs = run_chunk(state, nbrs)
        new_state.position.block_until_ready()
        if t_compile is None:
            t_compile = time.perf_counter() - t0
            t0 = time.perf_counter()
        if bool(new_nbrs.did_buffer_overflow):
            # results would be silently wrong: redo the chunk with more room. The room must grow:
            # a list sized for the chunk's start can overflow again as the packing relaxes. The
            # new shape costs a recompilation, timed as compilation, not as steps.
            overflows += 1
            extra = max(16, 2 * extra)
            nbrs = neighbor_fn.allocate(state.position, extra_capacity=extra)
            t_compile = None
            t0 = time.perf_counter()
            continue
        state, nbrs = new_state, new_nbrs
        done += chunk
        f = np.asarray(force_fn(state.position, nbrs))
        if np.linalg.norm(f, axis=1).max() < FMAX:
            break
    wall = time.perf_counter() - t0
    e = float(energy_fn(state.position, neighbor=nbrs))
    return {
        "steps": done,
        "wall_s": wall,
        "s_per_step": wall / max(done - 0, 1),
        "compile_s": t_compile,
        "U_per_bubble": e / len(atoms),
        "max_force": float(np.linalg.norm(f, axis=1).max()),
        "list_entries_per_bubble": int(nbrs.idx.shape[1]),
        "list_overflows": overflows,
    }


PARTIAL = Path(__file__).parent / "results" / "fire_speed_partial.jsonl"


def cached(key: str, fn):
    """One measurement, kept in a JSON-lines file so that a killed run resumes where it stopped."""
    if PARTIAL.exists():
        for line in PARTIAL.read_text().splitlines():
            rec = json.loads(line)
            if rec["key"] == key:
                return rec["value"]
    value = fn()
    PARTIAL.parent.mkdir(parents=True, exist_ok=True)
    with PARTIAL.open("a") as fh:
        fh.write(json.dumps({"key": key, "value": value}, default=float) + "\n")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-jax", action="store_true")
    args = parser.parse_args()
    seeds = {1000: range(3 if args.quick else 10), 10_000: range(0 if args.quick else 2)}
    speed = []
    for n, ss in seeds.items():
        for s in ss:
            r = dict(cached(f"ours/{n}/{s}", lambda n=n, s=s: ours(start(n, s))))
            r.update(code="ase_foam", n=n, seed=s)
            print(r, flush=True)
            speed.append(r)
        if not list(ss):
            continue
        peer_steps = 2000 if n == 1000 else 300
        r = dict(cached(f"ase/{n}/0", lambda n=n, k=peer_steps: ase_fire(start(n, 0), k)))
        r.update(code="ase.optimize.FIRE", n=n, seed=0)
        print(r, flush=True)
        speed.append(r)
        if not args.no_jax:
            # at N = 1e4 a JAX-MD step from a random start costs seconds (every step rebuilds its
            # dense list): 100 steps in chunks of 50 time it well enough
            k, chunk = (peer_steps, 500) if n == 1000 else (100, 50)
            r = cached(f"jax/{n}/0", lambda n=n, k=k, c=chunk: jax_fire(start(n, 0), k, chunk=c))
            if r:
                r = dict(r)
                r.update(code="jax_md.fire_descent", n=n, seed=0)
                print(r, flush=True)
                speed.append(r)
    # agreement of the minima, N = 250
    from scipy.stats import ks_2samp

    agree = {"ase_foam": [], "ase": [], "jax_md": []}
    jax_reached = []
    for s in range(4 if args.quick else 10):
        agree["ase_foam"].append(cached(f"ours/250/{100 + s}", lambda s=s: ours(start(250, 100 + s)))["U_per_bubble"])
        agree["ase"].append(
            cached(f"ase/250/{100 + s}", lambda s=s: ase_fire(start(250, 100 + s), 400_000))["U_per_bubble"]
        )
        if not args.no_jax:
            # JAX-MD's fire_descent with these parameters creeps towards fmax = 1e-10 far more slowly
            # than the other two (an uncapped start ran over 10 minutes, against ~8,000 steps for ours
            # and ASE's), so it is capped and its final max |F| is kept for the report.
            r = cached(f"jax/250/{100 + s}", lambda s=s: jax_fire(start(250, 100 + s), 30_000))
            if r:
                agree["jax_md"].append(r["U_per_bubble"])
                jax_reached.append({"steps": r["steps"], "max_force": r["max_force"]})
        print({k: v[-1] for k, v in agree.items() if v}, flush=True)
    tests = {}
    for a, b in (("ase_foam", "ase"), ("ase_foam", "jax_md"), ("ase", "jax_md")):
        if agree[a] and agree[b]:
            tests[f"{a} vs {b}"] = {
                "ks_pvalue": float(ks_2samp(agree[a], agree[b]).pvalue),
                "same_basin_fraction": float(np.mean(np.isclose(agree[a], agree[b], rtol=1e-6))),
            }
    payload = {
        "command": "python benchmarks/fire_speed.py" + (" --quick" if args.quick else ""),
        "machine": machine(),
        "params": PARAMS,
        "fmax": FMAX,
        "speed": speed,
        "U_IS_per_bubble": agree,
        "agreement": tests,
        "jax_md_reached": jax_reached,
    }
    print(tests)
    print("wrote", write_json("fire_speed.json", payload))
    PARTIAL.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
