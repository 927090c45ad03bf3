"""Minimisers that finish what FIRE starts: conjugate gradients into the minimum.

Why a second minimiser
----------------------
Near a jammed minimum FIRE converges linearly and slowly. Measured on a
ripening N = 1000 foam (benchmarks/findings.md): FIRE takes max |F_i| from
2e-3 to 1e-5 in ~200 steps, then needs ~10^4 more to reach the paper's 1e-10,
halving the force every ~1000 steps. That tail is the foam's softest modes
(lambda_min ~ 1e-3 against lambda_max ~ 5): FIRE's mixing decays to almost
undamped motion there and its restarts keep throwing the momentum away, so it
converges like damped dynamics, ~kappa = lambda_max / lambda_min steps per
e-fold, where a Krylov method needs ~sqrt(kappa).

Newton's method does not help as much as one would hope: the landscape is
piecewise smooth (a contact switches on at r = a_i + a_j), and near a jammed
minimum hundreds of near-contacts with gaps far below the distance to the
minimum switch on and off under a full Newton step, so the quadratic model
holds only over tiny steps; rattlers (bubbles with fewer than d + 1 contacts)
add negative curvature of order 1e-2 right after a ripening step.

:class:`CG` is Polak-Ribiere+ nonlinear conjugate gradients whose line search
is exact on the local quadratic piece: the step along d is
alpha = (F . d) / (d . H d), with ``H d`` the analytic Hessian-vector product
(one extra pair pass, no matrix). Steps are checked by an Armijo test on the
energy (within round-off at the very end, where energy changes fall below
it), halved when a contact change makes the quadratic model wrong, and a
direction of negative curvature is followed by a capped step. On the measured
tail it needs ~700 iterations where FIRE needs ~15,000 steps, and it lands on
the same minimum (energies equal to 1e-18 per bubble; only rattler positions
differ, by up to ~1e-3).

:func:`minimize` is the policy the protocols use. ``"fire"`` is the paper's
protocol: FIRE all the way. ``"fire+cg"`` runs the very same FIRE until
max |F_i| < ``switch_fmax`` (1e-5 by default), so every rearrangement,
avalanche and rattler escape follows FIRE's inertial path exactly as before,
and hands the remaining descent inside the basin to :class:`CG`; if CG stalls
it hands back to FIRE, so the result is always a FIRE-grade minimum.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import IO

import numpy as np
from ase import Atoms
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer
from numba import njit

from . import kernels
from .calculator import BubbleCalculator, raise_if_coincident
from .geometry import check_minimum_image
from .neighbors import max_image_contacts, n_blocks, refresh
from .optimize import COINCIDENT, CONVERGED, FIRE, MULTIPLE, NONFINITE, REASONS, RUNNING, STALLED, UNJAMMED, _max_force

MINIMIZERS = ("fire", "fire+cg")

# Relative round-off of a total energy summed over the pairs: an energy change
# below this is noise, so the very last CG steps are accepted on the
# line-search model alone (energy differences ~ F^2 / lambda fall below it).
_ENERGY_RTOL = 1e-13

# CG iterations without a new lowest max |F_i| after which CG stops as stalled (and minimize hands back to
# FIRE). Accepting the last steps within round-off can leave CG wandering at the round-off floor: seen on a
# weakly jammed 2D foam (U / N ~ 1e-8) whose max |F_i| sat at 1.07e-10 for 2e5 iterations against fmax =
# 1e-10, where FIRE converged from the same state in ~300 steps. CG takes ~100-700 iterations from 1e-5 to
# 1e-10, setting a new lowest every few; runs of 1,500-19,000 iterations that did converge in the end were seen
# too (QR of N = 250 in 3D): those now go back to FIRE at their first plateau of CG_PATIENCE iterations.
CG_PATIENCE = 1000


@njit(cache=True, nogil=True)
def _dot(a, b):
    s = 0.0
    for k in range(a.size):
        s += a[k] * b[k]
    return s


@njit(cache=True, nogil=True)
def _precondition(minv, forces, out):
    """out_i = M_i^-1 F_i with the per-bubble 3x3 blocks ``minv``."""
    for i in range(forces.shape[0]):
        for a in range(3):
            out[i, a] = minv[i, a, 0] * forces[i, 0] + minv[i, a, 1] * forces[i, 1] + minv[i, a, 2] * forces[i, 2]


@njit(cache=True, nogil=True)
def _add_proximal(pos, ref, c, forces, dim):
    """Add the proximal term (c/2)|r - ref|^2 to forces; return its energy."""
    e = 0.0
    for i in range(pos.shape[0]):
        for a in range(dim):
            d = pos[i, a] - ref[i, a]
            e += d * d
            forces[i, a] -= c * d
    return 0.5 * c * e


@njit(cache=True, nogil=True)
def cg_steps(
    pos,
    forces,
    direction,
    trial,
    f_trial,
    hd,
    radii,
    H,
    Hinv,
    ortho,
    dim,
    eps,
    skin,
    cell_size,
    ref_pos,
    ref_rad,
    r_buffer,
    offsets,
    partners,
    minv,
    z_old,
    prox_c,
    prox_ref,
    state,
    max_steps,
    fmax,
    energy_floor,
    maxstep,
    status,
    half_height=-1.0,
):
    """Run up to ``max_steps`` PR+ CG iterations in place; returns (steps, stop, energy, offsets, partners, builds).

    ``half_height > 0`` checks after every step that no pair touches through
    two periodic images (stop MULTIPLE), as :func:`ase_foam.optimize.fire_steps`.

    Minimises U(r) + (prox_c / 2) |r - prox_ref|^2 (``prox_c = 0``: U alone;
    ``prox_c = xi / h``: one implicit Euler step of ``xi dr/dt = F``).
    ``forces`` and ``state[0]`` hold the gradient and value of that objective
    at ``pos`` on entry and on exit; ``direction`` carries the search
    direction between calls and ``state[1] != 0`` asks for a restart along
    the force; ``state[2]`` and ``state[3]`` carry the lowest max |F_i| so
    far and the iterations since it (inf and 0 on a first call): after
    :data:`CG_PATIENCE` iterations without a new lowest the loop stops as
    STALLED. ``trial``, ``f_trial`` and ``hd`` are (N, 3) work arrays;
    ``minv`` (N, 3, 3) holds the inverse preconditioner blocks.
    """
    n = pos.shape[0]
    energy = state[0]
    restart = state[1] != 0.0
    steps = 0
    builds = 0
    stop = RUNNING
    top1 = radii.max() if n > 0 else 0.0
    fl = forces.reshape(-1)
    dl = direction.reshape(-1)
    tl = trial.reshape(-1)
    ftl = f_trial.reshape(-1)
    pl = pos.reshape(-1)
    best = state[2]
    since_best = state[3]
    while True:
        f_max = _max_force(forces, n_blocks(n))
        if f_max < fmax:
            stop = CONVERGED
            break
        if f_max < best:
            best = f_max
            since_best = 0.0
        elif since_best >= CG_PATIENCE:  # no progress: wandering at the round-off floor, or a plateau
            stop = STALLED
            break
        if n > 0 and energy / n < energy_floor:
            stop = UNJAMMED
            break
        if steps >= max_steps:
            break
        gd = _dot(fl, dl)
        if restart or gd <= 0.0:
            _precondition(minv, forces, direction)
            gd = _dot(fl, dl)
            restart = False
            steepest = True
        else:
            steepest = False
        offsets, partners, rebuilt = refresh(
            pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners
        )
        builds += rebuilt
        kernels.hessian_matvec(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, direction, hd)
        dhd = _dot(dl, hd.reshape(-1)) + prox_c * _dot(dl, dl)
        dmax = 0.0
        for i in range(n):
            dn = math.sqrt(direction[i, 0] ** 2 + direction[i, 1] ** 2 + direction[i, 2] ** 2)
            if dn > dmax:
                dmax = dn
        if dmax == 0.0:
            stop = STALLED
            break
        # exact minimiser of the local quadratic; negative curvature: the capped step
        alpha = gd / dhd if dhd > 0.0 else maxstep / dmax
        if alpha * dmax > maxstep:
            alpha = maxstep / dmax
        etol = _ENERGY_RTOL * abs(energy)
        accepted = False
        e1 = energy
        for _ in range(40):
            for k in range(3 * n):
                tl[k] = pl[k] + alpha * dl[k]
            offsets, partners, rebuilt = refresh(
                trial, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners
            )
            builds += rebuilt
            e1 = kernels.energy_forces(trial, radii, H, Hinv, ortho, offsets, partners, eps, f_trial, status)
            if prox_c > 0.0:
                e1 += _add_proximal(trial, prox_ref, prox_c, f_trial, dim)
            if status[0] >= 0:
                stop = COINCIDENT
                break
            if not math.isfinite(e1):
                stop = NONFINITE
                break
            if e1 <= energy - 1e-4 * alpha * gd + etol:
                accepted = True
                break
            alpha *= 0.5
        if stop != RUNNING:
            break
        if not accepted:
            if steepest:
                stop = STALLED
                break
            restart = True
            continue
        # preconditioned Polak-Ribiere+ (beta >= 0 restarts when progress stalls)
        _precondition(minv, forces, z_old)
        fz_old = _dot(fl, z_old.reshape(-1))
        pl[:] = tl
        fl[:] = ftl
        energy = e1
        _precondition(minv, forces, f_trial)  # f_trial is free again: z_new
        zl = f_trial.reshape(-1)
        beta = (_dot(fl, zl) - _dot(fl, z_old.reshape(-1))) / fz_old if fz_old > 0.0 else 0.0
        if beta < 0.0:
            beta = 0.0
        for k in range(3 * n):
            dl[k] = zl[k] + beta * dl[k]
        steps += 1
        since_best += 1.0
        if half_height > 0.0 and max_image_contacts(pos, radii, H, Hinv, ortho, dim, half_height, top1) > 1:
            stop = MULTIPLE
            break
    state[0] = energy
    state[1] = 1.0 if restart else 0.0
    state[2] = best
    state[3] = since_best
    return steps, stop, energy, offsets, partners, builds


def _run_cg(
    calc, st, pos, forces, direction, minv, prox_c, prox_ref, state, steps, fmax, energy_floor, maxstep, status
):
    """One call of the numba CG loop on the calculator's neighbour list (kept up to date)."""
    nl = calc.nl
    n, box = st.n, st.box
    work = np.zeros((4, n, 3))
    top2 = float(np.sum(np.partition(st.radii, n - 2)[-2:])) if n > 1 else 0.0
    half_height = box.min_height / 2 if top2 >= box.min_height / 2 else -1.0  # two images possible
    done, stop, energy, nl.offsets, nl.partners, builds = cg_steps(
        pos, forces, direction, work[0], work[1], work[2], st.radii, box.H, box.Hinv, box.ortho, box.dim,
        float(calc.parameters["epsilon"]), nl.skin, nl.cell_size_arg, nl.ref_positions, nl.ref_radii, nl._r_buffer,
        nl.offsets, nl.partners, minv, work[3], prox_c, prox_ref, state, steps, fmax, energy_floor, maxstep, status,
        half_height,
    )  # fmt: skip
    nl.n_pairs = int(nl.offsets[-1])
    nl.n_builds += builds
    if stop == MULTIPLE:
        check_minimum_image(st.radii, box, positions=pos)  # raises MinimumImageError, naming the pair
    return done, stop, energy, builds


def jacobi_preconditioner(calc: BubbleCalculator, st, shift: float = 0.0, atoms: Atoms | None = None) -> np.ndarray:
    """Per-bubble inverse stiffness 1 / (sum_j V''_ij + shift), as (N, 3, 3) blocks, fixed for one CG run.

    Bubbles with little or no contact get the median stiffness, so a rattler
    moves at the typical rate rather than an unbounded one. (Measured: this
    scalar Jacobi saves ~15% of the iterations at N = 1000; 3x3 blocks of the
    Gauss-Newton Hessian cost 3-10x more iterations, as they let poorly held
    bubbles slide far along their soft, often negatively curved, directions.)
    """
    pairs, _ = calc.get_contacts(atoms)
    n = st.n
    s = st.radii[pairs[:, 0]] + st.radii[pairs[:, 1]]
    c = float(calc.parameters["epsilon"]) / (s * s)
    k = np.bincount(pairs[:, 0], c, n) + np.bincount(pairs[:, 1], c, n)
    floor = float(np.median(k[k > 0])) if np.any(k > 0) else 1.0
    eye = np.eye(3)
    eye[st.box.dim :, st.box.dim :] = 0.0
    return (1.0 / (np.maximum(k, floor) + shift))[:, None, None] * eye


def proximal_relax(
    atoms: Atoms,
    c: float,
    ref: np.ndarray,
    fmax: float,
    steps: int = 1_000_000,
    maxstep: float = 0.1,
    minv: np.ndarray | None = None,
    state=None,
) -> tuple[str, int, np.ndarray]:
    """Minimise U(r) + (c/2) |r - ref|^2 over the positions of ``atoms``, in place.

    With ``c = xi / h`` this is one implicit (backward) Euler step of
    ``xi dr/dt = F`` from ``ref`` over a time h: its stationarity condition is
    ``xi (r - ref) / h = F(r)``. The proximal term makes the problem strongly
    convex at small h, so CG converges in ~sqrt((lambda_max + c) / c)
    iterations. ``minv`` is the preconditioner (default: Jacobi at the start,
    :func:`jacobi_preconditioner`); ``state`` the caller's :class:`FoamState`
    of ``atoms`` (its neighbour list brought up to date). Returns (stop reason, iterations, the
    forces -dU/dr at the solution, recovered from the objective's gradient
    without another pass); the calculator's cached results are dropped.
    """
    calc: BubbleCalculator = atoms.calc
    st = calc.state(atoms) if state is None else state  # a caller's state: already validated, list updated
    n = st.n
    pos = st.positions.copy()
    ref = np.ascontiguousarray(ref, dtype=np.float64)
    forces = np.zeros((n, 3))
    status = np.full(2, -1, dtype=np.int64)
    box, nl = st.box, calc.nl  # the kernel directly: this runs once per implicit sub-step
    energy = kernels.energy_forces(
        pos,
        st.radii,
        box.H,
        box.Hinv,
        box.ortho,
        nl.offsets,
        nl.partners,
        float(calc.parameters["epsilon"]),
        forces,
        status,
    )
    raise_if_coincident(status, pos)
    value = float(energy) + _add_proximal(pos, ref, c, forces, box.dim)
    state = np.array([value, 1.0, np.inf, 0.0])
    done, stop, _, _ = _run_cg(
        calc, st, pos, forces, np.zeros((n, 3)), jacobi_preconditioner(calc, st, c, atoms) if minv is None else minv,
        float(c), ref, state,
        int(steps), float(fmax), -np.inf, float(maxstep), status,
    )  # fmt: skip
    if stop == COINCIDENT:
        raise_if_coincident(status, pos)
    atoms.positions[:] = pos
    calc.reset()
    reason = REASONS[stop] if stop != RUNNING else "steps"
    if stop == NONFINITE:
        raise FloatingPointError("implicit step produced a non-finite energy")
    forces += c * (pos - ref)  # the objective's force is F - c (r - ref)
    if st.box.dim == 2:
        forces[:, 2] = 0.0
    return reason, int(done), forces


class CG(Optimizer):
    """Nonlinear conjugate gradients (Polak-Ribiere+) with an exact quadratic line search.

    For foams with a :class:`~ase_foam.BubbleCalculator` only (it needs the
    analytic Hessian-vector product); all iterations run in numba.

    Parameters
    ----------
    atoms : ase.Atoms
        The foam, with a BubbleCalculator attached.
    maxstep : float
        Largest displacement of any bubble in one iteration (length units,
        default 0.1): bounds the steps along negative curvature and the first
        trial step when the quadratic model is poor.
    energy_floor : float
        Stop as "unjammed" when U / N falls below this (units of eps), as FIRE.
    logfile, trajectory, append_trajectory, loginterval
        As for every ASE optimizer.

    Notes
    -----
    After ``run``, ``stop_reason`` is "converged", "unjammed", "stalled" (no
    descent step found, e.g. a flat saddle, or no new lowest max |F_i| in
    :data:`CG_PATIENCE` iterations; hand over to FIRE) or "steps".
    """

    def __init__(
        self,
        atoms: Atoms,
        maxstep: float = 0.1,
        precondition: bool = True,
        energy_floor: float = 1e-16,
        logfile: IO | str | None = None,
        trajectory: str | None = None,
        append_trajectory: bool = False,
        loginterval: int = 1,
        **kwargs,
    ):
        if not (isinstance(atoms, Atoms) and isinstance(atoms.calc, BubbleCalculator)):
            raise ValueError(
                "ase_foam.minimize.CG needs plain Atoms with a BubbleCalculator (it uses the analytic "
                "Hessian-vector product); use ase_foam.optimize.FIRE for other calculators or filters"
            )
        if not (np.isfinite(maxstep) and maxstep > 0):
            raise ValueError(f"maxstep={maxstep!r} must be finite and > 0")
        if atoms.constraints:
            raise ValueError(
                "ase_foam.minimize.CG does not apply ASE constraints (atoms.constraints is set); "
                "ase_foam.optimize.FIRE does, through its generic path"
            )
        self.maxstep = float(maxstep)
        self.precondition = bool(precondition)
        self.energy_floor = float(energy_floor)
        self.loginterval = int(loginterval)
        self.stop_reason: str | None = None
        Optimizer.__init__(
            self,
            atoms,
            restart=None,
            logfile=logfile,
            trajectory=trajectory,
            append_trajectory=append_trajectory,
            loginterval=loginterval,
            **kwargs,
        )

    def initialize(self) -> None:
        self.direction: np.ndarray | None = None
        self.n_builds = 0

    @property
    def converged_(self) -> bool:
        return self.stop_reason in ("converged", "unjammed")

    def todict(self) -> dict:
        d = Optimizer.todict(self)
        d.update(maxstep=self.maxstep)
        return d

    def log(self, forces: np.ndarray) -> None:
        if self.logfile._logfile is None or self.nsteps % self.loginterval:
            return
        fmax = float(np.linalg.norm(forces, axis=1).max()) if len(forces) else 0.0
        e = self.atoms.calc.results["energy"]
        if self.nsteps == 0:
            self.logfile.write(f"{'':2}  {'Step':>6} {'Time':>8} {'Energy':>22} {'fmax':>12}\n")
        t = time.localtime()
        self.logfile.write(f"CG:  {self.nsteps:6d} {t[3]:02d}:{t[4]:02d}:{t[5]:02d} {e:22.15e} {fmax:12.4e}\n")

    def step(self, gradient=None) -> None:  # pragma: no cover - run() drives the numba loop
        self.run(fmax=0.0 if self.fmax is None else self.fmax, steps=1)

    def _next_event(self) -> int:
        nxt = self.max_steps - self.nsteps
        for _, interval, _, _ in self.observers:
            if interval > 0:
                nxt = min(nxt, interval - self.nsteps % interval)
        if self.logfile._logfile is not None:
            nxt = min(nxt, self.loginterval - self.nsteps % self.loginterval)
        return max(int(nxt), 1)

    def run(self, fmax: float = 1e-10, steps: int = DEFAULT_MAX_STEPS) -> bool:
        """Minimise until max |F_i| < fmax (or unjammed); False if not converged."""
        if not (np.isfinite(fmax) and fmax >= 0):
            raise ValueError(f"fmax={fmax!r} must be finite and >= 0")
        atoms = self.atoms
        calc: BubbleCalculator = atoms.calc
        self.fmax = fmax
        self.stop_reason = None
        self.max_steps = self.nsteps + int(steps)
        st = calc.state(atoms)
        n = st.n
        pos = st.positions.copy()
        forces = atoms.get_forces().copy()
        if self.direction is None or self.direction.shape != (n, 3):
            self.direction = np.zeros((n, 3))
            restart = 1.0
        else:
            restart = 0.0
        minv = (
            jacobi_preconditioner(calc, st, atoms=atoms)
            if self.precondition
            else np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        )
        state = np.array([atoms.get_potential_energy(), restart, np.inf, 0.0])  # see cg_steps
        status = np.full(2, -1, dtype=np.int64)
        if self.nsteps == 0:
            self.log(forces)
            self.call_observers()
        while True:
            chunk = min(self._next_event(), max(self.max_steps - self.nsteps, 0))
            done, stop, energy, builds = _run_cg(
                calc, st, pos, forces, self.direction, minv, 0.0, pos, state,
                chunk, fmax, self.energy_floor, self.maxstep, status,
            )  # fmt: skip
            self.n_builds += builds
            atoms.positions[:] = pos
            calc.atoms = atoms.copy()
            calc.results = {"energy": float(energy), "free_energy": float(energy), "forces": forces.copy()}
            if stop == COINCIDENT:
                raise_if_coincident(status, pos)
            if stop == NONFINITE:
                raise FloatingPointError(f"CG produced a non-finite energy after {self.nsteps + done} iterations")
            self.nsteps += done
            if done:
                self.log(forces)
                self.call_observers()
            if stop != RUNNING:
                self.stop_reason = REASONS[stop]
                return self.converged_
            if self.nsteps >= self.max_steps:
                self.stop_reason = "steps"
                return False


@dataclass
class MinimizeResult:
    """What :func:`minimize` did: the stop reason and the work of each stage."""

    reason: str
    fire_steps: int
    cg_steps: int
    handed_back: bool = False

    @property
    def converged(self) -> bool:
        return self.reason in ("converged", "unjammed")

    @property
    def steps(self) -> int:
        return self.fire_steps + self.cg_steps

    def asdict(self) -> dict:
        return asdict(self)


def minimize(
    atoms: Atoms,
    fmax: float = 1e-10,
    minimizer: str = "fire+cg",
    switch_fmax: float = 1e-5,
    steps: int = 10_000_000,
    variant: str = "fire2",
    precondition: bool = True,
    stalled_fmax: float | None = None,
    stalled_steps: int = 100_000,
    **fire_kwargs,
) -> MinimizeResult:
    """Relax ``atoms`` in place to max |F_i| < ``fmax``.

    Parameters
    ----------
    minimizer : {"fire+cg", "fire"}
        ``"fire"``: FIRE all the way (the paper's protocol). ``"fire+cg"``:
        the same FIRE until max |F_i| < ``switch_fmax``, then :class:`CG`;
        if CG stalls, FIRE takes over again from where CG stopped. With ASE
        constraints on ``atoms`` it is FIRE all the way (FIRE honours them).
    switch_fmax : float
        Force (units eps / length) below which CG takes over (default 1e-5:
        FIRE gets there in a few hundred steps; below it FIRE crawls).
    steps : int
        Budget of FIRE steps plus CG iterations.
    precondition : bool
        Jacobi-precondition CG (see :class:`CG`).
    stalled_fmax, stalled_steps : float or None, int
        Where CG stalls, the FIRE that takes over gets at most
        ``stalled_steps`` (default 1e5) once max |F_i| is below
        ``stalled_fmax``, instead of the rest of the budget: from there FIRE
        either finishes in a few thousand steps or crawls along a flat
        direction that no budget finishes (the caller decides what such a
        minimum is worth). The steps are those of one FIRE run to ``fmax``
        wherever that finishes within the bound. None (default): the rest of
        the budget.
    variant, fire_kwargs
        Passed to :class:`~ase_foam.optimize.FIRE`.
    """
    if minimizer not in MINIMIZERS:
        raise ValueError(f"minimizer={minimizer!r}: choose one of {MINIMIZERS}")
    if not (np.isfinite(switch_fmax) and switch_fmax > 0):
        raise ValueError(f"switch_fmax={switch_fmax!r} must be finite and > 0")
    fire = FIRE(atoms, variant=variant, **fire_kwargs)
    if minimizer == "fire" or switch_fmax <= fmax or atoms.constraints:  # CG applies no constraints
        fire.run(fmax=fmax, steps=steps)
        return MinimizeResult(fire.stop_reason or "steps", int(fire.nsteps), 0)
    fire.run(fmax=switch_fmax, steps=steps)
    if fire.stop_reason != "converged":
        return MinimizeResult(fire.stop_reason or "steps", int(fire.nsteps), 0)
    cg = CG(atoms, precondition=precondition, energy_floor=fire.energy_floor)
    cg.run(fmax=fmax, steps=max(steps - fire.nsteps, 0))
    if cg.converged_ or cg.stop_reason == "steps":
        return MinimizeResult(cg.stop_reason, int(fire.nsteps), int(cg.nsteps))
    budget = max(steps - fire.nsteps - cg.nsteps, 0)
    rescue = FIRE(atoms, variant=variant, **fire_kwargs)
    if stalled_fmax is not None and stalled_fmax > fmax:
        # to stalled_fmax on the budget, then at most stalled_steps on towards fmax: the same steps as one run
        # (FIRE's state carries over), cut short only where the second leg would have crawled on
        if _max_force(atoms.get_forces(), n_blocks(len(atoms))) >= stalled_fmax:
            rescue.run(fmax=stalled_fmax, steps=budget)
            if rescue.stop_reason != "converged":
                return MinimizeResult(rescue.stop_reason or "steps", int(fire.nsteps + rescue.nsteps),
                                      int(cg.nsteps), handed_back=True)  # fmt: skip
            budget -= int(rescue.nsteps)
        budget = min(budget, int(stalled_steps))
    rescue.run(fmax=fmax, steps=budget)
    return MinimizeResult(
        rescue.stop_reason or "steps", int(fire.nsteps + rescue.nsteps), int(cg.nsteps), handed_back=True
    )
