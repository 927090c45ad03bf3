"""Viscous ripening dynamics (the paper's model) and quasistatic ripening.

:class:`RipeningDynamics` integrates the overdamped equation of motion
``xi dr_i/dt = F_i`` (main text, eq. damped-equation) together with the
ripening law of :mod:`ase_foam.ripening` for the volumes. xi is the viscous
damping factor; with the ripening rate alpha it fixes the Deborah number
De = xi alpha / eps.

It is an ASE :class:`~ase.md.md.MolecularDynamics`: ``attach``, ``run(steps)``,
``irun``, ``get_time``, observers, ``trajectory=``, ``logfile=`` and
``loginterval`` work as for any ASE dynamics. Many steps run inside one numba
call (forces, fluxes, update, neighbour bookkeeping, removals); Python is
entered only where an observer, a trajectory frame or a log line is due, or
when a bubble vanishes (the arrays are then compacted).

Trajectory frames (``ase_foam.io``) hold unwrapped positions, radii, volumes,
ids (tags), the energy, the properties named in ``properties`` (per-bubble
energies and stresses by default; computed only at frames) and the simulated
time in ``info['time']``. Every frame is a restart point: the neighbour list
is rebuilt there, so :meth:`RipeningDynamics.resume` from a frame continues
exactly as the uninterrupted run does.

:class:`~ase_foam.quasistatic.QuasistaticRipening` (the xi -> 0 limit, QR)
and :class:`~ase_foam.quasistatic.ImplicitRipening` (implicit Euler steps,
each a minimisation, for small xi) live in :mod:`ase_foam.quasistatic` and
are importable from here.
"""

from __future__ import annotations

import logging
import math
import os
import time
import warnings
from pathlib import Path
from typing import IO

import numpy as np
from ase import Atoms
from ase.md.md import MolecularDynamics

from . import integrators as I  # noqa: N812
from . import kernels
from .calculator import BubbleCalculator, foam_state, raise_if_coincident, z_order_in_place
from .geometry import (
    RADII,
    STOP_REASON,
    FoamInputError,
    StopReason,
    box_of,
    check_stop_rule,
    refuse_constraints,
)
from .io import (
    DEFAULT_FRAME_PROPERTIES,
    FRAME_PROPERTIES,
    FoamTrajectoryError,
    FoamTrajectoryWriter,
    count_frames,
    read,
)
from .neighbors import VerletList, compact_stages, kept_rows
from .protocols import random_positions
from .ripening import radii_from_volumes, volumes_from_radii
from .stability import REAL_STABILITY_EXTENT, lambda_max
from .threads import using_threads

_log = logging.getLogger("ase_foam")


class DynamicsDivergedError(FloatingPointError):
    """The integration became unstable (dt too large for xi, or huge overlaps)."""


class UnstableTimeStepError(ValueError):
    """dt exceeds the explicit stability limit predicted from lambda_max."""


REMOVAL_RECORDS = 4096


def default_dt(xi: float) -> float:
    """The paper's step: xi/10 for xi <= 0.01, else 0.001 (SI, Integration and stability)."""
    return xi / 10.0 if xi <= 0.01 else 1e-3


class RipeningDynamics(StopReason, MolecularDynamics):
    """Overdamped viscous dynamics of a ripening foam.

    Parameters
    ----------
    atoms : ase.Atoms
        The foam (radii in ``arrays['radii']``, ids in ``tags``). Its
        BubbleCalculator is used (one is attached if missing). Positions are
        never wrapped. The run owns the foam: vanished bubbles are dropped
        from it, and a foam handed over in scattered order (a file from
        another code; :func:`ase_foam.calculator.scattered_order`) is first
        put in Z-order, in place, ids going with their bubbles
        (:func:`ase_foam.calculator.z_order_in_place`).
    xi : float
        Viscous damping factor xi > 0 (units of eps * time / length^2). For the
        quasistatic limit xi = 0 use :class:`QuasistaticRipening`.
    alpha : float
        Ripening rate alpha >= 0 (default 0.05, the paper's).
    b_mf : float
        Mean-field ripening weight b_mf in [0, 1) (default 0.04).
    dt : float or None
        Time step (the initial one for ``bs23``). None: the paper's rule,
        xi/10 for xi <= 0.01 and 0.001 above.
    integrator : str
        "euler" (the paper's), "heun", "rk4", "bs23" (adaptive, uses
        ``rtol``), "ros1" or "ros2" (linearly implicit), see
        :mod:`ase_foam.integrators`; or "auto": the cheapest method that the
        speed-accuracy measurements say meets ``rtol`` at this xi
        (:mod:`ase_foam.autoselect`; the choice and its reason are logged and
        kept in ``auto_choice``).
    ripening : bool
        Switch ripening off for relaxation-only runs (radii then stay fixed).
    trajectory : str or Path or None
        Foam .traj written every ``loginterval`` steps (or every ``frame_dt``
        of simulated time for ``bs23``), flushed frame by frame.
    logfile : str, file or None
        Log (time, N, U/N, <a>, <z>, De, steps/s) every ``loginterval`` steps;
        "-" for stdout.
    loginterval : int or None
        Steps between frames and log lines; None gives one frame per
        ``frame_dt`` of simulated time.
    frame_dt : float
        Simulated time between frames when ``loginterval`` is None (default 1,
        the spacing of the paper's analyses).
    properties : sequence of str
        What each frame stores beyond positions, radii and energy: any of
        "energies", "stresses", "stress", "forces" (computed only at frames).
    rtol : float
        Tolerance of the adaptive method (displacement error per step in mean
        radii, relative volume error).
    stability : {"raise", "warn", "ignore"}
        What to do when an explicit fixed step exceeds c xi / lambda_max
        (c = 2 for Euler and Heun, 2.785 for RK4) at the start of the run.
    min_bubbles : int
        Stop (reason "too_few") when fewer bubbles remain (default d + 2).
    max_disp : float
        A step moving a bubble by more than this many mean radii counts as
        divergence (default 0.5).
    skin : float
        Verlet buffer of the dynamics' own neighbour list, in mean radii
        (default 0.1; speed only).
    stop_rule : {"contacts", "radii"}
        When growing bubbles end the run: "contacts" (default, the paper's
        rule) when some pair overlaps through two periodic images at once,
        stop reason "multiple_contacts" (until then every contact is the
        minimum image and the forces are exact); "radii" as soon as the two
        largest radii sum to half the box height (stop reason "spanning"),
        the earlier, stricter rule.
    shear : ase_foam.shear.ShearProtocol or None
        Shear the foam: ``SteadyShear(rate)`` or ``OscillatoryShear(gamma0,
        omega)``, flow along x, gradient along y, in a Lees-Edwards
        (tilting, remapped) cell; the drag acts on the velocity relative to
        the affine flow, ``xi (dr_i/dt - gamma_dot y_i e_x) = F_i``
        (:mod:`ase_foam.shear`). Integrators euler, heun, rk4; the sheared
        loop always applies the "contacts" stop rule. None (default): no
        shear, and no cost.
    append_trajectory : bool
        Append to an existing trajectory instead of overwriting it.
    """

    def __init__(
        self,
        atoms: Atoms,
        xi: float,
        alpha: float = 0.05,
        b_mf: float = 0.04,
        dt: float | None = None,
        integrator: str = "euler",
        ripening: bool = True,
        trajectory: str | os.PathLike | None = None,
        logfile: IO | str | None = None,
        loginterval: int | None = None,
        frame_dt: float = 1.0,
        properties: tuple[str, ...] = DEFAULT_FRAME_PROPERTIES,
        rtol: float = 1e-3,
        stability: str = "raise",
        min_bubbles: int | None = None,
        max_disp: float = 0.5,
        append_trajectory: bool = False,
        seed: int | None = None,
        skin: float = 0.1,
        stop_rule: str = "contacts",
        shear=None,
    ):
        self.stop_rule = check_stop_rule(stop_rule)
        self.shear = None
        self.auto_choice = None
        if integrator == "auto":
            from .autoselect import choose_integrator

            methods = tuple(I.METHODS) if shear is None else ("euler", "heun", "rk4")  # the sheared loop's
            self.auto_choice = choose_integrator(xi, len(atoms), rtol, methods=methods)
            integrator = self.auto_choice.method
            dt = self.auto_choice.dt if dt is None else dt
            rtol = self.auto_choice.rtol or rtol
            _log.info("integrator='auto' chose %s (dt=%s): %s", integrator, dt, self.auto_choice.reason)
        self._validate(xi, alpha, b_mf, dt, integrator, rtol, stability, max_disp, frame_dt, loginterval, properties)
        refuse_constraints(atoms, "RipeningDynamics")
        if z_order_in_place(atoms):
            _log.info(
                "the foam's %d bubbles were in scattered order: put in Z-order (ids in tags unchanged)", len(atoms)
            )
        self.xi = float(xi)
        self.alpha = float(alpha)
        self.b_mf = float(b_mf)
        self.integrator = integrator
        self.rtol = float(rtol)
        self.stability = stability
        self.max_disp = float(max_disp)
        self.properties = tuple(properties)
        dt = default_dt(self.xi) if dt is None else float(dt)
        if loginterval is None:
            if integrator in I.ADAPTIVE:
                loginterval = 1_000_000_000  # frames are placed by time instead
            else:
                loginterval = max(1, int(round(frame_dt / dt)))
        self.frame_dt = float(frame_dt) if integrator in I.ADAPTIVE else loginterval * dt
        self.loginterval = int(loginterval)
        if not isinstance(atoms.calc, BubbleCalculator):
            atoms.calc = BubbleCalculator()
        self.calc: BubbleCalculator = atoms.calc
        # a private, thin-skinned list: ripening moves bubbles slowly
        self.nl = VerletList(skin, self.calc.parameters["cell_size"])
        MolecularDynamics.__init__(
            self, atoms, timestep=dt, trajectory=None, logfile=None, loginterval=self.loginterval
        )
        self.rng = np.random.default_rng(seed)
        self.removals: list[tuple[float, int, float]] = []
        self.stop_reason: str | None = None
        self.n_force_evaluations = 0
        self.n_rebuilds = 0
        self.n_rejected = 0
        self.n_cg_iterations = 0
        self.wall_time = 0.0
        self._t_frame_last = -np.inf
        self._load_state(atoms)
        st = foam_state(atoms)
        self.min_bubbles = st.box.dim + 2 if min_bubbles is None else int(min_bubbles)
        if st.n < self.min_bubbles:
            raise FoamInputError(
                f"the foam has {st.n} bubble(s), fewer than min_bubbles={self.min_bubbles}: nothing to ripen "
                "(pass min_bubbles to run a smaller system)"
            )
        self._ripening = bool(ripening)
        self._build_params()
        self._integrate = I.advance
        if shear is not None:
            from .shear import ShearDrive

            self.shear = ShearDrive(shear, atoms, self.integrator, self.dim)
            self.shear.bind(self)
            self._integrate = self.shear.advance
        if integrator in I.EXPLICIT_FIXED and stability != "ignore":
            self.check_stability(action=stability)
        self._writer = None
        if trajectory is not None:
            path = Path(trajectory)
            mode = "a" if append_trajectory and path.exists() and path.stat().st_size > 0 else "w"
            self._writer = FoamTrajectoryWriter(path, mode)
            self.trajectory = str(path)
        self._logfile = logfile
        self._log_fh = None
        if logfile is not None:
            self._log_fh = logfile if hasattr(logfile, "write") else (None if logfile == "-" else open(logfile, "a"))
        self._log_header_written = False
        self._t_wall_last = None
        self._steps_last = 0
        self._started = False

    # ------------------------------------------------------------ set-up
    @staticmethod
    def _validate(xi, alpha, b_mf, dt, integrator, rtol, stability, max_disp, frame_dt, loginterval, properties):
        if not (np.isfinite(xi) and xi > 0):
            raise ValueError(
                f"xi={xi!r}: the damping factor must be finite and > 0 (the paper scans 1e-4 .. 1); "
                "for the quasistatic limit xi = 0 use ase_foam.dynamics.QuasistaticRipening"
            )
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha={alpha!r}: the ripening rate must be finite and >= 0 (paper: 0.05)")
        if not (np.isfinite(b_mf) and 0 <= b_mf < 1):
            raise ValueError(f"b_mf={b_mf!r}: the mean-field weight must lie in [0, 1) (paper: 0.04)")
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r}: the time step must be finite and > 0")
        if integrator not in I.METHODS:
            raise ValueError(f"integrator={integrator!r}: choose one of {sorted(I.METHODS)} or 'auto'")
        if not (np.isfinite(rtol) and 0 < rtol < 1):
            raise ValueError(f"rtol={rtol!r}: must lie in (0, 1)")
        if stability not in ("raise", "warn", "ignore"):
            raise ValueError(f"stability={stability!r}: choose 'raise', 'warn' or 'ignore'")
        if not (max_disp > 0):
            raise ValueError(f"max_disp={max_disp!r}: must be > 0 (mean radii per step)")
        if not (np.isfinite(frame_dt) and frame_dt > 0):
            raise ValueError(f"frame_dt={frame_dt!r}: must be finite and > 0")
        if loginterval is not None and int(loginterval) < 1:
            raise ValueError(f"loginterval={loginterval!r}: must be >= 1 step")
        bad = [p for p in properties if p not in FRAME_PROPERTIES]
        if bad:
            raise ValueError(f"properties {bad} unknown; frames can store {FRAME_PROPERTIES}")

    def _load_state(self, atoms: Atoms) -> None:
        st = foam_state(atoms)
        if st.n == 0:
            raise FoamInputError("cannot run dynamics on an empty foam")
        self.box = box_of(atoms, orthorhombic=False)
        self.dim = self.box.dim
        self.pos = st.positions.copy()
        self.radii = st.radii.copy()
        vol = atoms.info.pop("volumes", None)
        if vol is not None and len(vol) == st.n:
            self.vol = np.array(vol, dtype=np.float64)  # exact volumes of a resumed frame
        else:
            self.vol = np.empty(st.n)
            volumes_from_radii(self.radii, self.vol, self.dim)
        tags = atoms.get_tags()
        if st.n > 1 and np.all(tags == tags[0]):
            atoms.set_tags(np.arange(st.n))  # give ids to a foam that had none
        self.ids = atoms.get_tags().copy()
        self.fs = np.zeros(I.N_FS)
        self.fs[I.F_MEANA] = float(self.radii.mean())
        self.fs[I.F_T] = float(atoms.info.get("time", 0.0))
        dt_next = atoms.info.pop("dt_next", None)
        self.fs[I.F_DT] = float(dt_next) if (dt_next and self.integrator in I.ADAPTIVE) else self.dt
        for key in ("dynamics", "removed", "stop_reason"):
            atoms.info.pop(key, None)
        self.n_removed_before = int(atoms.info.pop("n_removed", 0))
        self.fs[I.F_TSTOP] = np.inf
        self.cnt = np.zeros(I.N_CNT, dtype=np.int64)
        self.nsteps = int(atoms.info.get("step", 0))
        self._t_origin = float(self.fs[I.F_T])
        self._n_origin = self.nsteps
        self._allocate()

    def _allocate(self, rebuild: bool = True) -> None:
        n = len(self.pos)
        # the stage slopes live in flat buffers, so that a removal compacts them in place (_compact)
        stages = I.n_stages(self.integrator)
        self._kp_flat = np.zeros(stages * n * 3)
        self._kv_flat = np.zeros(stages * n)
        self.kp = self._kp_flat.reshape(stages, n, 3)
        self.kv = self._kv_flat.reshape(stages, n)
        self.ypos = np.zeros((n, 3))
        self.yvol = np.zeros(n)
        self.rad_before = np.zeros(n)
        self.dprev = np.zeros((n, 3))
        # removals recorded by the numba loops (index, and t / last radius / step within the call);
        # the loop returns to Python before half of it is used, so one step can never overflow it
        self.removed = np.zeros(REMOVAL_RECORDS, dtype=np.int64)
        self.rem_info = np.zeros((REMOVAL_RECORDS, 3))
        self.status = np.full(2, -1, dtype=np.int64)
        self.cnt[I.C_HAVEK1] = 0
        self.fs[I.F_MEANA] = float(self.radii.mean()) if n else 0.0
        if rebuild:
            self.nl.build(self.pos, self.radii, self.box)
            self.n_rebuilds += 1

    def _build_params(self) -> None:
        prm = np.zeros(I.N_PRM)
        prm[I.P_XI] = self.xi
        prm[I.P_ALPHA] = self.alpha
        prm[I.P_BMF] = self.b_mf
        prm[I.P_EPS] = float(self.calc.parameters["epsilon"])
        prm[I.P_RIPEN] = 1.0 if self._ripening else 0.0
        prm[I.P_RTOL] = self.rtol
        prm[I.P_MAXDISP] = self.max_disp
        prm[I.P_OSC] = 12
        prm[I.P_CGTOL] = 1e-6  # relative residual: far below the O(dt^2) local error, 1.6x fewer iterations than 1e-10
        prm[I.P_CGMAX] = 500
        prm[I.P_HALFH] = self.box.min_height / 2.0
        prm[I.P_STOPRULE] = 1.0 if self.stop_rule == "contacts" else 0.0
        prm[I.P_MINB] = self.min_bubbles
        prm[I.P_DTMIN] = 1e-12 * max(self.xi, 1e-3)
        prm[I.P_DTMAX] = np.inf
        self.prm = prm
        self._t_cap = -np.inf
        self.tab = I.tableau(self.integrator)

    @property
    def ripening(self) -> bool:
        return self._ripening

    @ripening.setter
    def ripening(self, value: bool) -> None:
        self._ripening = bool(value)
        self.prm[I.P_RIPEN] = 1.0 if self._ripening else 0.0
        self.cnt[I.C_HAVEK1] = 0

    @property
    def deborah(self) -> float:
        """De = xi alpha / eps."""
        return self.xi * self.alpha / float(self.calc.parameters["epsilon"])

    def get_time(self) -> float:
        return float(self.fs[I.F_T])

    def todict(self) -> dict:
        d = self._todict()
        if self.shear is not None:
            d["shear"] = self.shear.todict()
        return d

    def _todict(self) -> dict:
        return {
            "type": "ripening-dynamics",
            "xi": self.xi,
            "alpha": self.alpha,
            "b_mf": self.b_mf,
            "dt": self.dt,
            "integrator": self.integrator,
            "ripening": self._ripening,
            "rtol": self.rtol,
            "epsilon": float(self.calc.parameters["epsilon"]),
            "loginterval": self.loginterval,
            "frame_dt": self.frame_dt,
            "properties": list(self.properties),
            "max_disp": self.max_disp,
            "min_bubbles": self.min_bubbles,
            "skin": self.nl.skin,
            "stop_rule": self.stop_rule,
        }

    # ------------------------------------------------------- stability
    def lambda_max(self) -> float:
        """Largest Hessian eigenvalue of the current state."""
        self._sync_atoms()
        return lambda_max(self.calc, self.atoms)

    def critical_dt(self) -> float:
        """Predicted largest stable step of the explicit method now: c xi / lambda_max."""
        lam = self.lambda_max()
        c = REAL_STABILITY_EXTENT.get(self.integrator, np.inf)
        return c * self.xi / lam if lam > 0 else np.inf

    def check_stability(self, action: str = "raise") -> float:
        """Compare dt with the predicted limit; raise or warn when it is exceeded."""
        dt_crit = self.critical_dt()
        if self.dt > dt_crit:
            msg = (
                f"dt={self.dt:g} exceeds the {self.integrator} stability limit "
                f"{REAL_STABILITY_EXTENT[self.integrator]:g} xi/lambda_max = {dt_crit:.4g} "
                f"(xi={self.xi:g}, lambda_max={REAL_STABILITY_EXTENT[self.integrator] * self.xi / dt_crit:.4g}); "
                f"use dt <= {0.9 * dt_crit:.3g}, or an implicit integrator ('ros2')"
            )
            if action == "raise":
                raise UnstableTimeStepError(msg)
            warnings.warn(msg, stacklevel=3)
        return dt_crit

    # ------------------------------------------------------------ running
    def _stop_time(self) -> float:
        return self.get_time()

    def _stop_size(self) -> int:
        return len(self.pos)

    def _write_stop_line(self, text: str) -> None:
        if getattr(self, "_logfile", None) is None:
            return
        if self._logfile == "-":
            print(text, end="")
        elif self._log_fh is not None:
            self._log_fh.write(text)
            self._log_fh.flush()

    @property
    def terminated(self) -> bool:
        return self.stop_reason in ("spanning", "multiple_contacts", "too_few")

    def irun(self, steps: int = 50):
        """Generator over steps, one yield per step (ASE semantics; ``run`` is the fast way)."""
        yield from self._run_gen(int(steps), every_step=True)

    def run(self, steps: int = 50) -> bool:
        """Run ``steps`` steps (accepted steps for bs23); False if the run terminated early."""
        for _ in self._run_gen(int(steps), every_step=False):
            pass
        return not self.terminated

    def _start(self) -> None:
        if not self._started:
            self._started = True
            self._events()

    def _run_gen(self, steps: int, every_step: bool):
        if self.terminated:
            yield True
            return
        self.max_steps = self.nsteps + steps
        self._start()
        yield self.nsteps >= self.max_steps
        while self.nsteps < self.max_steps and not self.terminated:
            chunk = 1 if every_step else self._steps_to_next_event()
            t_stop = self._next_frame_time() if self.integrator in I.ADAPTIVE else np.inf
            done = self._advance(chunk, t_stop)
            if done or self.terminated:
                self._events()
            yield self.nsteps >= self.max_steps or self.terminated

    def run_until(self, t_end: float) -> bool:
        """Run until the simulated time reaches ``t_end``; False if the run terminated first."""
        if self.integrator not in I.ADAPTIVE:
            remaining = int(round((t_end - self.get_time()) / self.dt))
            return self.run(max(remaining, 0))
        if self.terminated:
            return False
        self.max_steps = np.iinfo(np.int64).max // 2
        self._start()
        while self.get_time() < t_end and not self.terminated:
            t_next = min(t_end, self._next_frame_time())
            chunk = self._steps_to_next_event()
            self._advance(chunk, t_next)
            self._events()
        return not self.terminated

    def _next_frame_time(self) -> float:
        # adaptive runs always return to Python once per frame_dt, with or
        # without frames: the stability cap on the step is re-estimated there
        k = math.floor(self.get_time() / self.frame_dt + 1e-9) + 1
        return k * self.frame_dt

    def _steps_to_next_event(self) -> int:
        nxt = self.max_steps - self.nsteps
        for _, interval, _, _ in self.observers:
            if interval > 0:
                nxt = min(nxt, interval - self.nsteps % interval)
            elif -interval > self.nsteps:
                nxt = min(nxt, -interval - self.nsteps)
        if self.integrator not in I.ADAPTIVE and (self._writer is not None or self._logfile is not None):
            nxt = min(nxt, self.loginterval - self.nsteps % self.loginterval)
        return max(int(nxt), 1)

    def _update_step_cap(self) -> None:
        """bs23: cap dt at 0.9 of its stability limit, re-estimated once per frame interval."""
        if self.integrator not in I.ADAPTIVE or self.get_time() < self._t_cap + self.frame_dt * (1 - 1e-9):
            return
        self._t_cap = self.get_time()
        lam = self.lambda_max()
        c = REAL_STABILITY_EXTENT[self.integrator]
        self.prm[I.P_DTMAX] = 0.9 * c * self.xi / lam if lam > 0 else np.inf

    def _advance(self, max_steps: int, t_stop: float) -> int:
        """One numba call (repeated across removals); returns steps done."""
        total = 0
        self._update_step_cap()
        t0 = time.perf_counter()
        while total < max_steps:
            self.fs[I.F_TSTOP] = t_stop
            A, bw, be = self.tab
            with using_threads(self.calc.parameters.get("threads")):
                steps, stop, self.nl.offsets, self.nl.partners, n_removed = self._integrate(
                    I.METHODS[self.integrator],
                    A,
                    bw,
                    be,
                    self.pos,
                    self.vol,
                    self.radii,
                    self.box.H,
                    self.box.Hinv,
                    self.box.ortho,
                    self.dim,
                    self.prm,
                    self.nl.skin,
                    self.nl.cell_size_arg,
                    self.nl.ref_positions,
                    self.nl.ref_radii,
                    self.nl._r_buffer,
                    self.nl.offsets,
                    self.nl.partners,
                    self.fs,
                    self.cnt,
                    self.kp,
                    self.kv,
                    self.ypos,
                    self.yvol,
                    self.rad_before,
                    self.dprev,
                    self.removed,
                    self.rem_info,
                    self.status,
                    max_steps - total,
                )
            self.nl.n_pairs = int(self.nl.offsets[-1])
            steps_before = self.nsteps
            total += steps
            self.nsteps += steps
            if self.integrator not in I.ADAPTIVE:
                # t = t0 + n dt exactly, instead of a sum of n rounded increments
                self.fs[I.F_T] = self._t_origin + (self.nsteps - self._n_origin) * self.dt
            if stop == I.COINCIDENT:
                raise_if_coincident(self.status, self.pos)  # indices of this call's arrays
            if n_removed:
                self._compact(n_removed, steps_before)
            if stop == I.TOO_FEW or len(self.pos) < self.min_bubbles:
                self.stop_reason = "too_few"
                break
            if stop == I.REMOVAL:
                continue
            if stop == I.RUNNING:
                break
            if stop == I.TIME_REACHED:
                break
            self._handle_stop(stop)
            break
        self.wall_time += time.perf_counter() - t0
        self._collect_counters()
        return total

    def _collect_counters(self) -> None:
        self.n_force_evaluations += int(self.cnt[I.C_EVALS])
        self.n_rebuilds += int(self.cnt[I.C_BUILDS])
        self.n_rejected += int(self.cnt[I.C_REJECTED])
        self.n_cg_iterations += int(self.cnt[I.C_CGITER])
        self.cnt[I.C_CGITER] = 0
        self.cnt[I.C_EVALS] = 0
        self.cnt[I.C_BUILDS] = 0
        self.cnt[I.C_REJECTED] = 0

    def _handle_stop(self, stop: int) -> None:
        reason = I.STOP_REASONS[stop]
        t = self.get_time()
        if stop == I.SPANNING:
            self.stop_reason = STOP_REASON[self.stop_rule]
            return
        if stop == I.COINCIDENT:
            raise_if_coincident(self.status, self.pos)
        if stop == I.DIVERGED:
            self.stop_reason = "diverged"
            hint = ""
            if self.integrator in I.EXPLICIT_FIXED:
                try:
                    hint = f"; the predicted limit here is dt < {self.critical_dt():.4g}"
                except Exception:  # the state itself may be broken
                    hint = ""
            raise DynamicsDivergedError(
                f"{self.integrator} integration diverged at t={t:.6g} (step {self.nsteps}) with dt={self.dt:g}, "
                f"xi={self.xi:g}{hint}. Use a smaller dt or integrator='ros2'; frames written so far are intact"
            )
        if stop == I.SOLVER_FAILED:
            self.stop_reason = "solver"
            raise DynamicsDivergedError(
                f"{self.integrator}: the implicit solve failed at t={t:.6g} with dt={self.dt:g}, xi={self.xi:g}: "
                "the step is too long to resolve a negative curvature of the landscape; use a smaller dt"
            )
        if stop == I.DT_UNDERFLOW:
            self.stop_reason = "dt_underflow"
            raise DynamicsDivergedError(
                f"bs23: step size fell below {self.prm[I.P_DTMIN]:g} at t={t:.6g} (rtol={self.rtol:g}); "
                "the foam has extreme overlaps or rtol is too strict"
            )
        raise RuntimeError(f"unexpected stop {reason}")

    def _compact(self, n_removed: int, steps_before: int) -> None:
        """Drop the bubbles that vanished in the last numba call (left there with volume 0).

        Positions, volumes, radii, ids, the list (in place, no rebuild), the
        last step's displacements and the stage slopes are compacted alike,
        so f(y) at hand stays valid (a vanished bubble contributes exactly
        nothing) and the run goes on as if the bubbles had never been there.
        """
        gone = np.flatnonzero(self.vol <= 0.0)
        recorded = min(n_removed, len(self.removed))
        when = {}
        for m in range(recorded):
            t, a_last, step = self.rem_info[m]
            if self.integrator not in I.ADAPTIVE:
                t = self._t_origin + (steps_before + int(step) - self._n_origin) * self.dt
            when[int(self.removed[m])] = (float(t), float(a_last))
        # in the order they vanished; a loop that stopped on a full record keeps the
        # last step's radii in rad_before
        t_now = self.get_time()
        order = list(when) + [int(k) for k in gone if int(k) not in when]
        for k in order:
            t, a_last = when.get(k, (t_now, float(self.rad_before[k])))
            self.removals.append((t, int(self.ids[k]), a_last))
        keep = self.vol > 0.0
        n = len(keep)
        live = np.flatnonzero(keep)
        self.nl.drop(keep, live)
        # the loop's own arrays shrink in place (new ones cost their page faults: ~5 ms per 24 MB at N = 1e6)
        self.pos = kept_rows(self.pos, live)
        self.vol = kept_rows(self.vol, live)
        self.radii = kept_rows(self.radii, live)
        self.ids = kept_rows(self.ids, live)
        # and so do the Atoms' arrays: what `del atoms[gone]` does (the run refuses constraints, the only
        # other thing it renumbers) without its new arrays (34 of the compaction's 121 ms at N = 1e6)
        arrays = self.atoms.arrays
        for name in list(arrays):
            a = arrays[name]
            arrays[name] = kept_rows(a, live) if a.dtype.kind in "biuf" else a[live]
        self._sync_atoms()
        # The stage slopes and scratch shrink in place: a fresh zeroed set of them (up to 4 stages of
        # slopes) cost ~20 ms per call at N = 1e5, more than 20 Euler steps, paid at every
        # observer call of a run whose bubbles vanish.
        m = len(live)
        stages = self.kp.shape[0]
        compact_stages(self._kp_flat, stages, n, live, 3)
        compact_stages(self._kv_flat, stages, n, live, 1)
        self.kp = self._kp_flat[: stages * m * 3].reshape(stages, m, 3)
        self.kv = self._kv_flat[: stages * m].reshape(stages, m)
        self.dprev = kept_rows(self.dprev, live)
        for name in ("ypos", "yvol", "rad_before"):  # scratch: zeroed as when allocated
            shrunk = getattr(self, name)[:m]
            shrunk[:] = 0.0
            setattr(self, name, shrunk)
        self.removed[:] = 0
        self.rem_info[:] = 0.0
        self.status[:] = -1
        self.calc.results = {}
        self.calc.atoms = None

    # ------------------------------------------------------------ output
    def _sync_atoms(self) -> None:
        """Write the numba state into the Atoms (positions, radii, volumes, time)."""
        atoms = self.atoms
        if len(atoms) != len(self.pos):
            raise RuntimeError("internal error: atoms and state out of step")
        atoms.positions[:] = self.pos
        if self._ripening:
            radii_from_volumes(self.vol, self.radii, self.dim)
        atoms.arrays[RADII][:] = self.radii
        atoms.info["time"] = self.get_time()
        atoms.info["step"] = int(self.nsteps)
        if self.shear is not None:
            self.shear.sync(atoms, self.get_time())

    def _frame_results(self) -> dict:
        """Energy (and requested properties) of the current state, computed now."""
        n = len(self.pos)
        want_e = "energies" in self.properties
        want_s = "stress" in self.properties
        want_b = "stresses" in self.properties
        forces = np.zeros((n, 3))
        energies = np.zeros(n if want_e else 0)
        virial = np.zeros(6)
        bubble = np.zeros((n if want_b else 0, 6))
        status = np.full(2, -1, dtype=np.int64)
        energy = kernels.pair_properties(
            self.pos,
            self.radii,
            self.box.H,
            self.box.Hinv,
            self.box.ortho,
            self.nl.offsets,
            self.nl.partners,
            float(self.prm[I.P_EPS]),
            forces,
            energies,
            virial,
            bubble,
            want_e,
            want_s,
            want_b,
            status,
        )
        raise_if_coincident(status, self.pos)
        res = {"energy": energy, "free_energy": energy, "forces": forces}
        if want_e:
            res["energies"] = energies
        if want_s:
            res["stress"] = -virial / self.box.measure
        if want_b:
            res["stresses"] = -bubble / self.box.measure
        return res

    def _events(self) -> None:
        """Frames, log lines and observers due at the current step."""
        self._sync_atoms()
        self.calc.atoms = self.atoms.copy()
        if self._frame_due():
            # Every frame is a restart point: rebuild the list here so that a
            # resumed run sums forces in the same order as the uninterrupted one.
            self.nl.build(self.pos, self.radii, self.box)
            self.n_rebuilds += 1
            self.cnt[I.C_HAVEK1] = 0
            self.kp[1:] = 0.0  # implicit solves restart cold here too (their warm start lives in kp)
            res = self._frame_results()
            self.calc.results = res
            self._write_frame(res)
        elif self.cnt[I.C_HAVEK1]:
            # f(y) of the current state is at hand: no extra force pass for observers
            e = float(self.fs[I.F_ENERGY])
            self.calc.results = {"energy": e, "free_energy": e, "forces": self.xi * self.kp[0]}
        else:
            self.calc.results = {}
        if self._log_due():
            self._log(self.atoms.get_potential_energy())
        self.call_observers()

    def _frame_due(self) -> bool:
        if self._writer is None:
            return False
        t = self.get_time()
        if t <= self._t_frame_last:
            return False
        if self.integrator in I.ADAPTIVE:
            k = round(t / self.frame_dt)
            return abs(t - k * self.frame_dt) <= 1e-9 * self.frame_dt
        return self.nsteps % self.loginterval == 0

    def _log_due(self) -> bool:
        if self._logfile is None:
            return False
        if self.integrator in I.ADAPTIVE:
            t = self.get_time()
            return abs(t - round(t / self.frame_dt) * self.frame_dt) <= 1e-9 * self.frame_dt
        return self.nsteps % self.loginterval == 0

    def _write_frame(self, res: dict) -> None:
        atoms = self.atoms
        atoms.info["volumes"] = self.vol.copy()
        atoms.info["dynamics"] = self.todict()
        atoms.info["dt_next"] = float(self.fs[I.F_DT])
        atoms.info["rng_state"] = self.rng.bit_generator.state
        atoms.info["n_removed"] = self.n_removed_before + len(self.removals)
        atoms.info["removed"] = [list(r) for r in self.removals if r[0] > self._t_frame_last]
        saved = atoms.calc
        from ase.calculators.singlepoint import SinglePointCalculator

        keep = {k: v for k, v in res.items() if k in self.properties or k in ("energy", "free_energy")}
        atoms.calc = SinglePointCalculator(atoms, **keep)
        try:
            self._writer.write(atoms)
        finally:
            atoms.calc = saved
            for key in ("volumes", "dynamics", "dt_next", "rng_state", "removed", "n_removed"):
                atoms.info.pop(key, None)
        self._t_frame_last = self.get_time()

    def _log(self, energy: float) -> None:
        n = len(self.pos)
        z = np.zeros(n, dtype=np.int64)
        kernels.count_contacts(
            self.pos, self.radii, self.box.H, self.box.Hinv, self.box.ortho, self.nl.offsets, self.nl.partners, z
        )
        now = time.perf_counter()
        rate = 0.0
        if self._t_wall_last is not None and now > self._t_wall_last:
            rate = (self.nsteps - self._steps_last) / (now - self._t_wall_last)
        self._t_wall_last, self._steps_last = now, self.nsteps
        lines = []
        if not self._log_header_written:
            if self.auto_choice is not None:
                lines.append(f"# integrator auto: {self.integrator} ({self.auto_choice.reason})\n")
            lines.append(
                f"{'time':>12} {'step':>12} {'N':>6} {'U/N':>14} {'<a>':>9} {'<z>':>7} {'De':>9} {'steps/s':>10}\n"
            )
            self._log_header_written = True
        lines.append(
            f"{self.get_time():12.4f} {self.nsteps:12d} {n:6d} {energy / n:14.6e} {self.radii.mean():9.5f} "
            f"{z.mean():7.3f} {self.deborah:9.2e} {rate:10.0f}\n"
        )
        text = "".join(lines)
        if self._logfile == "-":
            print(text, end="")
        elif self._log_fh is not None:
            self._log_fh.write(text)
            self._log_fh.flush()

    # --------------------------------------------------- perturbations
    def scramble(self, seed: int | None = None) -> None:
        """Replace positions by uniform random ones (radii and ids kept), the paper's mechanical perturbation."""
        rng = self.rng if seed is None else np.random.default_rng(seed)
        self._sync_atoms()
        self.pos = np.ascontiguousarray(random_positions(self.atoms, rng))
        self.atoms.positions[:] = self.pos
        self.dprev[:] = 0.0
        self.cnt[I.C_OSC] = 0
        self.nl.build(self.pos, self.radii, self.box)
        self.cnt[I.C_HAVEK1] = 0

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._log_fh is not None and not hasattr(self._logfile, "write"):
            self._log_fh.close()
        self._log_fh = None
        super().close()

    # ------------------------------------------------------------ resume
    @classmethod
    def resume(cls, trajectory: str | os.PathLike, **overrides) -> RipeningDynamics:
        """Continue a run from the last good frame of its trajectory (appending to it).

        Parameters are taken from the frame; ``overrides`` may change any
        constructor argument (e.g. ``logfile``).
        """
        path = Path(trajectory)
        if not path.exists() or count_frames(path) == 0:
            raise FoamTrajectoryError(f"{path}: no frame to resume from")
        atoms = read(path, -1)
        params = atoms.info.get("dynamics")
        if not isinstance(params, dict) or params.get("type") != "ripening-dynamics":
            raise FoamTrajectoryError(f"{path}: last frame holds no RipeningDynamics parameters; cannot resume")
        kwargs = {
            k: params[k]
            for k in (
                "xi",
                "alpha",
                "b_mf",
                "dt",
                "integrator",
                "ripening",
                "rtol",
                "loginterval",
                "frame_dt",
                "max_disp",
                "min_bubbles",
            )
        }
        kwargs["stop_rule"] = params.get("stop_rule", "radii")  # frames from before the option used radii
        kwargs["properties"] = tuple(params["properties"])
        kwargs["skin"] = params.get("skin", 0.1)
        if params.get("shear"):
            from .shear import shear_from_dict

            kwargs["shear"] = shear_from_dict(params["shear"])
        kwargs.update(stability="ignore", trajectory=path, append_trajectory=True)
        kwargs.update(overrides)
        atoms.calc = BubbleCalculator(epsilon=params.get("epsilon", 1.0))
        rng_state = atoms.info.pop("rng_state", None)
        dyn = cls(atoms, **kwargs)
        if rng_state is not None:
            dyn.rng.bit_generator.state = rng_state
        dyn._t_frame_last = dyn.get_time()
        dyn._started = True  # the frame we resume from is already in the file
        return dyn


from .quasistatic import ImplicitRipening, QuasistaticRipening  # noqa: E402 (re-exported)

__all__ = [
    "DynamicsDivergedError",
    "ImplicitRipening",
    "QuasistaticRipening",
    "RipeningDynamics",
    "UnstableTimeStepError",
    "default_dt",
    "make_ripening",
    "resume_ripening",
]


def make_ripening(
    atoms: Atoms, xi: float, integrator: str = "euler", rtol: float = 1e-3, atol: float | None = None, **kwargs
):
    """The viscous ripening dynamics for ``integrator``: RipeningDynamics or ImplicitRipening.

    ``integrator="implicit"`` gives :class:`ImplicitRipening` with ``atol``
    (default: its own, 3e-4), ``"bdf2"`` the same at second order (``order=2``);
    RipeningDynamics-only arguments such as ``dt``
    or ``stability`` are dropped. ``"auto"`` chooses among all methods,
    implicit included, the cheapest that meets ``rtol`` by the measured rules
    (:mod:`ase_foam.autoselect`); anything else is a :class:`RipeningDynamics`
    integrator.
    """
    if kwargs.get("shear") is not None:
        # ImplicitRipening has no shear; "auto" then chooses among the sheared loop's methods
        if integrator in ("implicit", "bdf2"):
            raise ValueError(f"integrator={integrator!r} (ImplicitRipening) has no shear; use euler, heun or rk4")
        return RipeningDynamics(atoms, xi=xi, integrator=integrator, rtol=rtol, **kwargs)
    if integrator == "auto":
        from .autoselect import choose_integrator

        choice = choose_integrator(xi, len(atoms), rtol)
        _log.info("integrator='auto' chose %s: %s", choice.method, choice.reason)
        integrator = choice.method
        if choice.dt is not None and kwargs.get("dt") is None:
            kwargs["dt"] = choice.dt
        if integrator in ("implicit", "bdf2"):
            atol = choice.rtol if atol is None else atol
        else:
            rtol = choice.rtol or rtol
    if integrator == "bdf2":
        integrator, kwargs["order"] = "implicit", 2
    if integrator == "implicit":
        keep = ("alpha", "b_mf", "trajectory", "logfile", "frame_dt", "properties", "min_bubbles", "append_trajectory")
        if not kwargs.pop("ripening", True):
            # no flux at all: volumes are constant to round-off, the steps are pure viscous relaxation
            kwargs["alpha"] = 0.0
        if atol is not None:
            kwargs["atol"] = atol
        extra = ("atol", "stop_rule", "order")
        return ImplicitRipening(atoms, xi=xi, **{k: v for k, v in kwargs.items() if k in keep + extra})
    return RipeningDynamics(atoms, xi=xi, integrator=integrator, rtol=rtol, **kwargs)


def resume_ripening(trajectory: str | os.PathLike, **overrides):
    """Resume whichever viscous dynamics wrote ``trajectory`` (RipeningDynamics or ImplicitRipening)."""
    atoms = read(trajectory, -1)
    kind = (atoms.info.get("dynamics") or {}).get("type")
    cls = ImplicitRipening if kind == ImplicitRipening.kind else RipeningDynamics
    return cls.resume(trajectory, **overrides)
