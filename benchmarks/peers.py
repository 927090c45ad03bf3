"""ase_foam against LAMMPS and JAX-MD on the same relaxed foams, one thread, one process.

Usage::

    pip install -e ".[benchmark]"        # lammps (with MPI) and jax-md: benchmark-only
    python benchmarks/peers.py           # N = 1e3, 1e4, 1e5
    python benchmarks/peers.py --sizes 1000 10000 --rounds 7

States: 3D, phi = 0.75, Weibull radii (the paper's), random positions relaxed
by FIRE + CG to fmax = 1e-5 (FIRE to 1e-3 at N >= 1e5), cached in benchmarks/_runs/.
Every code gets the same positions, radii and box, and the same absolute
Verlet skin (0.3 <a>). The codes are timed in alternation, ``--rounds``
times, and each row reports the median; ratios are against ase_foam's kernel
in the same round, so machine load cancels to first order.

Rows (all: energy + forces with the neighbour list reused, ns per bubble):

* ``ase_foam kernel``: :func:`ase_foam.kernels.energy_forces`, what FIRE and
  the dynamics call every step;
* ``ase_foam get_forces``: ``atoms.get_forces()`` after a tiny move, through
  ASE (state checks, caching, result copies);
* ``ase_foam kernel, shuffled input``: the same state with the bubbles in a
  random order (as a file from another code may hand them over);
* ``ase_foam Euler step, ripening on / off``: one step of the paper's explicit
  Euler (dt = xi / 10, xi = 1e-3), everything included (forces, fluxes,
  update, list bookkeeping); ``shuffled input``: the same run handed the
  shuffled foam (which the dynamics puts in Z-order first);
* ``ase_foam FIRE step`` (and ``, shuffled input``): ase_foam's FIRE from the
  state rattled by 1e-3 <a>, per bubble-step (FIRE steps scattered input on a
  Z-ordered copy and answers in the user's order);
* ``LAMMPS harmonic/cut, 64 types``: the fast approximate peer. Radii are
  binned into 64 quantile types, each type pair gets ``K = eps / (2 s^2)`` and
  cutoff ``s = a_I + a_J`` of the bin means, ``neighbor multi`` (per-type
  cutoffs in the list), ``newton on``, atom sorting on (LAMMPS's default);
* ``LAMMPS lepton/sphere``: the exact model (``radi``, ``radj`` per atom)
  with the same types for the list's cutoffs (bin upper edges);
* ``JAX-MD``: ``energy.soft_sphere_neighbor_list`` (alpha = 2), float64,
  Dense neighbour format, jit-compiled ``value_and_grad``.

LAMMPS is made to tally the energy on every step (``fix ave/time`` on ``pe``),
as ase_foam and JAX-MD do, and is timed by ``run K pre no post no`` with no
integrator: every step is one force evaluation plus its ghost-atom update.
Forces are compared with ase_foam's on the same state (``max |dF| / max |F|``):
round-off for lepton/sphere and JAX-MD, the binning error for harmonic/cut.
Writes benchmarks/results/peers.json and docs/img/bench_peers.png.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import DOCS_IMG, cost_chart, machine, short_n, single_thread, write_json  # noqa: E402

single_thread(numba_pool=2)  # one thread per code; two only for the thread-scaling rows (goal 5)

import numba  # noqa: E402
import numpy as np  # noqa: E402

numba.set_num_threads(1)

STATES = Path(__file__).parent / "_runs" / "peer_states"
SKIN = 0.3  # Verlet buffer / <a>, ase_foam's default
N_TYPES = 64


# ------------------------------------------------------------------ states
def relaxed_state(n: int, seed: int = 0):
    from ase_foam import io as fio
    from ase_foam import random_foam
    from ase_foam.protocols import relax

    path = STATES / f"relaxed_n{n}_seed{seed}.traj"
    if path.exists():
        return fio.read(path)
    atoms = random_foam(n, phi=0.75, dim=3, seed=seed)
    t0 = time.perf_counter()
    res = relax(atoms, fmax=1e-5 if n < 100_000 else 1e-3, minimizer="fire+cg", steps=50_000)
    print(
        f"  relaxed N = {n} in {time.perf_counter() - t0:.0f} s ({res.reason}, max force {res.max_force:.1e})",
        flush=True,
    )
    atoms.calc = None
    STATES.mkdir(parents=True, exist_ok=True)
    fio.write(path, atoms)
    return atoms


# ------------------------------------------------------------------ ase_foam
class AseFoam:
    label = "ase_foam kernel"

    def __init__(self, atoms):
        from ase_foam import BubbleCalculator, kernels
        from ase_foam.geometry import box_of
        from ase_foam.neighbors import VerletList

        self.kernels = kernels
        self.n = len(atoms)
        self.pos = np.ascontiguousarray(atoms.positions)
        self.rad = atoms.arrays["radii"].copy()
        self.box = box_of(atoms)
        self.nl = VerletList(skin=SKIN)
        self.nl.build(self.pos, self.rad, self.box)
        self.forces = np.zeros((self.n, 3))
        self.status = np.full(2, -1, dtype=np.int64)
        self.energy = self.call()
        self.atoms = atoms.copy()
        self.atoms.calc = BubbleCalculator(skin=SKIN)
        self.atoms.get_forces()
        rng = np.random.default_rng(0)
        # two states a tiny kick apart, swapped in (no copy): every call sees new positions,
        # and the time is the calculator's alone
        self.kicked = [self.atoms.positions + 1e-9 * rng.standard_normal((self.n, 3)) for _ in range(2)]
        self.k = 0

    def call(self) -> float:
        b = self.box
        return self.kernels.energy_forces(
            self.pos, self.rad, b.H, b.Hinv, b.ortho, self.nl.offsets, self.nl.partners, 1.0, self.forces, self.status
        )

    def through_ase(self) -> None:
        self.atoms.arrays["positions"] = self.kicked[self.k % 2]
        self.k += 1
        self.atoms.get_forces()


# ------------------------------------------------------------------ LAMMPS
def _f(x) -> str:
    """A float as LAMMPS reads it back exactly (numpy 2 scalars repr as np.float64(...))."""
    return repr(float(x))


def _load_lammps():
    """Import lammps; the MPI wheel's libmpi sits in the environment's lib/ (not on the loader path)."""
    for lib in (Path(sys.prefix) / "lib").glob("libmpi.so.12*"):
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
        break
    from lammps import lammps

    return lammps


class Lammps:
    def __init__(self, atoms, style: str):
        lammps = _load_lammps()
        self.n = len(atoms)
        self.style = style
        self.label = {"harmonic": "LAMMPS harmonic/cut, 64 types", "lepton": "LAMMPS lepton/sphere"}[style]
        a = atoms.arrays["radii"]
        L = atoms.cell.lengths()
        edges = np.quantile(a, np.linspace(0, 1, N_TYPES + 1))
        edges[-1] = np.nextafter(edges[-1], np.inf)
        types = np.clip(np.searchsorted(edges, a, side="right"), 1, N_TYPES)
        mean_a = np.array([a[types == t].mean() if np.any(types == t) else edges[t - 1] for t in range(1, N_TYPES + 1)])
        top_a = np.array([a[types == t].max() if np.any(types == t) else edges[t] for t in range(1, N_TYPES + 1)])
        self.lmp = lmp = lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
        lmp.commands_list(
            [
                "units lj",
                "atom_style sphere",
                "atom_modify map array",
                "boundary p p p",
                f"region box block 0 {_f(L[0])} 0 {_f(L[1])} 0 {_f(L[2])}",
                f"create_box {N_TYPES} box",
                "comm_modify vel no",
                "newton on",
            ]
        )
        pos = np.mod(atoms.positions, L)
        lmp.create_atoms(self.n, list(range(1, self.n + 1)), types.tolist(), pos.ravel().tolist())
        radius = lmp.numpy.extract_atom("radius")
        ids = lmp.numpy.extract_atom("id")
        radius[: self.n] = a[ids[: self.n] - 1]
        skin = SKIN * float(a.mean())
        if style == "harmonic":
            lmp.command("pair_style harmonic/cut")
            for i in range(N_TYPES):
                for j in range(i, N_TYPES):
                    s = mean_a[i] + mean_a[j]
                    lmp.command(f"pair_coeff {i + 1} {j + 1} {_f(0.5 / s**2)} {_f(s)}")
        else:
            lmp.command(f"pair_style lepton/sphere {_f(2 * top_a.max())}")
            for i in range(N_TYPES):
                for j in range(i, N_TYPES):
                    cut = top_a[i] + top_a[j]
                    lmp.command(f'pair_coeff {i + 1} {j + 1} "step(radi+radj-r)*0.5*(1-r/(radi+radj))^2" {_f(cut)}')
        lmp.commands_list(
            [
                f"neighbor {_f(skin)} multi",
                "neigh_modify every 1 delay 0 check yes",
                "thermo 0",
                "fix e all ave/time 1 1 1 c_thermo_pe",  # energy tallied every step, as the others do
                "run 0 post no",
            ]
        )

    def steps(self, k: int) -> None:
        self.lmp.command(f"run {k} pre no post no")

    def energy_forces(self) -> tuple[float, np.ndarray]:
        self.lmp.command("run 0 post no")
        e = float(self.lmp.get_thermo("pe")) * self.n  # lj units normalise thermo pe by N
        f = np.zeros((self.n, 3))
        ids = self.lmp.numpy.extract_atom("id")[: self.n]
        f[ids - 1] = self.lmp.numpy.extract_atom("f")[: self.n]
        return e, f

    def close(self) -> None:
        self.lmp.close()


# ------------------------------------------------------------------ JAX-MD
class JaxMD:
    label = "JAX-MD"

    def __init__(self, atoms):
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, partition, space

        L = float(atoms.cell.lengths()[0])
        displacement, _ = space.periodic(L)
        a = atoms.arrays["radii"]
        sigma = jnp.asarray(2.0 * a, dtype=jnp.float64)  # (sigma_i + sigma_j) / 2 = a_i + a_j
        neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
            displacement, L, sigma=sigma, alpha=2.0, dr_threshold=SKIN * float(a.mean()), format=partition.Dense
        )
        self.pos = jnp.asarray(atoms.positions % L, dtype=jnp.float64)
        self.nbrs = neighbor_fn.allocate(self.pos)
        self.value_and_grad = jax.jit(jax.value_and_grad(energy_fn))
        self.call()

    def call(self):
        e, g = self.value_and_grad(self.pos, self.nbrs)
        g.block_until_ready()
        return e, g

    def energy_forces(self) -> tuple[float, np.ndarray]:
        e, g = self.call()
        return float(e), -np.asarray(g)


# ------------------------------------------------------------------ ripening step
def _timed_euler(atoms, steps: int, ripening: bool = True, alpha: float = 0.05, xi: float = 1e-3, skin=None):
    """The paper's explicit Euler (dt = xi / 10) on a copy of ``atoms``: 5 steps to compile and warm up, then
    ``steps`` timed; returns (seconds, the dynamics, (N, rebuilds, removals) before the timed steps)."""
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics

    a = atoms.copy()
    a.calc = BubbleCalculator()
    extra = {} if skin is None else {"skin": skin}
    dyn = RipeningDynamics(a, xi=xi, integrator="euler", ripening=ripening, alpha=alpha, stability="ignore", **extra)
    dyn.run(5)
    before = (len(a), dyn.n_rebuilds, len(dyn.removals))
    t0 = time.perf_counter()
    dyn.run(steps)
    return time.perf_counter() - t0, dyn, before


def fire_step_ns(atoms, shuffled: bool = False) -> float:
    """ns per bubble-step of ase_foam's FIRE from ``atoms`` rattled by 1e-3 <a> (something to relax), over
    enough steps (after 3) that a run's set-up does not weigh; ``shuffled``: the rattled foam in a random order."""
    from ase_foam import BubbleCalculator
    from ase_foam.optimize import FIRE

    a = atoms.copy()
    a.rattle(1e-3 * float(atoms.arrays["radii"].mean()), seed=2)
    if shuffled:
        a = a[np.random.default_rng(1).permutation(len(a))]
    a.calc = BubbleCalculator(skin=SKIN)
    opt = FIRE(a)
    opt.run(fmax=1e-14, steps=3)  # compiled and warm
    steps = max(200, int(2e7 // len(a)))
    t0 = time.perf_counter()
    opt.run(fmax=1e-14, steps=steps)  # each run's set-up included (for scattered input: its Z-order and list)
    return 1e9 * (time.perf_counter() - t0) / (steps * len(a))


def euler_step_ns(atoms, ripening: bool, steps: int, xi: float = 1e-3, alpha: float = 0.05) -> float:
    """ns per bubble-step of the paper's explicit Euler (dt = xi / 10), with or without the ripening flux.

    ``alpha = 1e-12`` computes the whole ripening step (fluxes, rate law,
    radii) while no bubble vanishes: the step's cost without removals.
    """
    seconds, dyn, _ = _timed_euler(atoms, steps, ripening, alpha, xi)
    return 1e9 * seconds / (steps * len(dyn.atoms))


def ripening_window(atoms, steps: int, skin: float | None = None) -> dict:
    """The paper's Euler (xi = 1e-3, ripening on, alpha = 0.05) over steps 5 .. 5 + ``steps``.

    ns per bubble-step of the timed steps, with the list rebuilds and the
    removals in them. The removals' compaction at the end of the call is in
    the time, as in any run (once per observer or frame interval).
    """
    seconds, dyn, (n0, b0, r0) = _timed_euler(atoms, steps, skin=skin)
    return {
        "ns": 1e9 * seconds / (steps * n0),
        "rebuilds": dyn.n_rebuilds - b0,
        "removals": len(dyn.removals) - r0,
        "skin": dyn.nl.skin,
    }


MILLION_STEPS = 100  # the same window of steps at both sizes: the early steps of a fresh foam move fastest
MILLION_ROUNDS = 5
MILLION = """
import sys, json
sys.path.insert(0, {here!r})
import peers
from step_parts import relaxed  # random_foam, phi = 0.75, 300 FIRE steps off a random start; cached
import gc
def peak_mb():
    hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]
    return int(hwm.split()[1]) / 1024
def reset_peak():  # the high-water mark of one run, not of the process's earlier runs (Linux >= 4.0)
    try:
        with open('/proc/self/clear_refs', 'w') as f:
            f.write('5')
    except OSError:
        pass
foams = {{n: relaxed(n) for n in ({small}, {large})}}
rounds = []
peaks = []
for r in range({rounds}):
    got = {{}}
    for skin in (None, 0.2):
        for n, repeats in (({small}, 5), ({large}, 1)):
            runs = []
            for _ in range(repeats):
                gc.collect()
                reset_peak()
                runs.append(peers.ripening_window(foams[n], {steps}, skin))
                if n == {large}:
                    peaks.append(peak_mb())
            got[f"{{n}}/{{skin}}"] = sorted(runs, key=lambda x: x["ns"])[len(runs) // 2]  # the median run
    rounds.append(got)
print(json.dumps({{"rounds": rounds, "peak_rss_mb": max(peaks)}}))
"""


def million(small: int = 10_000, large: int = 1_000_000) -> dict:
    """Goal 6: the ripening Euler step at N = 1e6 against N = 1e4 (same steps of the same protocol), and the peak memory.

    Both sizes are timed over the same window of steps (:data:`MILLION_STEPS`
    after 5), on the dynamics' default skin and on skin = 0.2 (a thicker
    buffer: fewer rebuilds, which the largest of 1e6 excursions brings
    sooner, for a longer list). In each of :data:`MILLION_ROUNDS` rounds the
    sizes follow each other (the median of 5 runs at N = 1e4, one run of 1e8
    bubble-steps at 1e6), and the ratio is the median of the rounds' ratios:
    this host's load comes and goes within minutes. The peak memory is the
    largest high-water mark of one N = 1e6 run (the process's own foams
    included; the mark is reset before each run).
    """
    import json
    import subprocess

    code = MILLION.format(
        here=str(Path(__file__).parent), small=small, large=large, steps=MILLION_STEPS, rounds=MILLION_ROUNDS
    )
    env = dict(os.environ, NUMBA_NUM_THREADS="1")  # one thread, as every other row
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    got = json.loads(res.stdout.strip().splitlines()[-1])

    def summary(skin):
        rounds = [(r[f"{small}/{skin}"], r[f"{large}/{skin}"]) for r in got["rounds"]]
        ratios = [b["ns"] / a["ns"] for a, b in rounds]
        k = int(np.argsort(ratios)[len(ratios) // 2])  # the median round
        return {"small": rounds[k][0], "large": rounds[k][1], "ratio": ratios[k], "round_ratios": ratios}

    plain, thick = summary(None), summary(0.2)
    return {
        "n_small": small,
        "n_large": large,
        "steps": MILLION_STEPS,
        "ns_per_bubble_step_small": plain["small"]["ns"],
        "ns_per_bubble_step_large": plain["large"]["ns"],
        "ratio": plain["ratio"],
        "round_ratios": plain["round_ratios"],
        "small": plain["small"],
        "large": plain["large"],
        "skin_0.2": thick,
        "peak_rss_mb": got["peak_rss_mb"],
    }


def add_million(payload: dict) -> None:
    """Goal 6 (:func:`million`) and the commit that made it, into ``payload`` (peers.json's sections)."""
    payload["million"] = million()
    payload["million_commit"] = machine().get("commit")
    print(f"  N = 1e6 Euler step (ripening on): {payload['million']}", flush=True)


# ------------------------------------------------------------------ threads
def thread_scaling(n: int, rounds: int = 5, threads: int = 2) -> dict:
    """Goal 5: the kernel, get_forces, FIRE and the ripening Euler step on 1 and ``threads`` threads.

    Thread counts alternate within each round; the speed-up is the median of
    the per-round ratios. Results are bit-identical across thread counts
    (tests/test_threads.py), so only the time is compared.
    """
    from ase_foam.kernels import n_blocks

    atoms = relaxed_state(n)
    ours = AseFoam(atoms)
    reps = max(3, int(2e6 // n))

    def fire(k):
        return fire_step_ns(atoms) * 1e-9 * n

    def euler(k):
        return euler_step_ns(atoms, ripening=True, steps=max(50, int(1e7 // n))) * 1e-9 * n

    tasks = {
        "ase_foam kernel": lambda k: _timed(lambda r: [ours.call() for _ in range(r)], reps),
        "ase_foam get_forces": lambda k: _timed(lambda r: [ours.through_ase() for _ in range(r)], reps),
        "ase_foam FIRE step": fire,
        "ase_foam Euler step, ripening on": euler,
    }
    times = {label: {1: [], threads: []} for label in tasks}
    for _ in range(rounds):
        for label, task in tasks.items():
            for t in (1, threads):
                numba.set_num_threads(t)
                gc.collect()
                times[label][t].append(task(0))
    numba.set_num_threads(1)
    rows = []
    for label, ts in times.items():
        ratio = [a / b for a, b in zip(ts[1], ts[threads], strict=True)]
        rows.append(
            {
                "code": label,
                "ns_one_thread": float(np.median(ts[1])) * 1e9 / n,
                "ns_threads": float(np.median(ts[threads])) * 1e9 / n,
                "speedup": float(np.median(ratio)),
            }
        )
        print(f"  {label:34s} {rows[-1]['ns_one_thread']:7.1f} -> {rows[-1]['ns_threads']:7.1f} ns/bubble "
              f"on {threads} threads: {rows[-1]['speedup']:.2f}x", flush=True)  # fmt: skip
    return {"n": n, "threads": threads, "blocks": int(n_blocks(n)), "rows": rows}


def sort_thresholds() -> dict:
    """This machine's L2 and the foam sizes from which scattered input is sorted (per call, per owned run)."""
    from ase_foam.calculator import OWNED_SORT_MIN_BUBBLES, SORT_MIN_BUBBLES, l2_cache_bytes

    return {
        "l2_bytes": l2_cache_bytes(),
        "sort_min_bubbles": SORT_MIN_BUBBLES,
        "owned_sort_min_bubbles": OWNED_SORT_MIN_BUBBLES,
    }


def _kept_sections() -> dict:
    """The sections of peers.json a full run does not re-time (threads, the ripening step's history), kept."""
    import json

    from common import RESULTS

    path = RESULTS / "peers.json"
    if not path.exists():
        return {}
    old = json.loads(path.read_text())
    keep = ("threads", "threads_command", "threads_commit", "history", "million", "million_commit")
    return {k: v for k, v in old.items() if k in keep}


# ------------------------------------------------------------------ timing
def _timed(fn, reps: int) -> float:
    t0 = time.perf_counter()
    fn(reps)
    return (time.perf_counter() - t0) / reps


def bench(n: int, rounds: int, with_jax: bool, with_lepton: bool) -> list[dict]:
    numba.set_num_threads(1)  # one thread per code
    atoms = relaxed_state(n)
    ours = AseFoam(atoms)
    f_ref = ours.forces.copy()
    e_ref = ours.energy
    codes: dict[str, object] = {}
    errors: dict[str, float] = {}
    energies: dict[str, float] = {}
    peers = [("harmonic", Lammps, "harmonic")]
    if with_lepton:
        peers.append(("lepton", Lammps, "lepton"))
    if with_jax:
        peers.append(("jax", JaxMD, None))
    for key, cls, arg in peers:
        try:
            code = cls(atoms, arg) if arg else cls(atoms)
        except ImportError as exc:
            print(f"  {key}: not installed ({exc}); pip install -e '.[benchmark]'", flush=True)
            continue
        e, f = code.energy_forces()
        errors[code.label] = float(np.abs(f - f_ref).max() / np.abs(f_ref).max())
        energies[code.label] = float(e / e_ref - 1.0)
        codes[code.label] = code
    reps = max(3, int(2e6 // n))  # ~0.1 s per block on this machine
    shuffled = AseFoam(atoms[np.random.default_rng(1).permutation(n)])  # a file from another code
    runs = {
        AseFoam.label: lambda k: [ours.call() for _ in range(k)],
        "ase_foam get_forces": lambda k: [ours.through_ase() for _ in range(k)],
        "ase_foam kernel, shuffled input": lambda k: [shuffled.call() for _ in range(k)],
        "ase_foam get_forces, shuffled input": lambda k: [shuffled.through_ase() for _ in range(k)],
    }
    for label, code in codes.items():
        if isinstance(code, Lammps):
            runs[label] = code.steps
        else:
            runs[label] = lambda k, c=code: [c.call() for _ in range(k)]
    samples: dict[str, list[float]] = {k: [] for k in runs}
    ratios: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(rounds):
        gc.collect()
        t_ours = None
        for label, fn in runs.items():  # alternate: every code sees the same load in each round
            k = reps if "JAX" not in label and "lepton" not in label else max(1, reps // 10)
            t = _timed(fn, k)
            samples[label].append(t)
            if label == AseFoam.label:
                t_ours = t
            ratios[label].append(t / t_ours)
    rows = []
    for label, ts in samples.items():
        rows.append(
            {
                "n": n,
                "code": label,
                "ns_per_bubble": float(np.median(ts)) * 1e9 / n,
                "time_vs_ase_foam_kernel": float(np.median(ratios[label])),
                "force_error": errors.get(label, 0.0 if "ase_foam" in label else None),
                "energy_error": energies.get(label, 0.0 if "ase_foam" in label else None),
                "list_entries_per_bubble": ours.nl.n_pairs / n if "ase_foam" in label else None,
            }
        )
    for code in codes.values():
        if isinstance(code, Lammps):
            code.close()
    rows.extend(euler_rows(atoms, rows[0]["ns_per_bubble"]))
    return rows


EULER_ROWS = {  # label: (ripening, alpha, the foam handed over in a random order)
    "ase_foam Euler step, ripening off": (False, 0.05, False),
    "ase_foam Euler step, ripening on, no removals": (True, 1e-12, False),
    "ase_foam Euler step, ripening on": (True, 0.05, False),
    "ase_foam Euler step, ripening on, shuffled input": (True, 0.05, True),
}


FIRE_ROWS = {"ase_foam FIRE step": False, "ase_foam FIRE step, shuffled input": True}


def euler_rows(atoms, kernel_ns: float, rounds: int = 5) -> list[dict]:
    """The Euler and FIRE rows: each variant once per round, alternated (this host's load comes and goes),
    medians."""
    n = len(atoms)
    steps = max(20, int(2e6 // n))
    times = {label: [] for label in (*EULER_ROWS, *FIRE_ROWS)}
    shuffled = atoms[np.random.default_rng(1).permutation(n)]  # as the kernel rows' shuffled input
    for _ in range(rounds):
        for label, (ripening, alpha, scattered) in EULER_ROWS.items():
            times[label].append(euler_step_ns(shuffled if scattered else atoms, ripening, steps, alpha=alpha))
        for label, scattered in FIRE_ROWS.items():
            times[label].append(fire_step_ns(atoms, scattered))
    rows = []
    for label, ts in times.items():
        rows.append(
            {
                "n": n,
                "code": label,
                "ns_per_bubble": float(np.median(ts)),
                "time_vs_ase_foam_kernel": float(np.median(ts)) / kernel_ns,
                "force_error": None,
                "energy_error": None,
                "list_entries_per_bubble": None,
            }
        )
    return rows


def chart(rows: list[dict], path: Path) -> None:
    styles = {
        label: (label, color, style)
        for label, color, style in (
            ("ase_foam kernel", "C0", "o-"),
            ("ase_foam get_forces", "C0", "s--"),
            ("LAMMPS harmonic/cut, 64 types", "C3", "v-"),
            ("LAMMPS lepton/sphere", "C3", "^:"),
            ("JAX-MD", "C1", "D-"),
        )
    }
    cost_chart(
        rows, "code", styles, path, "ns per bubble (energy + forces, list reused)",
        "Same relaxed 3D foams (phi = 0.75), one thread, codes alternated",
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--no-jax", action="store_true")
    parser.add_argument("--jax-max", type=int, default=10_000, help="largest N for JAX-MD")
    parser.add_argument("--lepton-max", type=int, default=100_000, help="largest N for lepton/sphere")
    parser.add_argument("--million", action="store_true", help="also goal 6: Euler steps at N = 1e6 vs 1e4")
    parser.add_argument("--euler-only", action="store_true", help="re-time only the Euler rows of peers.json")
    parser.add_argument(
        "--threads-only", action="store_true", help="only goal 5 (1 vs 2 threads at the largest size) into peers.json"
    )
    parser.add_argument("--million-only", action="store_true", help="only goal 6 (--million) into peers.json")
    args = parser.parse_args()
    if args.million_only:
        import json

        from common import RESULTS

        payload = json.loads((RESULTS / "peers.json").read_text())
        add_million(payload)
        write_json("peers.json", payload)
        return
    if args.threads_only:
        import json

        from common import RESULTS

        payload = json.loads((RESULTS / "peers.json").read_text())
        payload["threads"] = thread_scaling(max(args.sizes), rounds=args.rounds)
        payload["threads_command"] = " ".join(sys.argv)
        payload["threads_commit"] = machine().get("commit")
        write_json("peers.json", payload)
        return
    if args.euler_only:
        import json

        from common import RESULTS

        payload = json.loads((RESULTS / "peers.json").read_text())
        keep = [r for r in payload["rows"] if not (r["code"] in {*EULER_ROWS, *FIRE_ROWS} and r["n"] in args.sizes)]
        for n in args.sizes:
            kernel = next(r["ns_per_bubble"] for r in keep if r["n"] == n and r["code"] == AseFoam.label)
            keep.extend(euler_rows(relaxed_state(n), kernel))
        payload["rows"] = keep
        payload["euler_command"] = " ".join(sys.argv)
        others = sorted({r["n"] for r in keep if r["code"] in {*EULER_ROWS, *FIRE_ROWS}} - set(args.sizes))
        payload.pop("euler_rows", None)
        if others:  # say which Euler rows this run re-timed
            timed = ", ".join(short_n(n) for n in args.sizes)
            kept = ", ".join(short_n(n) for n in others)
            payload["euler_rows"] = f"The Euler rows at N = {kept} are the full run's; those at N = {timed}"
        payload["euler_commit"] = machine().get("commit")
        payload.update(sort_thresholds())
        if args.million:
            add_million(payload)
        write_json("peers.json", payload)
        return
    rows = []
    extra = _kept_sections()
    for n in args.sizes:
        print(f"N = {n}", flush=True)
        got = bench(n, args.rounds, with_jax=not args.no_jax and n <= args.jax_max, with_lepton=n <= args.lepton_max)
        for r in got:
            err = (
                ""
                if r["force_error"] is None
                else f"  force error {r['force_error']:.1e}, energy error {r['energy_error']:+.1e}"
            )
            print(
                f"  {r['code']:32s} {r['ns_per_bubble']:8.1f} ns/bubble  "
                f"{r['time_vs_ase_foam_kernel']:6.2f}x our kernel's time{err}",
                flush=True,
            )
        rows.extend(got)
        payload = {
            "machine": machine(),
            "skin": SKIN,
            "types": N_TYPES,
            "rows": rows,
            "command": " ".join(sys.argv),
            **sort_thresholds(),
        }
        write_json("peers.json", payload | extra)
    if args.million:
        add_million(extra)
        write_json("peers.json", payload | extra)
    chart(rows, DOCS_IMG / "bench_peers.png")


if __name__ == "__main__":
    main()
