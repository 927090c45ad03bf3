"""Per-call cost of energy + forces: ase_foam against ASE-only and JAX-MD (CPU).

Usage::

    python benchmarks/calculator_speed.py                 # N = 1e3 .. 1e6
    python benchmarks/calculator_speed.py --sizes 1000 10000 --no-jax

Systems: 3D, phi = 0.75, Weibull radii (k = 1.75, lambda = 0.73), uniformly
random positions (unrelaxed: relaxing 1e6 bubbles is a benchmark of its own;
a random packing has slightly *more* list entries per bubble than a relaxed
one, see docs/benchmarks.md), bubbles numbered along a Z-order curve as
``random_foam`` does. Single thread. Rows:

* ``kernel``: the numba pass with the list reused (what FIRE and the dynamics
  call every step);
* ``kernel+rebuild``: the same with a fresh cell-list build each call;
* ``calculator``: ``atoms.get_forces()`` through ASE after a tiny move (ASE's
  own bookkeeping, validation and Atoms copy included);
* ``ase_only``: ``ase.neighborlist.neighbor_list`` with per-atom cutoffs equal
  to the radii plus numpy forces, what an ASE user would write;
* ``jax_md``: ``jax_md.energy.soft_sphere_neighbor_list`` (alpha = 2, sigma =
  a_i + a_j via diameters, float64, Dense format, jit-compiled energy and
  grad), list reused.
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import DOCS_IMG, cost_chart, machine, single_thread, time_call, write_json  # noqa: E402

single_thread()

import numpy as np  # noqa: E402


def _foam(n: int, seed: int = 0):
    from ase_foam import random_foam

    return random_foam(n, phi=0.75, dim=3, seed=seed)


def bench_ase_foam(n: int) -> list[dict]:
    from ase_foam import BubbleCalculator, kernels
    from ase_foam.geometry import box_of
    from ase_foam.neighbors import VerletList

    atoms = _foam(n)
    pos = atoms.positions.copy()
    rad = atoms.arrays["radii"].copy()
    box = box_of(atoms)
    nl = VerletList()
    nl.build(pos, rad, box)
    forces = np.zeros((n, 3))
    status = np.full(2, -1, dtype=np.int64)

    def kernel():
        kernels.energy_forces(pos, rad, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, forces, status)

    def rebuild():
        nl.build(pos, rad, box)
        kernel()

    t_kernel = time_call(kernel, min_time=1.0)
    t_rebuild = time_call(rebuild, min_time=1.0)
    atoms.calc = BubbleCalculator()
    atoms.get_forces()
    rng = np.random.default_rng(0)
    kicks = 1e-9 * rng.standard_normal((8, n, 3))
    k = [0]

    def calculator():
        atoms.positions += kicks[k[0] % 8]
        k[0] += 1
        atoms.get_forces()

    t_calc = time_call(calculator, min_time=1.0)
    entries = nl.n_pairs / n
    base = {"code": "ase_foam", "n": n, "list_entries_per_bubble": entries}
    return [
        base | {"row": "kernel", "s_per_call": t_kernel},
        base | {"row": "kernel+rebuild", "s_per_call": t_rebuild},
        base | {"row": "calculator", "s_per_call": t_calc},
    ]


def bench_ase_only(n: int) -> dict:
    from ase.neighborlist import neighbor_list

    atoms = _foam(n)
    a = atoms.arrays["radii"]

    def forces():
        i, j, d, D = neighbor_list("ijdD", atoms, a)  # pairs with d < a_i + a_j, both directions
        s = a[i] + a[j]
        ov = 1.0 - d / s
        energy = 0.25 * np.sum(ov * ov)  # each pair twice
        f = (ov / (s * d))[:, None] * D  # force on j from i, along D = r_j - r_i
        out = np.zeros((n, 3))
        np.add.at(out, j, f)
        return energy, out

    t = time_call(forces, min_time=1.0, min_reps=2)
    return {"code": "ase_only", "row": "ase_only", "n": n, "s_per_call": t}


def bench_jax_md(n: int) -> dict | None:
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, partition, space
    except ImportError:
        return None
    atoms = _foam(n)
    L = float(atoms.cell.lengths()[0])
    displacement, _ = space.periodic(L)
    sigma = jnp.asarray(2.0 * atoms.arrays["radii"], dtype=jnp.float64)  # (s_i + s_j)/2 = a_i + a_j
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        displacement,
        L,
        sigma=sigma,
        alpha=2.0,
        dr_threshold=0.3 * float(np.mean(atoms.arrays["radii"])),
        format=partition.Dense,
    )
    pos = jnp.asarray(atoms.positions % L, dtype=jnp.float64)
    nbrs = neighbor_fn.allocate(pos)
    value_and_grad = jax.jit(jax.value_and_grad(energy_fn))

    def call():
        e, g = value_and_grad(pos, nbrs)
        g.block_until_ready()

    t = time_call(call, min_time=1.0)
    return {
        "code": "jax_md",
        "row": "jax_md",
        "n": n,
        "s_per_call": t,
        "list_entries_per_bubble": float(nbrs.idx.shape[1]),
        "overflow": bool(nbrs.did_buffer_overflow),
    }


def peak_memory_subprocess(n: int) -> float:
    """Peak RSS (MB) of a fresh process that builds the list and computes forces at N."""
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss of the parent across exec
    code = (
        "from ase_foam import random_foam, BubbleCalculator\n"
        f"a = random_foam({n}, seed=0)\n"
        "a.calc = BubbleCalculator()\n"
        "a.get_forces()\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
        "print(int(hwm.split()[1]) / 1024)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def chart(rows: list[dict], path: Path) -> None:
    styles = {
        "kernel": ("ase_foam kernel (list reused)", "C0", "o-"),
        "kernel+rebuild": ("ase_foam kernel + rebuild", "C0", "s--"),
        "calculator": ("ase_foam via ASE Calculator", "C2", "^-"),
        "ase_only": ("ASE neighbor_list + numpy", "C3", "v-"),
        "jax_md": ("JAX-MD (CPU, float64)", "C1", "D-"),
    }

    def target(ax):
        ax.axhline(30, color="grey", lw=0.8, ls=":")
        ax.text(1.1e3, 33, "target 30 ns", color="grey", fontsize=8)

    cost_chart(
        rows, "row", styles, path, "ns per bubble per energy+forces call",
        "Energy + forces, 3D, phi = 0.75, one thread", decorate=target,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--ase-max", type=int, default=10_000, help="largest N for the ASE-only peer")
    parser.add_argument("--jax-max", type=int, default=10_000, help="largest N for JAX-MD")
    parser.add_argument("--no-jax", action="store_true")
    args = parser.parse_args()

    rows: list[dict] = []
    for n in args.sizes:
        t0 = time.time()
        rows += bench_ase_foam(n)
        if n <= args.ase_max:
            rows.append(bench_ase_only(n))
        if not args.no_jax and n <= args.jax_max:
            r = bench_jax_md(n)
            if r:
                rows.append(r)
        gc.collect()
        print(f"N={n}: done in {time.time() - t0:.0f} s", flush=True)
    for r in rows:
        r["ns_per_bubble"] = 1e9 * r["s_per_call"] / r["n"]
    kernel = {r["n"]: r["s_per_call"] for r in rows if r["row"] == "kernel"}
    for r in rows:
        r["ratio_to_kernel"] = r["s_per_call"] / kernel[r["n"]]
    memory = {n: peak_memory_subprocess(n) for n in args.sizes if n >= 100_000}
    payload = {
        "command": "python benchmarks/calculator_speed.py " + " ".join(sys.argv[1:]),
        "machine": machine(),
        "rows": rows,
        "peak_rss_mb": memory,
    }
    path = write_json("calculator_speed.json", payload)
    chart(rows, DOCS_IMG / "calculator_speed.png")
    print(json.dumps(payload["peak_rss_mb"]))
    for r in rows:
        print(f"{r['row']:>15} N={r['n']:>8}  {r['ns_per_bubble']:10.1f} ns/bubble  x{r['ratio_to_kernel']:8.1f}")
    print("wrote", path)


if __name__ == "__main__":
    main()
