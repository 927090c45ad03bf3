"""Energy-minimisation protocols of the paper.

* :func:`relaxed_foam` / :func:`relax`: a freshly built foam relaxed by FIRE to
  its nearest minimum, the starting configuration of every run.
* :func:`random_quench`: radii from a snapshot, uniformly random positions,
  FIRE to the first minimum, with the relaxation path recorded (the paper's RQ
  model; its analysis drops the early part with U/U_IS > 10).
* :func:`inherent_structures`: FIRE quenches of copies of trajectory frames,
  giving U_IS(t) beside U(t) without touching the run.
* :func:`rq_ensemble`: many scrambles + quenches of given snapshots (the
  paper: 20 per snapshot, 1000 in all), seeded per (snapshot, replica) and
  resumable: an interrupted build continues where it stopped.
* :func:`scramble`: replace positions by uniform random ones, keeping radii and
  ids (mechanical perturbation).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from ase import Atoms

from .build import random_foam
from .calculator import BubbleCalculator
from .geometry import RADII, MinimumImageError, box_of, dimension_of
from .io import FoamTrajectoryWriter, count_frames, iread
from .optimize import FIRE

DEFAULT_FMAX = 1e-10


@dataclass
class QuenchResult:
    """Outcome of one FIRE minimisation."""

    energy: float
    energy_per_bubble: float
    steps: int
    reason: str
    max_force: float
    mean_z: float
    n_rattlers: int
    wall_s: float = 0.0

    def asdict(self) -> dict:
        return asdict(self)


def _calc_of(atoms: Atoms, calc: BubbleCalculator | None = None) -> BubbleCalculator:
    if calc is None:
        calc = atoms.calc if isinstance(atoms.calc, BubbleCalculator) else BubbleCalculator()
    atoms.calc = calc
    return calc


def relax(
    atoms: Atoms,
    fmax: float = DEFAULT_FMAX,
    steps: int = 10_000_000,
    variant: str = "fire2",
    trajectory: str | os.PathLike | None = None,
    interval: int = 100,
    logfile=None,
    calc: BubbleCalculator | None = None,
    minimizer: str = "fire",
    switch_fmax: float = 1e-5,
    **fire_kwargs,
) -> QuenchResult:
    """FIRE-minimise ``atoms`` in place; returns a :class:`QuenchResult`.

    With ``trajectory`` the path is written every ``interval`` steps (energy,
    stress and positions of each frame; stress is computed only at frames).
    ``minimizer="fire+cg"`` hands over to conjugate gradients below
    ``switch_fmax`` (:func:`ase_foam.minimize.minimize`): the same basin (FIRE
    has made the descent), reached several times faster; the path then ends
    with FIRE's last frame above ``switch_fmax`` and the minimum.
    """
    import time

    from .minimize import MINIMIZERS, minimize

    if minimizer not in MINIMIZERS:
        raise ValueError(f"minimizer={minimizer!r}: choose one of {MINIMIZERS}")
    calc = _calc_of(atoms, calc)
    t0 = time.perf_counter()
    opt = FIRE(atoms, variant=variant, logfile=logfile, loginterval=interval, **fire_kwargs)
    writer = None
    if trajectory is not None:
        writer = FoamTrajectoryWriter(trajectory, "w", properties=("energy", "free_energy", "stress"))

        def write_frame():
            atoms.get_stress()
            atoms.info["step"] = opt.nsteps
            writer.write(atoms)

        opt.attach(write_frame, interval=interval)
    cg_steps = 0
    try:
        if minimizer == "fire+cg" and switch_fmax > fmax and not atoms.constraints:
            opt.run(fmax=switch_fmax, steps=steps)
            if opt.stop_reason == "converged":
                res = minimize(atoms, fmax, "fire+cg", switch_fmax, max(steps - opt.nsteps, 0), variant, **fire_kwargs)
                opt.stop_reason, cg_steps = res.reason, res.cg_steps
                opt.nsteps += res.fire_steps
        else:
            opt.run(fmax=fmax, steps=steps)
        if writer is not None and (opt.nsteps % interval or cg_steps):
            write_frame()  # the minimum itself always ends the path
    finally:
        if writer is not None:
            writer.close()
        atoms.info.pop("step", None)
    forces = atoms.get_forces()
    z = calc.get_coordination(atoms)
    dim = dimension_of(atoms)
    energy = float(atoms.get_potential_energy())
    n = len(atoms)
    return QuenchResult(
        energy=energy,
        energy_per_bubble=energy / n if n else 0.0,
        steps=int(opt.nsteps + cg_steps),
        reason=opt.stop_reason or "steps",
        max_force=float(np.linalg.norm(forces, axis=1).max()) if n else 0.0,
        mean_z=float(z.mean()) if n else 0.0,
        n_rattlers=int(np.sum(z < dim + 1)),
        wall_s=time.perf_counter() - t0,
    )


def relaxed_foam(
    n: int,
    phi: float = 0.75,
    dim: int = 3,
    seed: int | None = None,
    radii: np.ndarray | None = None,
    fmax: float = DEFAULT_FMAX,
    steps: int = 10_000_000,
    **kwargs,
) -> tuple[Atoms, QuenchResult]:
    """The paper's starting configuration: Weibull radii, random positions, FIRE to the nearest minimum."""
    atoms = random_foam(n, phi=phi, dim=dim, seed=seed, radii=radii, **kwargs)
    result = relax(atoms, fmax=fmax, steps=steps)
    atoms.info["time"] = 0.0
    return atoms, result


def random_positions(atoms: Atoms, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random positions in the box of ``atoms`` (z = 0 for a 2D foam)."""
    box = box_of(atoms)
    frac = rng.random((len(atoms), 3))
    if box.dim == 2:
        frac[:, 2] = 0.0
    return frac @ box.H


def scramble(atoms: Atoms, seed: int | np.random.Generator | None = None) -> Atoms:
    """Replace the positions of ``atoms`` (in place) by uniform random ones; radii and ids kept."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    atoms.positions = random_positions(atoms, rng)
    return atoms


def _snapshot_copy(snapshot: Atoms) -> Atoms:
    atoms = Atoms(
        numbers=snapshot.numbers,
        positions=snapshot.positions,
        cell=snapshot.cell,
        pbc=snapshot.pbc,
        tags=snapshot.get_tags(),
        info={k: v for k, v in snapshot.info.items() if k in ("time",)},
    )
    atoms.set_array(RADII, np.array(snapshot.arrays[RADII], dtype=np.float64))
    return atoms


def random_quench(
    snapshot: Atoms,
    seed: int | None = None,
    fmax: float = DEFAULT_FMAX,
    steps: int = 10_000_000,
    trajectory: str | os.PathLike | None = None,
    interval: int = 100,
    variant: str = "fire2",
    **fire_kwargs,
) -> tuple[Atoms, QuenchResult]:
    """Random quench (RQ): the snapshot's radii at uniformly random positions, FIRE to the first minimum.

    The snapshot is not modified. Returns the minimum (a new Atoms) and its
    :class:`QuenchResult`; with ``trajectory`` the relaxation path is written
    every ``interval`` steps.
    """
    atoms = scramble(_snapshot_copy(snapshot), seed)
    result = relax(
        atoms, fmax=fmax, steps=steps, variant=variant, trajectory=trajectory, interval=interval, **fire_kwargs
    )
    return atoms, result


def inherent_structures(
    source: str | os.PathLike | list[Atoms],
    every: int = 1,
    fmax: float = DEFAULT_FMAX,
    steps: int = 10_000_000,
    output: str | os.PathLike | None = None,
    progress: bool = False,
    minimizer: str = "fire",
) -> dict[str, np.ndarray]:
    """U_IS(t): FIRE-quench a copy of every ``every``-th frame of a trajectory.

    ``minimizer="fire+cg"`` hands each quench to conjugate gradients below
    max |F| = 1e-5 (:func:`relax`): the same minimum, much faster for frames
    far from one (late frames at large xi take FIRE millions of steps).

    Returns arrays ``frame``, ``time``, ``U`` (energy of the frame), ``U_IS``
    (energy of its inherent structure), ``z_IS`` (mean coordination of the IS),
    ``steps``, ``unjammed`` (bool) and ``multiple_contacts`` (bool). With
    ``output`` the inherent structures are written as a foam trajectory (info
    holds the source frame and time).

    A frame whose quench brings a pair into contact through two periodic
    images at once (late in a run, where the largest bubbles approach half
    the box; the paper ends its runs there) has no inherent structure in this
    model: its row holds NaN for ``U_IS`` and ``z_IS``, ``multiple_contacts``
    is True, and the quench goes on with the next frame.
    """
    frames = iread(source, slice(None, None, every)) if not isinstance(source, list) else source[::every]
    rows = []
    writer = FoamTrajectoryWriter(output, "w") if output is not None else None
    iterator = frames
    if progress:
        from tqdm.auto import tqdm

        n_source = len(source) if isinstance(source, list) else count_frames(source)
        total = len(range(0, n_source, every))  # a generator has no len: give tqdm the count
        iterator = tqdm(frames, desc="inherent structures", unit="frame", total=total)
    try:
        for k, frame in enumerate(iterator):
            atoms = _snapshot_copy(frame)
            atoms.calc = BubbleCalculator()
            t = float(frame.info.get("time", np.nan))
            u = np.nan
            try:
                u = float(atoms.get_potential_energy())
                res = relax(atoms, fmax=fmax, steps=steps, minimizer=minimizer)
            except MinimumImageError:
                rows.append((k * every, t, u, np.nan, np.nan, -1, False, True))
                continue
            rows.append((k * every, t, u, res.energy, res.mean_z, res.steps, res.reason == "unjammed", False))
            if writer is not None:
                atoms.info.update(source_frame=k * every, time=t, U_frame=u, reason=res.reason)
                writer.write(atoms)
    finally:
        if writer is not None:
            writer.close()
    cols = list(zip(*rows, strict=True)) if rows else [[]] * 8
    return {
        "frame": np.array(cols[0], dtype=int),
        "time": np.array(cols[1], dtype=float),
        "U": np.array(cols[2], dtype=float),
        "U_IS": np.array(cols[3], dtype=float),
        "z_IS": np.array(cols[4], dtype=float),
        "steps": np.array(cols[5], dtype=int),
        "unjammed": np.array(cols[6], dtype=bool),
        "multiple_contacts": np.array(cols[7], dtype=bool),
    }


def snapshots_near_a2(frames: list[Atoms], a2: float = 0.49, n: int = 12, spacing: float = 1.0) -> list[Atoms]:
    """The ``n`` frames whose <a>^2 lies nearest ``a2``, at least ``spacing`` apart in time.

    The paper's RQ ensemble matches the ripening runs' bubble sizes by taking
    ~50 QR configurations at <a>^2 ~ 0.49 (12-13 from each of 4 seeds) and
    quenching 20 random placements of each. Raises if fewer than ``n``
    frames qualify.
    """
    a2s = np.array([float(np.mean(f.arrays[RADII])) ** 2 for f in frames])
    times = np.array([float(f.info.get("time", k)) for k, f in enumerate(frames)])
    chosen: list[int] = []
    for k in np.argsort(np.abs(a2s - a2), kind="stable"):
        if all(abs(times[k] - times[j]) >= spacing for j in chosen):
            chosen.append(int(k))
        if len(chosen) == n:
            break
    if len(chosen) < n:
        raise ValueError(f"only {len(chosen)} frames {spacing:g} apart in time; asked for {n} near <a>^2 = {a2:g}")
    chosen.sort()
    return [frames[k] for k in chosen]


def rq_seed(seed: int, snapshot: int, replica: int) -> int:
    """Deterministic seed of replica ``replica`` of snapshot ``snapshot``."""
    return int(np.random.SeedSequence([seed, snapshot, replica]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def rq_ensemble(
    snapshots: list[Atoms],
    out: str | os.PathLike,
    n_per_snapshot: int = 20,
    seed: int = 0,
    fmax: float = DEFAULT_FMAX,
    steps: int = 10_000_000,
    paths_dir: str | os.PathLike | None = None,
    path_interval: int = 100,
    progress: bool = False,
    minimizer: str = "fire",
) -> list[dict]:
    """Build (or resume) a random-quench ensemble of minima.

    Each (snapshot k, replica r) is quenched from positions seeded by
    :func:`rq_seed`; its minimum is appended to ``out`` (a foam .traj whose
    info holds ``snapshot``, ``replica``, ``seed``, ``steps``, ``reason``,
    ``energy_per_bubble``, ``mean_z``). Re-running with the same arguments
    skips what ``out`` already holds (a torn last frame is dropped and redone),
    so an interrupted build resumes where it stopped. With ``paths_dir`` each
    relaxation path is written to ``paths_dir/rq_s{k}_r{r}.traj``.
    ``minimizer`` is that of :func:`relax` ("fire", the paper's, or "fire+cg").
    The paper's ensemble takes ~50 snapshots (:func:`snapshots_near_a2`) and
    20 replicas of each.
    """
    out = Path(out)
    done: dict[tuple[int, int], dict] = {}
    if out.exists() and out.stat().st_size > 0 and count_frames(out) > 0:
        for atoms in iread(out):
            key = (int(atoms.info["snapshot"]), int(atoms.info["replica"]))
            done[key] = {
                k: atoms.info[k]
                for k in ("snapshot", "replica", "seed", "steps", "reason", "energy_per_bubble", "mean_z")
            }
    todo = [(k, r) for k in range(len(snapshots)) for r in range(n_per_snapshot) if (k, r) not in done]
    if paths_dir is not None:
        Path(paths_dir).mkdir(parents=True, exist_ok=True)
    iterator = todo
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(todo, desc="RQ ensemble", unit="quench", initial=len(done), total=len(done) + len(todo))
    with FoamTrajectoryWriter(out, "a") as writer:
        for k, r in iterator:
            s = rq_seed(seed, k, r)
            path = None if paths_dir is None else Path(paths_dir) / f"rq_s{k}_r{r}.traj"
            minimum, res = random_quench(
                snapshots[k], seed=s, fmax=fmax, steps=steps, trajectory=path, interval=path_interval,
                minimizer=minimizer,
            )  # fmt: skip
            record = {
                "snapshot": k,
                "replica": r,
                "seed": s,
                "steps": res.steps,
                "reason": res.reason,
                "energy_per_bubble": res.energy_per_bubble,
                "mean_z": res.mean_z,
            }
            minimum.info.update(record)
            writer.write(minimum)
            done[(k, r)] = record
    return [done[key] for key in sorted(done)]
