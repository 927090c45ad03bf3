"""Which space-filling curve to number the bubbles along: Z-order (Morton) against Hilbert.

Usage::

    python benchmarks/curve_order.py                        # N = 1e3, 1e4, 1e5 and the step at 1e6 (~4 min)
    python benchmarks/curve_order.py --sizes 1000 10000     # a quick look, no N = 1e6

The same relaxed foams as ``peers.py`` (``random_foam``, phi = 0.75, 3D),
each numbered both ways (the same state, bit for bit: only the row order
differs), one thread. In each of ``--rounds`` rounds the two orders follow
each other for each measure, and the medians are reported:

* the force kernel with the list reused (``kernels.energy_forces``) and
  ``atoms.get_forces()`` on a new state per call (``peers.AseFoam``), ns per bubble;
* the ripening Euler step of ``peers.ripening_window`` (xi = 1e-3, alpha =
  0.05, 100 steps after 5), ns per bubble-step; at N = 1e6 on the
  ``--million`` foam of ``step_parts.py``.

A Z curve jumps at every level's boundary of its grid, a Hilbert curve goes
from each cell to a neighbouring one (HOOMD-blue sorts its particles along
one), so more of a bubble's partners might sit near it in the arrays.
Measured on the quiet Zen 5 (docs/benchmarks.md): the same cost, 0.98-1.00x
for every measure and size, so the package keeps its Z-order
(``ase_foam.build.morton_order``); the curve lives here. Writes
benchmarks/results/curve_order.json.
"""

from __future__ import annotations

import argparse
import sys

from common import machine, single_thread, write_json

single_thread()  # before numba is imported
import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True, inline="always")
def _hilbert_undo(x0, xi, q, low):
    """One axis's step of Skilling's inverse undo, without a branch: (x0, xi) after it."""
    on = -((xi >> q) & 1)  # all ones where bit q of xi is set
    t = (x0 ^ xi) & low & ~on
    return x0 ^ (low & on) ^ t, xi ^ t


@njit(cache=True, nogil=True)
def _hilbert_keys(grid, dim, bits, keys):
    """Each row's index along the Hilbert curve through a 2^bits grid (Skilling's transpose, AIP Conf. Proc. 707, 2004)."""
    for p in range(grid.shape[0]):
        x0 = grid[p, 0]
        x1 = grid[p, 1]
        x2 = grid[p, 2] if dim == 3 else np.int64(0)
        for q in range(bits - 1, 0, -1):  # undo the excess work of the axes' Gray code, from the top bit down
            low = (np.int64(1) << q) - 1
            x0 ^= low & -((x0 >> q) & 1)
            x0, x1 = _hilbert_undo(x0, x1, q, low)
            if dim == 3:
                x0, x2 = _hilbert_undo(x0, x2, q, low)
        x1 ^= x0  # Gray encode
        x2 ^= x1
        last = x2 if dim == 3 else x1
        t = np.int64(0)
        for q in range(bits - 1, 0, -1):
            t ^= ((np.int64(1) << q) - 1) & -((last >> q) & 1)
        x0 ^= t
        x1 ^= t
        x2 ^= t
        key = np.int64(0)
        for j in range(bits - 1, -1, -1):  # the transposed index's bits, interleaved from the top
            key = (key << 1) | ((x0 >> j) & 1)
            key = (key << 1) | ((x1 >> j) & 1)
            if dim == 3:
                key = (key << 1) | ((x2 >> j) & 1)
        keys[p] = key


def hilbert_order(frac: np.ndarray, dim: int, bits: int = 10) -> np.ndarray:
    """Permutation sorting fractional coordinates along a Hilbert curve (``bits`` levels per axis).

    Consecutive cells of the curve share a face, where a Z-order curve jumps
    at every level's boundary. Checked on a full grid (``--check``).
    """
    grid = np.clip((np.asarray(frac)[:, :dim] % 1.0 * (1 << bits)).astype(np.int64), 0, (1 << bits) - 1)
    keys = np.empty(len(grid), dtype=np.int64)
    _hilbert_keys(np.ascontiguousarray(grid), dim, bits, keys)
    return np.argsort(keys, kind="stable")


def check_walk() -> None:
    """On full 2D and 3D grids the Hilbert walk visits every cell once, each next to the last."""
    import itertools

    for dim, bits in ((2, 4), (3, 3)):
        m = 1 << bits
        cells = np.array(list(itertools.product(range(m), repeat=dim)))
        frac = np.zeros((len(cells), 3))
        frac[:, :dim] = (cells + 0.5) / m
        walk = cells[hilbert_order(frac, dim, bits)]
        assert len({tuple(c) for c in walk}) == len(cells)
        assert np.all(np.abs(np.diff(walk, axis=0)).sum(axis=1) == 1), (dim, bits)
    print("Hilbert walk: face to face on 16^2 and 8^3 grids")


def _orders(atoms):
    from ase_foam.build import morton_order

    frac = atoms.get_scaled_positions(wrap=True)
    return {"z": atoms[morton_order(frac, 3)], "hilbert": atoms[hilbert_order(frac, 3)]}


def _per_bubble(fn, n: int) -> float:
    """ns per bubble of ``fn()``, warm, timed as peers.py times its rows."""
    import peers

    fn()
    return 1e9 * peers._timed(lambda reps: [fn() for _ in range(reps)], max(10, 2_000_000 // n)) / n


def measure(sizes, rounds: int, million: bool) -> dict:
    import peers
    from step_parts import relaxed

    out: dict = {}
    for n in sizes:
        foams = _orders(peers.relaxed_state(n))
        calls = {k: peers.AseFoam(a) for k, a in foams.items()}
        peers.ripening_window(foams["z"], 100)  # untimed: a process's first window took 2.7x the next (N = 1e3)
        times: dict = {}
        for _ in range(rounds):
            for key, c in calls.items():
                times.setdefault(f"kernel/{key}", []).append(_per_bubble(c.call, n))
                times.setdefault(f"get_forces/{key}", []).append(_per_bubble(c.through_ase, n))
            for key, a in foams.items():
                times.setdefault(f"euler step/{key}", []).append(peers.ripening_window(a, 100)["ns"])
        out[str(n)] = {k: float(np.median(v)) for k, v in times.items()}
        print(n, {k: round(v, 2) for k, v in out[str(n)].items()}, flush=True)
    if million:
        n = 1_000_000
        foams = _orders(relaxed(n))
        steps: dict = {}
        for _ in range(rounds):
            for key, a in foams.items():
                steps.setdefault(key, []).append(peers.ripening_window(a, 100)["ns"])
        out[str(n)] = {f"euler step/{k}": float(np.median(v)) for k, v in steps.items()}
        print(n, {k: round(v, 2) for k, v in out[str(n)].items()}, flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--no-million", action="store_true", help="skip the Euler step at N = 1e6")
    parser.add_argument("--check", action="store_true", help="only check the Hilbert walk on full grids")
    args = parser.parse_args()
    check_walk()
    if args.check:
        return
    million = not args.no_million and args.sizes == [1000, 10000, 100000]
    got = measure(args.sizes, args.rounds, million)
    ratios = {
        n: {m.split("/")[0]: v / got[n][m.replace("hilbert", "z")] for m, v in row.items() if m.endswith("hilbert")}
        for n, row in got.items()
    }
    payload = {
        "machine": machine(),
        "command": " ".join(["python", "benchmarks/curve_order.py", *sys.argv[1:]]),
        "rounds": args.rounds,
        "ns_per_bubble": got,
        "hilbert_over_z": ratios,
    }
    write_json("curve_order.json", payload)
    for n, r in ratios.items():
        print(f"N = {n}: Hilbert / Z " + ", ".join(f"{k} {v:.3f}" for k, v in r.items()))


if __name__ == "__main__":
    main()
