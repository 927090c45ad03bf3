"""FIRE energy minimisation as an ASE Optimizer, with a numba fast path.

FIRE (Fast Inertial Relaxation Engine; Bitzek, Koskinen, Gaehler, Moseler &
Gumbsch, PRL 97, 170201, 2006) runs damped molecular dynamics with unit
masses and steers the velocity towards the force,

    v <- (1 - alpha) v + alpha |v| F / |F|,

growing the time step while the power ``P = F . v`` stays positive and
stopping dead (``v = 0``, smaller step, ``alpha`` reset) when it turns
negative. FIRE 2.0 (Guenole, Noehring, Vaid, Houlle, Xie, Prakash & Bitzek,
Comput. Mater. Sci. 175, 109584, 2020) adds a delay before the step may grow
(N_delay), an optional initial delay of the step decrease, a half step back
after an uphill move, a floor on the step (dt_min), and a semi-implicit
Euler integrator in which the mixing acts on the updated velocity.

The energy falls on every step except the documented uphill steps: a step
that overshoots a valley (the next step sees P <= 0 and restarts) and that
restart step itself (in FIRE 2.0 half a step back, then a step from rest).
``n_uphill`` counts the restarts.

Stopping rules (checked before every step, as ASE does):

* ``converged``: max per-bubble |F_i| < fmax;
* ``unjammed``: energy per bubble below ``energy_floor`` (1e-16 eps): the
  foam is below jamming and the minimum has zero energy, so forces will only
  keep shrinking towards zero without meaning;
* ``stalled`` (FIRE 2.0 only): more than ``n_negative_max`` consecutive
  uphill steps;
* step budget exhausted: ``run`` returns False with the state kept.

Why ``fmax = 1e-10`` by default: a foam at phi = 0.75, just above its
jamming point phi_J ~ 0.72, carries contact forces of order 1e-2 eps/a, and
near phi_J they vanish as (phi - phi_J). ASE's usual 0.05 would stop at the
random start. 1e-10 resolves each contact force to ~1e-8 of its value, puts the
energy within ~fmax^2 / lambda_min of the minimum (far below the 1e-16 floor
per bubble the SPEC uses for "unjammed"), and is what the paper's authors'
code uses as force tolerance; the fast path reaches it in seconds at N = 1000.

Fast path: when the Atoms carry a :class:`~ase_foam.BubbleCalculator`, many
steps run in one numba call (neighbour list refreshes included) and Python is
entered only when an observer, a trajectory frame or a log line is due. The
generic path (any ASE calculator or filter) does the same arithmetic in
numpy; both give the same trajectory to round-off.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from typing import IO

import numpy as np
from ase import Atoms
from ase.optimize.optimize import DEFAULT_MAX_STEPS, Optimizer
from numba import njit

from . import kernels
from .build import morton_order
from .calculator import BubbleCalculator, foam_state, raise_if_coincident, scattered_order
from .geometry import check_minimum_image
from .neighbors import (
    VerletList,
    excursion_after_moves,
    excursion_tops,
    max_image_contacts,
    n_blocks,
    put_rows,
    rebuild,
    take_rows,
)
from .threads import using_threads
from .vectors import axpby_blocks, force_sums, kick, max_norm2_rows, max_norm_blocks, mix_move

# stop codes of the numba loop
RUNNING, CONVERGED, UNJAMMED, STALLED, NONFINITE, COINCIDENT, MULTIPLE = 0, 1, 2, 3, 4, 5, 6
REASONS = {
    RUNNING: "running",
    CONVERGED: "converged",
    UNJAMMED: "unjammed",
    STALLED: "stalled",
    NONFINITE: "diverged",
    COINCIDENT: "coincident",
    MULTIPLE: "multiple_contacts",
}

FIRE_DEFAULTS = {
    # Bitzek et al. 2006, Table I; dt_max = 10 dt as in the authors' foam code
    "fire": dict(dt=0.1, dt_max=1.0, n_min=5, f_inc=1.1, f_dec=0.5, alpha_start=0.1, f_alpha=0.99),
    # Guenole et al. 2020, Table 1 (semi-implicit Euler column)
    "fire2": dict(
        dt=0.1,
        dt_max=1.0,
        dt_min=0.002,
        n_min=5,
        f_inc=1.1,
        f_dec=0.5,
        alpha_start=0.25,
        f_alpha=0.99,
        n_negative_max=2000,
        initial_delay=True,
    ),
}


@njit(cache=True, nogil=True)
def _max_force(forces, nblocks):
    """max_i |F_i| (exact in any blocking: the blocks' maxima merge exactly)."""
    if nblocks > 1:
        return max_norm_blocks(forces, nblocks)
    return math.sqrt(max_norm2_rows(forces, 0, forces.shape[0]))


@njit(cache=True, nogil=True, inline="always")
def _axpby(y, alpha, beta, x, nblocks):
    """y <- alpha y + beta x (element-wise: the same values in any blocking)."""
    if nblocks > 1:
        axpby_blocks(y, alpha, beta, x, nblocks)
        return
    yl = y.reshape(-1)
    xl = x.reshape(-1)
    for k in range(yl.shape[0]):
        yl[k] = alpha * yl[k] + beta * xl[k]


@njit(cache=True, nogil=True)
def fire_steps(
    pos,
    vel,
    forces,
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
    fstate,
    istate,
    params,
    variant2,
    initial_delay,
    max_steps,
    fmax,
    energy_floor,
    status,
    half_height=-1.0,
):
    """Run up to ``max_steps`` FIRE steps in place; returns (steps, stop, energy, offsets, partners, n_builds).

    ``half_height > 0`` (half the smallest box height, passed when the two
    largest radii reach it) checks every step that no pair touches through
    two periodic images, where the minimum-image forces stop being the
    model's; the loop then stops with MULTIPLE.

    ``fstate = [dt, alpha, energy]`` and ``istate = [n_positive, n_negative,
    iteration, n_uphill]`` carry the optimiser state between calls; ``forces``
    and ``fstate[2]`` must hold the forces and energy at ``pos`` on entry and
    do so on exit. ``params = [dt_max, dt_min, n_min, f_inc, f_dec,
    alpha_start, f_alpha, n_negative_max, maxstep]`` (maxstep <= 0: no cap).
    """
    n = pos.shape[0]
    dt_max, dt_min, n_min, f_inc, f_dec = params[0], params[1], params[2], params[3], params[4]
    alpha_start, f_alpha, n_neg_max, maxstep = params[5], params[6], params[7], params[8]
    dt = fstate[0]
    alpha = fstate[1]
    energy = fstate[2]
    n_builds = 0
    steps = 0
    stop = RUNNING
    top1 = radii.max() if n > 0 else 0.0
    # from N = 2 * BLOCK_ROWS on the vector updates run in the kernels' row blocks over the threads
    nb = n_blocks(n)
    spill = kernels.spill_for(offsets, kernels.spill_buffers(0, 3))  # kept: a fresh one faults its pages each call
    sums = np.empty(4)  # [max |F_i|^2, F . v, F . F, v . v] of the state: one pass (vectors.force_sums)
    # the list's excursion, or a bound on it: exact here, then grown by each step's largest move
    excursion = excursion_tops(pos, radii, ref_pos, ref_rad)[1]
    while True:
        force_sums(forces, vel, nb, sums)
        # convergence before every step, as ASE's irun
        if math.sqrt(sums[0]) < fmax:
            stop = CONVERGED
            break
        if n > 0 and energy / n < energy_floor:
            stop = UNJAMMED
            break
        if steps >= max_steps:
            break
        P = sums[1]
        fnorm = math.sqrt(sums[2])
        mix = False  # v <- a v + b F, in the pass that moves (vectors.mix_move)
        a = 1.0
        b = 0.0
        if variant2:
            if P > 0.0:
                istate[0] += 1
                istate[1] = 0
                if istate[0] > n_min:
                    dt = min(dt * f_inc, dt_max)
                    alpha *= f_alpha
            else:
                istate[0] = 0
                istate[1] += 1
                istate[3] += 1
                if istate[1] > n_neg_max:
                    stop = STALLED
                    break
                if not (initial_delay and istate[2] < n_min):
                    if dt * f_dec >= dt_min:
                        dt *= f_dec
                    alpha = alpha_start
                _axpby(pos, 1.0, -0.5 * dt, vel, nb)  # half a step back, from rest
                vel[:, :] = 0.0
                excursion = np.inf  # a move the bound does not follow: the exact test after this step
            vnorm = math.sqrt(kick(vel, forces, dt, nb))  # v <- v + dt F, and |v| after it
            if fnorm > 0.0:
                mix = True
                a = 1.0 - alpha
                b = alpha * vnorm / fnorm
        elif istate[2] > 0:  # original FIRE: no power check before the first move (as ASE)
            if P > 0.0:
                mix = True
                a = 1.0 - alpha
                b = alpha * math.sqrt(sums[3]) / fnorm
                if istate[0] > n_min:
                    dt = min(dt * f_inc, dt_max)
                    alpha *= f_alpha
                istate[0] += 1
            else:
                istate[3] += 1
                vel[:, :] = 0.0
                alpha = alpha_start
                dt *= f_dec
                istate[0] = 0
        # the mixing, (original FIRE) the kick and the move, optionally capping each bubble's displacement, in
        # one pass; the list rebuilt where its excursion, bounded from the largest step, passes the buffer
        kick_dt = 0.0 if variant2 else dt
        max_step2 = mix_move(pos, vel, forces, a, b, kick_dt, dt, maxstep, nb, mix)
        excursion = excursion_after_moves(excursion, max_step2, r_buffer[0], pos, radii, ref_pos, ref_rad)
        rebuilt = excursion > r_buffer[0]
        if rebuilt:
            offsets, partners, _ = rebuild(
                pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, partners
            )
            excursion = 0.0  # the reference is this state
        istate[2] += 1
        steps += 1
        if rebuilt:
            n_builds += 1
            spill = kernels.spill_for(offsets, spill)
        energy = kernels.energy_forces(pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, status, spill)
        if status[0] >= 0:
            stop = COINCIDENT
            break
        if half_height > 0.0 and max_image_contacts(pos, radii, H, Hinv, ortho, dim, half_height, top1) > 1:
            stop = MULTIPLE
            break
        if not math.isfinite(energy):
            stop = NONFINITE
            break
    fstate[0] = dt
    fstate[1] = alpha
    fstate[2] = energy
    return steps, stop, energy, offsets, partners, n_builds


class FIRE(Optimizer):
    """FIRE and FIRE 2.0 energy minimisation (an ASE Optimizer).

    Parameters
    ----------
    atoms : ase.Atoms
        The foam (or any ASE Atoms / filter: the generic path works with any
        calculator). Bubbles have unit mass. Its order is kept (``atoms[i]``
        stays bubble ``i``); a foam in scattered order is stepped on a
        Z-ordered copy and handed back at each observer or log call.
    variant : {"fire2", "fire"}
        FIRE 2.0 (default) or the original FIRE of Bitzek et al.
    dt : float
        Initial time step (time in units of sqrt(m a^2 / eps), m = 1).
    dt_max : float
        Largest time step (default 10 dt, the authors' foam code).
    dt_min : float
        FIRE 2.0 only: the step is not decreased below this (default 0.02 dt).
    n_min : int
        N_min (FIRE) / N_delay (FIRE 2.0): steps with P > 0 before dt may grow.
    f_inc, f_dec : float
        Step growth and decrease factors.
    alpha_start, f_alpha : float
        Initial mixing and its decay factor.
    n_negative_max : int
        FIRE 2.0 only: stop ("stalled") after this many consecutive uphill steps.
    initial_delay : bool
        FIRE 2.0 only: do not shrink dt during the first N_delay steps.
    maxstep : float or None
        Optional cap on each bubble's displacement per step (None: no cap, as
        in both papers; note ASE's own FIRE caps the whole 3N step instead).
    energy_floor : float
        Stop as "unjammed" when U / N falls below this (units of eps); applied
        with a BubbleCalculator only.
    logfile, trajectory, append_trajectory, loginterval
        As for every ASE optimizer; log lines, like trajectory frames, are
        written every ``loginterval`` steps. A trajectory named by a path
        holds foam frames (radii in ``info['radii']``, ids in tags, as
        :mod:`ase_foam.io` writes them), so ``ase_foam.io.read`` restores the
        radii; atoms without radii get ASE's plain frames.
    fast : bool or None
        Use the numba fast path (None: whenever the calculator is a
        BubbleCalculator on plain Atoms).

    Notes
    -----
    After ``run``, ``stop_reason`` is one of "converged", "unjammed",
    "stalled" or "steps" (budget used up), and ``converged_`` tells whether a
    minimum was reached (converged or unjammed).
    """

    def __init__(
        self,
        atoms: Atoms,
        variant: str = "fire2",
        dt: float | None = None,
        dt_max: float | None = None,
        dt_min: float | None = None,
        n_min: int | None = None,
        f_inc: float | None = None,
        f_dec: float | None = None,
        alpha_start: float | None = None,
        f_alpha: float | None = None,
        n_negative_max: int | None = None,
        initial_delay: bool | None = None,
        maxstep: float | None = None,
        energy_floor: float = 1e-16,
        logfile: IO | str | None = None,
        trajectory: str | None = None,
        append_trajectory: bool = False,
        loginterval: int = 1,
        fast: bool | None = None,
        **kwargs,
    ):
        if variant not in FIRE_DEFAULTS:
            raise ValueError(f"variant={variant!r}: choose 'fire2' (FIRE 2.0) or 'fire' (Bitzek et al. 2006)")
        p = dict(FIRE_DEFAULTS[variant])
        given = dict(
            dt=dt,
            dt_max=dt_max,
            dt_min=dt_min,
            n_min=n_min,
            f_inc=f_inc,
            f_dec=f_dec,
            alpha_start=alpha_start,
            f_alpha=f_alpha,
            n_negative_max=n_negative_max,
            initial_delay=initial_delay,
        )
        for key, value in given.items():
            if value is not None:
                if key not in p:
                    raise ValueError(f"{key} is a FIRE 2.0 parameter; it has no meaning for variant='fire'")
                p[key] = value
        if dt is not None and dt_max is None:
            p["dt_max"] = 10.0 * dt
        if dt is not None and dt_min is None and variant == "fire2":
            p["dt_min"] = 0.02 * dt
        self.variant = variant
        self.params = p
        self.maxstep = maxstep
        self.energy_floor = float(energy_floor)
        self.loginterval = int(loginterval)
        self._validate()
        self._fast_requested = fast
        self.stop_reason = None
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

    def _validate(self) -> None:
        p = self.params
        for key in ("dt", "dt_max", "f_inc", "alpha_start"):
            if not (np.isfinite(p[key]) and p[key] > 0):
                raise ValueError(f"{key}={p[key]!r} must be finite and > 0")
        if p["dt_max"] < p["dt"]:
            raise ValueError(f"dt_max={p['dt_max']} must be >= dt={p['dt']}")
        if not 0 < p["f_dec"] < 1:
            raise ValueError(f"f_dec={p['f_dec']} must lie in (0, 1)")
        if not 0 < p["f_alpha"] <= 1:
            raise ValueError(f"f_alpha={p['f_alpha']} must lie in (0, 1]")
        if not 0 < p["alpha_start"] < 1:
            raise ValueError(f"alpha_start={p['alpha_start']} must lie in (0, 1)")
        if p["f_inc"] < 1:
            raise ValueError(f"f_inc={p['f_inc']} must be >= 1")
        if int(p["n_min"]) < 0:
            raise ValueError(f"n_min={p['n_min']} must be >= 0")
        if self.maxstep is not None and not (self.maxstep > 0):
            raise ValueError(f"maxstep={self.maxstep!r} must be None or > 0")
        if self.loginterval < 1:
            raise ValueError(f"loginterval={self.loginterval} must be >= 1")

    def initialize(self) -> None:
        self.v = None
        self.dt = float(self.params["dt"])
        self.alpha = float(self.params["alpha_start"])
        self.n_positive = 0
        self.n_negative = 0
        self.iteration = 0
        self.n_uphill = 0
        self.n_builds = 0

    @contextmanager
    def _opentraj(self):
        # ASE opens an ase.io.Trajectory per frame, which drops the radii; a foam gets a foam writer
        from .geometry import adopt_radii
        from .io import FoamTrajectoryWriter

        target = self._orig_trajectory
        images = self.atoms.iterimages() if hasattr(self.atoms, "iterimages") else [self.atoms]
        if hasattr(target, "write") or not all(adopt_radii(a) for a in images):
            with super()._opentraj() as traj:
                yield traj
            return
        with FoamTrajectoryWriter(target, "a") as traj:
            yield traj

    def todict(self) -> dict:
        d = Optimizer.todict(self)
        d.update(variant=self.variant, **{k: v for k, v in self.params.items()})
        return d

    # ------------------------------------------------------------ helpers
    @property
    def fast(self) -> bool:
        if self._fast_requested is False:
            return False
        ok = isinstance(self.atoms, Atoms) and isinstance(self.atoms.calc, BubbleCalculator)
        if self._fast_requested and not ok:
            raise ValueError("fast=True needs plain Atoms with a BubbleCalculator attached")
        if ok and self.atoms.constraints:  # the generic path applies them through ASE (FixAtoms, FixCartesian, ...)
            if self._fast_requested:
                raise ValueError(
                    "fast=True cannot apply ASE constraints (atoms.constraints is set); "
                    "use fast=None or False, which honours them"
                )
            return False
        return ok

    @property
    def converged_(self) -> bool:
        return self.stop_reason in ("converged", "unjammed")

    def _params_array(self) -> np.ndarray:
        p = self.params
        return np.array(
            [
                p["dt_max"],
                p.get("dt_min", 0.0),
                p["n_min"],
                p["f_inc"],
                p["f_dec"],
                p["alpha_start"],
                p["f_alpha"],
                p.get("n_negative_max", np.inf),
                -1.0 if self.maxstep is None else self.maxstep,
            ],
            dtype=np.float64,
        )

    def log(self, gradient=None) -> None:
        if self.nsteps % self.loginterval:
            return
        if gradient is None:
            gradient = self.optimizable.get_gradient()
        fmax = self.optimizable.gradient_norm(gradient)
        e = self.optimizable.get_value()
        name = self.__class__.__name__
        if self.nsteps == 0:
            self.logfile.write(f"{' ' * len(name)}  {'Step':>6} {'Time':>8} {'Energy':>22} {'fmax':>12} {'dt':>8}\n")
        t = time.localtime()
        self.logfile.write(
            f"{name}:  {self.nsteps:6d} {t[3]:02d}:{t[4]:02d}:{t[5]:02d} {e:22.15e} {fmax:12.4e} {self.dt:8.4f}\n"
        )

    # ------------------------------------------------- generic (any calc)
    def step(self, gradient=None) -> None:
        """One FIRE step through ASE's optimizable (any calculator, filters too)."""
        opt = self.optimizable
        if gradient is None:
            gradient = opt.get_gradient()
        f = -np.asarray(gradient, dtype=np.float64)
        x = opt.get_x().astype(np.float64)
        if self.v is None:
            self.v = np.zeros_like(f)
        v = self.v
        p = self.params
        n_min = p["n_min"]
        P = float(np.dot(f, v))
        if self.variant == "fire2":
            if P > 0.0:
                self.n_positive += 1
                self.n_negative = 0
                if self.n_positive > n_min:
                    self.dt = min(self.dt * p["f_inc"], p["dt_max"])
                    self.alpha *= p["f_alpha"]
            else:
                self.n_positive = 0
                self.n_negative += 1
                self.n_uphill += 1
                if self.n_negative > p["n_negative_max"]:
                    self.stop_reason = "stalled"
                    return
                if not (p["initial_delay"] and self.iteration < n_min):
                    if self.dt * p["f_dec"] >= p["dt_min"]:
                        self.dt *= p["f_dec"]
                    self.alpha = p["alpha_start"]
                x = x - 0.5 * self.dt * v
                v[:] = 0.0
            v += self.dt * f
            vnorm = math.sqrt(np.dot(v, v))
            fnorm = math.sqrt(np.dot(f, f))
            if fnorm > 0.0:
                v[:] = (1.0 - self.alpha) * v + (self.alpha * vnorm / fnorm) * f
        else:
            if self.iteration == 0:
                pass  # no power check before the first move (as ASE's FIRE)
            elif P > 0.0:
                vnorm = math.sqrt(np.dot(v, v))
                fnorm = math.sqrt(np.dot(f, f))
                v[:] = (1.0 - self.alpha) * v + (self.alpha * vnorm / fnorm) * f
                if self.n_positive > n_min:
                    self.dt = min(self.dt * p["f_inc"], p["dt_max"])
                    self.alpha *= p["f_alpha"]
                self.n_positive += 1
            else:
                self.n_uphill += 1
                v[:] = 0.0
                self.alpha = p["alpha_start"]
                self.dt *= p["f_dec"]
                self.n_positive = 0
            v += self.dt * f
        dr = (self.dt * v).reshape(-1, 3)
        if self.maxstep is not None:
            d = np.linalg.norm(dr, axis=1)
            big = d > self.maxstep
            dr[big] *= (self.maxstep / d[big])[:, None]
        opt.set_x(x + dr.ravel())
        self.iteration += 1

    def _generic_converged(self, gradient) -> bool:
        if self.optimizable.converged(gradient, self.fmax):
            self.stop_reason = "converged"
            return True
        n = len(self.atoms)
        # the floor is a foam notion (a non-negative energy that vanishes below jamming)
        foam = isinstance(getattr(self.atoms, "calc", None), BubbleCalculator)
        if foam and n and self.optimizable.get_value() / n < self.energy_floor:
            self.stop_reason = "unjammed"
            return True
        return self.stop_reason == "stalled"

    def gradient_converged(self, gradient) -> bool:
        return self._generic_converged(gradient)

    # --------------------------------------------------------- running
    def irun(self, fmax: float = 1e-10, steps: int = DEFAULT_MAX_STEPS):
        """Generator over steps, one yield per step (ASE semantics)."""
        self._check_fmax(fmax)
        self.stop_reason = None
        if not self.fast:
            yield from Optimizer.irun(self, fmax=fmax, steps=steps)
            if self.stop_reason is None:
                self.stop_reason = "steps"
            return
        yield from self._fast_irun(fmax, steps, yield_every_step=True)

    def run(self, fmax: float = 1e-10, steps: int = DEFAULT_MAX_STEPS) -> bool:
        """Minimise until max |F_i| < fmax (or unjammed); False if ``steps`` ran out first."""
        self._check_fmax(fmax)
        self.stop_reason = None
        if not self.fast:
            converged = Optimizer.run(self, fmax=fmax, steps=steps)
            if self.stop_reason is None:
                self.stop_reason = "converged" if converged else "steps"
            return self.converged_
        for _ in self._fast_irun(fmax, steps, yield_every_step=False):
            pass
        return self.converged_

    @staticmethod
    def _check_fmax(fmax: float) -> None:
        if not (np.isfinite(fmax) and fmax >= 0):  # fmax = 0: run all the steps, as ASE's optimizers do
            raise ValueError(f"fmax={fmax!r} must be finite and >= 0")

    def _next_event(self) -> int:
        """Steps until an observer or log line is due (>= 1)."""
        nxt = self.max_steps - self.nsteps
        for _, interval, _, _ in self.observers:
            if interval > 0:
                nxt = min(nxt, interval - self.nsteps % interval)
            elif -interval > self.nsteps:
                nxt = min(nxt, -interval - self.nsteps)
        if self.logfile._logfile is not None:
            nxt = min(nxt, self.loginterval - self.nsteps % self.loginterval)
        return max(int(nxt), 1)

    def _fast_irun(self, fmax: float, steps: int, yield_every_step: bool):
        atoms = self.atoms
        calc: BubbleCalculator = atoms.calc
        self.fmax = fmax
        self.max_steps = self.nsteps + steps
        st = foam_state(atoms)
        n = st.n
        box = st.box
        if self.v is None or self.v.shape != (3 * n,):
            self.v = np.zeros(3 * n)
        # Scattered input (a file from another code) runs in Z-order, with a list of its own, and is handed
        # back in the user's order at each sync (positions, forces, velocities): atoms[i] stays bubble i, as
        # an ASE optimiser must keep it, and the steps read memory locally (1.3-2x at N = 1e4-1e5).
        order = morton_order(st.positions @ box.Hinv, box.dim) if scattered_order(st) else None
        if order is None:
            nl = calc.nl
            nl.update(st.positions, st.radii, box)  # what calc.state(atoms) does, on the state validated above
            pos = st.positions.copy()
            radii = st.radii
            vel = self.v.reshape(n, 3)
            forces = atoms.get_forces().copy()
        else:
            pos = np.empty((n, 3))
            take_rows(st.positions, order, pos)
            radii = np.ascontiguousarray(st.radii[order])
            nl = VerletList(calc.nl.skin, calc.nl.cell_size)
            nl.build(pos, radii, box)
            vel = np.empty((n, 3))
            take_rows(self.v.reshape(n, 3), order, vel)
            forces = np.empty((n, 3))
            take_rows(atoms.get_forces(), order, forces)
        self._order = order
        fstate = np.array([self.dt, self.alpha, atoms.get_potential_energy()])
        istate = np.array([self.n_positive, self.n_negative, self.iteration, self.n_uphill], dtype=np.int64)
        params = self._params_array()
        status = np.full(2, -1, dtype=np.int64)
        eps = float(calc.parameters["epsilon"])
        top2 = float(np.sum(np.partition(radii, n - 2)[-2:])) if n > 1 else 0.0
        half_height = box.min_height / 2 if top2 >= box.min_height / 2 else -1.0  # two images possible
        if self.nsteps == 0:
            self.log(-forces.ravel())
            if self.trajectory is None or self._traj_is_empty():
                self.call_observers()
        if yield_every_step:  # ASE's irun yields the check of the initial state first
            if n and np.linalg.norm(forces, axis=1).max() < fmax:
                self.stop_reason = "converged"
                yield True
                return
            if n and fstate[2] / n < self.energy_floor:
                self.stop_reason = "unjammed"
                yield True
                return
            yield False
        while True:
            chunk = 1 if yield_every_step else self._next_event()
            chunk = min(chunk, max(self.max_steps - self.nsteps, 0))
            with using_threads(calc.parameters.get("threads")):
                done, stop, energy, nl.offsets, nl.partners, builds = fire_steps(
                    pos,
                    vel,
                    forces,
                    radii,
                    box.H,
                    box.Hinv,
                    box.ortho,
                    box.dim,
                    eps,
                    nl.skin,
                    nl.cell_size_arg,
                    nl.ref_positions,
                    nl.ref_radii,
                    nl._r_buffer,
                    nl.offsets,
                    nl.partners,
                    fstate,
                    istate,
                    params,
                    self.variant == "fire2",
                    bool(self.params.get("initial_delay", False)),
                    chunk,
                    fmax,
                    self.energy_floor,
                    status,
                    half_height,
                )
            nl.n_pairs = int(nl.offsets[-1])
            nl.n_builds += builds
            self.n_builds += builds
            self.dt, self.alpha = float(fstate[0]), float(fstate[1])
            self.n_positive, self.n_negative, self.iteration, self.n_uphill = (int(x) for x in istate)
            user_forces = self._sync(atoms, calc, pos, forces, energy, vel)
            if stop == COINCIDENT:
                if order is not None:
                    status[:] = np.where(status >= 0, order[status], status)
                raise_if_coincident(status, atoms.positions)
            if stop == MULTIPLE:
                self.stop_reason = REASONS[stop]
                # raises MinimumImageError, naming the pair
                check_minimum_image(atoms.arrays["radii"], box, positions=atoms.positions)
            if stop == NONFINITE:
                raise FloatingPointError(
                    f"FIRE produced a non-finite energy after {self.nsteps + done} steps (dt={self.dt:g}); "
                    "lower dt / dt_max or set maxstep"
                )
            self.nsteps += done
            if done:
                self.log(-user_forces.ravel())
                self.call_observers()
            if stop != RUNNING:
                self.stop_reason = REASONS[stop]
                yield True
                return
            if self.nsteps >= self.max_steps:
                self.stop_reason = "steps"
                yield False
                return
            if yield_every_step:
                yield False

    def _sync(self, atoms: Atoms, calc: BubbleCalculator, pos, forces, energy, vel) -> np.ndarray:
        """Write the fast-path state back so ASE sees consistent atoms and results; returns the forces as
        the user sees them (in the user's order where the steps ran in Z-order)."""
        order = self._order
        if order is None:
            atoms.positions[:] = pos
            forces = forces.copy()
        else:
            put_rows(pos, order, atoms.positions)
            user = np.empty_like(forces)
            put_rows(forces, order, user)
            forces = user
            put_rows(vel, order, self.v.reshape(-1, 3))
        calc.atoms = atoms.copy()
        calc.results = {"energy": float(energy), "free_energy": float(energy), "forces": forces}
        return forces
