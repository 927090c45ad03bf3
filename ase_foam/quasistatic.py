"""Ripening by minimisation: quasistatic ripening (xi = 0) and implicit Euler steps (small xi).

Quasistatic ripening (QR, the paper's xi = De = 0 model) repeats: a ripening
step of the volumes from the contacts of the current energy minimum, then a
minimisation to the next minimum. :class:`QuasistaticRipening` does exactly
that, with the minimiser of :func:`ase_foam.minimize.minimize`.

At small but finite xi the overdamped equation ``xi dr/dt = F`` is stiff:
explicit Euler is stable only for dt < 2 xi / lambda_max (~xi / 3), while the
foam, away from its avalanches, just follows its slowly moving minimum. One
implicit (backward) Euler step over a time h,

    xi (r_{n+1} - r_n) / h = F(r_{n+1}),

is the stationarity condition of the *minimising movement*

    r_{n+1} = argmin_r  U(r; a_{n+1}) + (xi / 2h) |r - r_n|^2,

so it is a minimisation too: QR is its h -> infinity limit (or xi -> 0), and
for xi / h >> lambda_max it is the explicit dynamics. The step is
unconditionally stable (U + the proximal term can only decrease), and the
proximal term makes each minimisation strongly convex at small h, so
conjugate gradients (:func:`ase_foam.minimize.proximal_relax`) solve it fast.
:class:`ImplicitRipening` chooses h adaptively from the standard error
estimate of backward Euler, ``|r''| h^2 / 2 ~ (h / 2 xi) |F_{n+1} - F_n|``,
per bubble: long steps while the foam tracks its minimum, steps down to the
paper's xi / 10 through an avalanche. The volumes advance by explicit Euler
from the contacts at the start of each step, as in QR (the ripening law is
not stiff: its rate is alpha ~ 0.05).

Both classes are ASE :class:`~ase.md.md.MolecularDynamics`: ``run(steps)``,
``run_until(t)``, ``attach``, ``trajectory=``, ``logfile=``. A *step* is one
ripening step ``dt`` (QR) or one frame interval ``frame_dt`` (implicit, made
of as many adaptive sub-steps as the error control needs); every step ends
with a frame when ``trajectory`` is given, and every frame is a restart point
(:meth:`QuasistaticRipening.resume`).
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import numpy as np
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator
from ase.md.md import MolecularDynamics

from . import kernels
from .calculator import BubbleCalculator, FoamState, foam_state, raise_if_coincident, z_order_in_place
from .geometry import (
    RADII,
    STOP_REASON,
    MinimumImageError,
    StopReason,
    box_of,
    check_stop_rule,
    refuse_constraints,
)
from .io import DEFAULT_FRAME_PROPERTIES, FoamTrajectoryError, FoamTrajectoryWriter, count_frames, read
from .minimize import MINIMIZERS, jacobi_preconditioner, minimize, proximal_relax
from .neighbors import max_image_contacts
from .protocols import random_positions
from .ripening import apply_rate_law, radii_from_volumes, remove_vanished, volumes_from_radii


class QuasistaticRipening(StopReason, MolecularDynamics):
    """Quasistatic ripening (QR, xi -> 0): ripen the radii at a minimum, then relax to the next one.

    Each step (of simulated time ``dt``) takes the contacts of the current
    energy minimum, advances the volumes by one explicit Euler step of the
    ripening law, removes vanished bubbles (volume conserved), and relaxes
    the positions to max |F_i| < ``fmax``. Every stored frame is therefore a
    minimum. ``dt`` controls the ripening step; results converge as dt -> 0
    (docs/protocols.md gives the table).

    The relaxation is the paper's FIRE (``minimizer="fire"``) or, by
    default, the same FIRE until max |F_i| < ``switch_fmax`` followed by
    conjugate gradients into the minimum (``"fire+cg"``,
    :func:`ase_foam.minimize.minimize`): rearrangements follow FIRE's path,
    only the slow final descent inside the basin is done by CG, with the same
    minima and, measured at N = 1000, 14x less wall time per unit of simulated
    time (benchmarks/results/regime_speed.json).

    Parameters
    ----------
    atoms : ase.Atoms
        The foam; relaxed to its nearest minimum before the first step. The
        run owns it: vanished bubbles are dropped from it, and a foam in
        scattered order is first put in Z-order in place, ids (tags) going
        with their bubbles (:func:`ase_foam.calculator.z_order_in_place`).
    dt : float
        Ripening time per step (default 0.1).
    alpha, b_mf : float
        Ripening rate and mean-field weight (defaults 0.05, 0.04).
    fmax : float
        Force tolerance of every minimum (default 1e-10, units eps / length).
    minimizer : {"fire+cg", "fire"}
        How each minimum is reached (see above); "fire" is the paper's protocol.
    variant : {"fire2", "fire"}
        FIRE 2.0 (default) or the original FIRE of Bitzek et al. (2006), the
        one the paper cites.
    switch_fmax : float
        Force below which CG takes over from FIRE ("fire+cg" only; default 1e-5).
    trajectory, logfile, loginterval
        Frames and log lines every ``loginterval`` steps.
    properties : sequence of str
        Per-frame properties, as for :class:`~ase_foam.dynamics.RipeningDynamics`.
    min_bubbles : int or None
        Stop ("too_few") below this many bubbles (default d + 2).
    append_trajectory : bool
        Append to an existing trajectory (resume) instead of overwriting it.
    fire_steps : int
        Budget of minimiser steps per minimum.
    fmax_floor : float or None
        A minimisation that ends short of ``fmax`` (its step budget used up,
        or stalled) is accepted where max |F_i| is below this (default 1e-8,
        100 x the default ``fmax``): the step is counted in ``loose_minima``
        and a warning names it. A bubble with fewer than d + 1 contacts is
        not held rigidly, and can crawl towards its minimum along a flat
        (quartic) direction that no step budget finishes: a 3D QR run at
        N = 1000 met one at t = 201.4 (max |F_i| = 3e-9 on a bubble with 3
        contacts after 1e7 steps). Once below the floor, the FIRE that takes
        over after a CG stall gets at most 1e5 more steps rather than the
        rest of ``fire_steps`` (:func:`~ase_foam.minimize.minimize`'s
        ``stalled_fmax``; the same steps as before wherever FIRE finished
        within them): such a step took ~10 s instead of ~8 min. Above the
        floor, or with None, the run stops with an error naming the bubble.
    stop_rule : {"contacts", "radii"}
        "contacts" (default, the paper's rule): the run ends when a pair of
        bubbles overlaps through two periodic images at once (stop reason
        "multiple_contacts"); "radii": when a_1 + a_2 reaches half the box
        height ("spanning"), the stricter earlier rule.
    """

    kind = "quasistatic-ripening"

    def __init__(
        self,
        atoms: Atoms,
        dt: float = 0.1,
        alpha: float = 0.05,
        b_mf: float = 0.04,
        fmax: float = 1e-10,
        minimizer: str = "fire+cg",
        variant: str = "fire2",
        switch_fmax: float = 1e-5,
        trajectory: str | os.PathLike | None = None,
        logfile: IO | str | None = None,
        loginterval: int = 1,
        properties: tuple[str, ...] = DEFAULT_FRAME_PROPERTIES,
        min_bubbles: int | None = None,
        append_trajectory: bool = False,
        fire_steps: int = 10_000_000,
        stop_rule: str = "contacts",
        fmax_floor: float | None = 1e-8,
    ):
        _check_positive(dt=dt, fmax=fmax, switch_fmax=switch_fmax)
        if fmax_floor is not None and not (np.isfinite(fmax_floor) and fmax_floor > 0):
            raise ValueError(f"fmax_floor={fmax_floor!r}: must be finite and > 0, or None (no loose minima)")
        self.stop_rule = check_stop_rule(stop_rule)
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha={alpha!r}: must be finite and >= 0")
        if not (np.isfinite(b_mf) and 0 <= b_mf < 1):
            raise ValueError(f"b_mf={b_mf!r}: must lie in [0, 1)")
        if minimizer not in MINIMIZERS:
            raise ValueError(f"minimizer={minimizer!r}: choose one of {MINIMIZERS}")
        if variant not in ("fire2", "fire"):
            raise ValueError(f"variant={variant!r}: choose 'fire2' (FIRE 2.0) or 'fire' (Bitzek et al. 2006)")
        refuse_constraints(atoms, type(self).__name__)
        z_order_in_place(atoms)  # the run owns its foam (it drops vanished bubbles): scattered input is sorted
        if not isinstance(atoms.calc, BubbleCalculator):
            atoms.calc = BubbleCalculator()
        self.calc = atoms.calc
        MolecularDynamics.__init__(self, atoms, timestep=dt, trajectory=None, logfile=None, loginterval=loginterval)
        self.loginterval = int(loginterval)
        self.alpha, self.b_mf, self.fmax = float(alpha), float(b_mf), float(fmax)
        self.minimizer, self.variant, self.switch_fmax = minimizer, variant, float(switch_fmax)
        self.properties = tuple(properties)
        self.fire_steps = int(fire_steps)
        self.fmax_floor = None if fmax_floor is None else float(fmax_floor)
        self.loose_minima: list[tuple[float, float]] = []  # (time, max |F_i|) of the minima accepted above fmax
        self.time = float(atoms.info.get("time", 0.0))
        self.nsteps = int(atoms.info.get("step", 0))
        self.box = box_of(atoms)
        self.dim = self.box.dim
        self.min_bubbles = self.dim + 2 if min_bubbles is None else int(min_bubbles)
        self.removals: list[tuple[float, int, float]] = []
        self.stop_reason: str | None = None
        self.fire_steps_total = 0
        self.cg_steps_total = 0
        vol = atoms.info.pop("volumes", None)
        radii = atoms.arrays[RADII]
        self.vol = np.array(vol, dtype=float) if vol is not None and len(vol) == len(atoms) else np.empty(len(atoms))
        if vol is None or len(vol) != len(atoms):
            volumes_from_radii(np.asarray(radii, dtype=float), self.vol, self.dim)
        self._writer = None
        if trajectory is not None:
            path = Path(trajectory)
            mode = "a" if append_trajectory and path.exists() and path.stat().st_size > 0 else "w"
            self._writer = FoamTrajectoryWriter(path, mode)
            self.attach(self._write_frame, interval=loginterval)
        self._log_target = logfile
        self._log_header_written = False
        if logfile is not None:
            self.attach(self._log, interval=loginterval)
        self._relax()

    # ------------------------------------------------------------ state
    def get_time(self) -> float:
        return self.time

    @property
    def terminated(self) -> bool:
        return self.stop_reason is not None

    def _stop_time(self) -> float:
        return self.time

    def _stop_size(self) -> int:
        return len(self.atoms)

    def _write_stop_line(self, text: str) -> None:
        target = getattr(self, "_log_target", None)
        if target is None:
            return
        if target == "-":
            print(text, end="")
        elif hasattr(target, "write"):
            target.write(text)
        else:
            with open(target, "a") as fh:
                fh.write(text)

    def todict(self) -> dict:
        return {
            "type": self.kind,
            "dt": self.dt,
            "alpha": self.alpha,
            "b_mf": self.b_mf,
            "fmax": self.fmax,
            "minimizer": self.minimizer,
            "variant": self.variant,
            "switch_fmax": self.switch_fmax,
            "loginterval": self.loginterval,
            "properties": list(self.properties),
            "min_bubbles": self.min_bubbles,
            "epsilon": float(self.calc.parameters["epsilon"]),
            "stop_rule": self.stop_rule,
            "fmax_floor": self.fmax_floor,
        }

    @classmethod
    def resume(cls, trajectory: str | os.PathLike, **overrides) -> QuasistaticRipening:
        """Continue a run from the last good frame of its trajectory (appending to it).

        The frame is a stored minimum (or, for :class:`ImplicitRipening`, the
        exact state at a frame time), so the continuation is bit-identical to
        an uninterrupted run. ``overrides`` may change constructor arguments.
        """
        path = Path(trajectory)
        if not path.exists() or count_frames(path) == 0:
            raise FoamTrajectoryError(f"{path}: no frame to resume from")
        atoms = read(path, -1)
        params = atoms.info.get("dynamics")
        if not isinstance(params, dict) or params.get("type") != cls.kind:
            raise FoamTrajectoryError(f"{path}: last frame holds no {cls.__name__} parameters; cannot resume")
        kwargs = {k: v for k, v in params.items() if k not in ("type", "epsilon", "properties", "h")}
        if cls.kind == QuasistaticRipening.kind:
            kwargs.setdefault("minimizer", "fire")  # frames from before the option were FIRE's
        kwargs.setdefault("stop_rule", "radii")  # and used the strict rule
        if cls.kind == ImplicitRipening.kind:
            kwargs.setdefault("order", 1)  # frames from before BDF2 were backward Euler's
        if "properties" in params:
            kwargs["properties"] = tuple(params["properties"])
        kwargs.update(trajectory=path, append_trajectory=True)
        kwargs.update(overrides)
        atoms.calc = BubbleCalculator(epsilon=params.get("epsilon", 1.0))
        removed = atoms.info.pop("removed", [])
        dyn = cls(atoms, **kwargs)
        dyn.removals = [tuple(r) for r in removed]
        if "h" in params:
            dyn.h = float(params["h"])
        dyn._started = True  # the frame we resume from is already in the file
        if isinstance(dyn, ImplicitRipening):
            dyn._load_history()
        return dyn

    # ------------------------------------------------------- stepping
    def _relax(self) -> None:
        res = minimize(
            self.atoms,
            fmax=self.fmax,
            minimizer=self.minimizer,
            switch_fmax=self.switch_fmax,
            steps=self.fire_steps,
            variant=self.variant,
            stalled_fmax=self.fmax_floor,  # below the floor FIRE's crawl after a CG stall is bounded
        )
        if not res.converged:
            self._accept_or_raise(res)
        self.fire_steps_total += res.fire_steps
        self.cg_steps_total += res.cg_steps
        self.last_work = (res.fire_steps, res.cg_steps)

    def _accept_or_raise(self, res) -> None:
        """A minimisation that ended short of fmax: a loose minimum below ``fmax_floor``, else an error."""
        forces = self.atoms.get_forces()
        norms = np.sqrt((forces**2).sum(axis=1))
        worst = int(np.argmax(norms))
        f_top = float(norms[worst])
        if self.fmax_floor is not None and f_top < self.fmax_floor:
            self.loose_minima.append((self.time, f_top))
            warnings.warn(
                f"QR minimum at t = {self.time:g} accepted at max|F| = {f_top:.2g} (fmax {self.fmax:g}, floor "
                f"{self.fmax_floor:g}; the minimiser ended '{res.reason}' after {res.steps} steps): "
                f"{self._bubble_note(worst)}",
                stacklevel=3,
            )
            return
        raise RuntimeError(
            f"QR minimisation at t = {self.time:g} ended '{res.reason}' after {res.steps} steps at max|F| = "
            f"{f_top:.2g}, short of fmax = {self.fmax:g} and of fmax_floor = {self.fmax_floor}: "
            f"{self._bubble_note(worst)}; raise fire_steps or fmax_floor, or check the foam"
        )

    def _bubble_note(self, i: int) -> str:
        """Which bubble carries the largest force, and its contacts (fewer than d + 1: not held rigidly)."""
        z = int(self.calc.get_coordination(self.atoms)[i])
        tag = int(self.atoms.get_tags()[i])
        a = float(self.atoms.arrays[RADII][i])
        return f"the largest force is on bubble {i} (id {tag}, radius {a:.3g}) with {z} contacts"

    def _state(self):
        """The validated arrays of the current state, neighbour list up to date."""
        return self.calc.state(self.atoms)

    def _forces_and_rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Forces and dV_i/dt at the current positions and radii (one fused pass)."""
        st = self._state()
        nl = self.calc.nl
        n = st.n
        forces = np.zeros((n, 3))
        pair = np.zeros(n)
        status = np.full(2, -1, dtype=np.int64)
        kernels.forces_flux(
            st.positions,
            st.radii,
            1.0 / st.radii,
            st.box.H,
            st.box.Hinv,
            st.box.ortho,
            self.dim,
            nl.offsets,
            nl.partners,
            float(self.calc.parameters["epsilon"]),
            forces,
            pair,
            status,
        )
        raise_if_coincident(status, st.positions)
        dv = np.zeros(n)
        apply_rate_law(pair, st.radii, float(st.radii.mean()), self.alpha, self.b_mf, dv)
        return forces, dv

    def _ripen(self, h: float, dv: np.ndarray) -> bool:
        """Advance the volumes by h dV/dt, remove vanished bubbles; False if the run must stop."""
        atoms = self.atoms
        radii = atoms.arrays[RADII].copy()
        self.vol += h * dv
        self.time += h
        if np.any(self.vol <= 0.0):
            removed = np.zeros(len(self.vol), dtype=np.int64)
            box = self.box
            remove_vanished(self.vol, atoms.positions, radii, box.H, box.Hinv, box.ortho, removed, 0)
            gone = np.flatnonzero(self.vol <= 0.0)
            tags = atoms.get_tags()
            for k in gone:
                self.removals.append((self.time, int(tags[k]), float(radii[k])))
            keep = self.vol > 0.0
            del atoms[gone.tolist()]
            self.vol = self.vol[keep]
            self._removed_in_step = True
        new_radii = np.empty(len(self.vol))
        _, top1, top2 = radii_from_volumes(self.vol, new_radii, self.dim)
        self._top_pair = float(top1 + top2)
        atoms.arrays[RADII][:] = new_radii
        atoms.info["time"] = self.time
        if len(atoms) < self.min_bubbles:
            self.stop_reason = "too_few"
            return False
        return not self._ends_run(top1, top2)

    def _ends_run(self, top1: float | None = None, top2: float | None = None) -> bool:
        """Apply the stop rule (see ``stop_rule``) to the current state; True if the run ends here."""
        box = self.box
        if top1 is None:
            a = self.atoms.arrays[RADII]
            top1, top2 = np.partition(a, len(a) - 2)[-2:][::-1] if len(a) > 1 else (a.max(), 0.0)
        half = box.min_height / 2
        if top1 + top2 < half:
            return False
        if self.stop_rule == "contacts":
            pos = np.ascontiguousarray(self.atoms.positions)
            a = self.atoms.arrays[RADII]
            if max_image_contacts(pos, a, box.H, box.Hinv, box.ortho, self.dim, half, float(top1)) < 2:
                return False
        self.stop_reason = STOP_REASON[self.stop_rule]
        return True

    def _restart_point(self) -> None:
        """Make this state a restart point: the continuation from here must not depend on history.

        A resumed run starts with a fresh neighbour list and no cached
        results; so does every step of the uninterrupted one (the list order
        sets the order of summation, and with it the last bits).
        """
        st = foam_state(self.atoms)
        self.calc.nl.build(st.positions, st.radii, st.box)
        self.calc.reset()

    def step(self) -> None:
        if self.terminated:
            return
        self._restart_point()
        _, dv = self._forces_and_rates()
        if self._ripen(self.dt, dv):
            with self._second_contact_ends_run():
                self._relax()
            if not self.terminated:
                self._ends_run()

    @contextmanager
    def _second_contact_ends_run(self):
        """A relaxation that brings two large bubbles into a second contact ends the run (paper's rule)."""
        try:
            yield
        except MinimumImageError:
            if self.stop_rule != "contacts":
                raise
            self.stop_reason = STOP_REASON["contacts"]

    def irun(self, steps: int = 50):
        self.max_steps = self.nsteps + steps
        if self.nsteps == 0 or not getattr(self, "_started", False):
            self._started = True
            self.call_observers()
        yield self.terminated
        while self.nsteps < self.max_steps and not self.terminated:
            self.step()
            if self.terminated:
                break
            self.nsteps += 1
            self.atoms.info["step"] = self.nsteps
            self.call_observers()
            yield False

    def run(self, steps: int = 50) -> bool:
        for _ in self.irun(steps):
            pass
        return not self.terminated

    def run_until(self, t_end: float) -> bool:
        return self.run(max(int(round((t_end - self.time) / self.dt)), 0))

    def scramble(self, seed: int | None = None) -> None:
        """Random positions (radii, ids kept), then relax to the first minimum: the mechanical perturbation."""
        self.atoms.positions = random_positions(self.atoms, np.random.default_rng(seed))
        self._relax()

    # ------------------------------------------------------ frames, log
    def _write_frame(self) -> None:
        atoms = self.atoms
        res = {"energy": atoms.get_potential_energy()}
        for prop, getter in (
            ("energies", atoms.get_potential_energies),
            ("stresses", atoms.get_stresses),
            ("stress", atoms.get_stress),
            ("forces", atoms.get_forces),
        ):
            if prop in self.properties:
                res[prop] = getter()
        saved = atoms.calc
        atoms.info["volumes"] = self.vol.copy()
        atoms.info["dynamics"] = self.todict()
        atoms.info["time"] = self.time
        atoms.info["step"] = self.nsteps
        atoms.info["removed"] = [list(r) for r in self.removals]
        atoms.calc = SinglePointCalculator(atoms, **res)
        try:
            self._writer.write(atoms)
        finally:
            atoms.calc = saved
            for key in ("volumes", "dynamics", "removed"):
                atoms.info.pop(key, None)

    def _log(self) -> None:
        atoms = self.atoms
        n = len(atoms)
        z = self.calc.get_coordination(atoms)
        line = ""
        if not self._log_header_written:
            line = f"# {'time':>10} {'step':>8} {'N':>6} {'U/N':>14} {'<a>':>9} {'<z>':>7} {'work':>17}\n"
            self._log_header_written = True
        a, b = self.last_work
        line += (
            f"{self.time:12.4f} {self.nsteps:8d} {n:6d} {atoms.get_potential_energy() / n:14.6e} "
            f"{atoms.arrays[RADII].mean():9.5f} {z.mean():7.3f} {a:8d} {b:8d}\n"
        )
        if self._log_target == "-":
            print(line, end="")
        elif hasattr(self._log_target, "write"):
            self._log_target.write(line)
        else:
            with open(self._log_target, "a") as fh:
                fh.write(line)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        super().close()


class ImplicitRipening(QuasistaticRipening):
    """Viscous ripening at small xi by adaptive implicit Euler steps, each a minimisation.

    Integrates ``xi dr/dt = F`` with the ripening law by backward Euler
    (see the module docstring): every sub-step minimises
    U(r; a_{n+1}) + (xi / 2h) |r - r_n|^2 by conjugate gradients, and h is
    chosen so that the estimated local error of every bubble's position,
    (h / 2 xi) |F_i(r_{n+1}) - F_i(r_n)|, stays below ``atol``. Stable for
    any h; accurate to first order in h where the error control lets h grow.
    One :meth:`step` advances to the next frame time (``frame_dt``).

    Parameters
    ----------
    atoms : ase.Atoms
        The foam (start from a minimum, as the paper does); owned by the run
        as in :class:`QuasistaticRipening`.
    xi : float
        Viscous damping factor (> 0; xi = 0 is :class:`QuasistaticRipening`).
    frame_dt : float
        Simulated time between frames, log lines and observer calls (default 0.1).
    atol : float
        Local error target per sub-step for every bubble's position (length
        units, default 3e-4, ~5e-4 mean radii: at xi = 1e-3 and 1e-4 the long-run
        statistics then agree with the paper's Euler within the seed error bars,
        while 1e-3 shifts <z> and the drop distribution at xi = 1e-3, measured in
        benchmarks/results/regime_speed.json). The speed-accuracy chart of
        docs/benchmarks.md shows what each value buys.
    h_min, h_max : float or None
        Bounds of the sub-step (defaults: the paper's step xi / 10, and 0.05,
        half the QR step that converges its exponents).
    alpha, b_mf, trajectory, logfile, properties, min_bubbles, append_trajectory, stop_rule
        As for :class:`QuasistaticRipening`.
    solve_steps : int
        Budget of CG iterations per sub-step.
    solve_rtol : float
        Each sub-step is solved until its residual can move no bubble by more
        than ``solve_rtol * atol`` (default 1; measured: tighter solves cost up to 2x and change nothing).
    """

    kind = "implicit-ripening"
    integrator = "implicit"
    # step-size control of a first-order method, h ~ sqrt(atol / err); measured at xi = 1e-3, N = 1000:
    # safety 0.8 and growth <= 1.5 reject 10% of the steps (0.9 / 2.0: 20%) and cost 15% less
    safety = 0.8
    max_growth = 1.5

    def __init__(
        self,
        atoms: Atoms,
        xi: float,
        frame_dt: float = 0.1,
        atol: float = 3e-4,
        h_min: float | None = None,
        h_max: float | None = 0.05,
        alpha: float = 0.05,
        b_mf: float = 0.04,
        trajectory: str | os.PathLike | None = None,
        logfile: IO | str | None = None,
        loginterval: int = 1,
        properties: tuple[str, ...] = DEFAULT_FRAME_PROPERTIES,
        min_bubbles: int | None = None,
        append_trajectory: bool = False,
        solve_steps: int = 1_000_000,
        solve_rtol: float = 1.0,
        stop_rule: str = "contacts",
        order: int = 1,
    ):
        _check_positive(xi=xi, frame_dt=frame_dt, atol=atol, solve_rtol=solve_rtol)
        if order not in (1, 2):
            raise ValueError(f"order={order!r}: 1 (backward Euler) or 2 (BDF2)")
        self.order = int(order)
        self._history: list[tuple[float, np.ndarray]] = []  # (t, positions) of the last accepted states
        self._top_pair = np.inf  # a_1 + a_2, the two largest radii (set by each ripening step)
        self._history_path = None if trajectory is None else Path(str(trajectory) + ".bdf2.npz")
        self.solve_rtol = float(solve_rtol)
        self.xi = float(xi)
        self.atol = float(atol)
        self.h_min = self.xi / 10 if h_min is None else float(h_min)
        self.h_max = float(frame_dt) if h_max is None else min(float(h_max), float(frame_dt))
        _check_positive(h_min=self.h_min, h_max=self.h_max)
        if self.h_min > self.h_max:
            raise ValueError(f"h_min={self.h_min:g} exceeds h_max={self.h_max:g}")
        self.solve_steps = int(solve_steps)
        self.h = self.h_min
        self.n_substeps = 0
        self.n_rejected = 0
        self.n_cg_iterations = 0
        self.last_work = (0, 0)
        self._prev_step: np.ndarray | None = None
        self._minv: np.ndarray | None = None
        QuasistaticRipening.__init__(
            self,
            atoms,
            dt=frame_dt,
            alpha=alpha,
            b_mf=b_mf,
            trajectory=trajectory,
            logfile=logfile,
            loginterval=loginterval,
            properties=properties,
            min_bubbles=min_bubbles,
            append_trajectory=append_trajectory,
            stop_rule=stop_rule,
        )

    @property
    def frame_dt(self) -> float:
        return self.dt

    @property
    def n_rebuilds(self) -> int:
        return int(self.calc.nl.n_builds)

    @property
    def n_force_evaluations(self) -> int:
        """Pair passes: two per CG iteration (forces, H d) and two per sub-step."""
        return 2 * self.n_cg_iterations + 2 * (self.n_substeps + self.n_rejected)

    def _relax(self) -> None:
        """No minimisation at the start: the dynamics starts where the atoms are."""

    def todict(self) -> dict:
        d = QuasistaticRipening.todict(self)
        for key in ("fmax", "minimizer", "variant", "switch_fmax", "fmax_floor"):
            d.pop(key)
        d.update(type=self.kind, xi=self.xi, frame_dt=self.dt, atol=self.atol, h_min=self.h_min, h_max=self.h_max)
        d["order"] = self.order
        d["h"] = self.h
        d.pop("dt")
        return d

    def _solve(self, h: float, start: np.ndarray) -> tuple[str, int, np.ndarray]:
        """Minimise U + (xi / 2h) |r - start|^2 (a backward Euler step of length h from ``start``)."""
        c = self.xi / h
        # a residual g moves a position by g / (lambda + c) <= g / c: solve to solve_rtol * atol
        tol = max(self.solve_rtol * c * self.atol, 1e-14)
        # the Jacobi stiffness changes little within a frame interval: built once per interval (and N)
        if self._minv is None or len(self._minv) != len(self.atoms):
            self._minv = jacobi_preconditioner(self.calc, self.calc.state(self.atoms), atoms=self.atoms)
        return proximal_relax(
            self.atoms,
            c,
            start,
            fmax=tol,
            steps=self.solve_steps,
            minv=self._minv / (1 + c * self._minv),
            state=self._state(),
        )

    def _state(self):
        """The current state's arrays without re-validating what this class itself produced.

        Between frames the positions come from the CG solver (which stops on
        non-finite values) and the radii from the volumes (positive, vanished
        bubbles removed): the full checks of :func:`foam_state` cost ~10% of a
        sub-step and are kept for the states where they can fail, 3D foams whose
        two largest bubbles approach half the box (the stop rule's ground) and
        2D foams (whose z must be zeroed).
        """
        atoms = self.atoms
        a = atoms.arrays[RADII]
        if self.dim != 3 or self._top_pair >= 0.9 * self.box.min_height / 2:
            return self.calc.state(atoms)
        pos = atoms.positions
        if not (pos.flags.c_contiguous and pos.dtype == np.float64):
            return self.calc.state(atoms)
        st = FoamState(pos, a, self.box)
        self.calc.nl.update(pos, a, self.box)
        return st

    def _bdf2_setup(self, h: float, r0: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
        """BDF2 over h from the last three accepted states: (h / gamma, ref, predictor, error factor).

        Variable-step BDF2, gamma r_{n+1} - (1 + w) r_n + w^2 / (1 + w) r_{n-1}
        = (h / xi) F(r_{n+1}) with w = h / h_{n-1} and gamma = (1 + 2w) / (1 + w),
        is one proximal step of length h / gamma from ref. Its local error
        C_c h^3 r^(3) is estimated by Milne's device from the gap to the quadratic
        extrapolation through the three states (error C_p r^(3)): the error is
        C_c / (C_c + C_p) times that gap.
        """
        (t2, r2), (t1, r1), (tn, _) = self._history
        h1, h2 = tn - t1, t1 - t2
        w = h / h1
        gamma = (1 + 2 * w) / (1 + w)
        ref = ((1 + w) * r0 - (w * w / (1 + w)) * r1) / gamma
        t = tn + h  # Lagrange weights of the quadratic through t2, t1, tn at t
        l0 = (t - t1) * (t - tn) / ((t2 - t1) * (t2 - tn))
        l1 = (t - t2) * (t - tn) / ((t1 - t2) * (t1 - tn))
        l2 = (t - t2) * (t - t1) / ((tn - t2) * (tn - t1))
        predictor = l0 * r2 + l1 * r1 + l2 * r0
        s = h + h1
        c_c = abs(-(1 + w) * h**3 + (w * w / (1 + w)) * s**3) / (6 * gamma)
        c_p = h * s * (s + h2) / 6
        return h / gamma, ref, predictor, c_c / (c_c + c_p)

    def _substep(self, h: float, forces0: np.ndarray, dv: np.ndarray) -> tuple[float | None, int]:
        """Try one sub-step of length h: (error estimate or None if taken with a removal, method order)."""
        atoms = self.atoms
        r0 = atoms.positions.copy()
        self._removed_in_step = False
        if not self._ripen(h, dv):
            return None, 1
        bdf2 = self.order == 2 and len(self._history) == 3 and not self._removed_in_step
        if bdf2:
            h_eff, ref, guess, factor = self._bdf2_setup(h, r0)
        else:
            h_eff, ref = h, r0
            guess = r0 if self._prev_step is None else r0 + self._prev_step * (h / self._prev_h)
            if self._removed_in_step:  # removals change the arrays: take the step, no error test
                keep = np.isin(self._tags_before, atoms.get_tags())
                ref, guess, forces0 = r0[keep], guess[keep], forces0[keep]
        atoms.positions = guess
        with self._second_contact_ends_run():
            reason, its, forces1 = self._solve(h_eff, ref)
        if self.terminated:
            return None, 1
        self.last_work = (self.last_work[0] + 1, self.last_work[1] + its)
        self.n_cg_iterations += its
        if reason != "converged":
            raise RuntimeError(
                f"implicit step at t = {self.time:g} (h = {h:g}) ended '{reason}' after {its} iterations"
            )
        self._last_r0 = r0 if bdf2 else ref
        if self._removed_in_step:
            return None, 1
        if bdf2:
            gap = np.sqrt(((atoms.positions - guess) ** 2).sum(axis=1)).max()
            return factor * float(gap), 2
        return 0.5 * h / self.xi * float(np.sqrt(((forces1 - forces0) ** 2).sum(axis=1)).max()), 1

    # BDF2 is zero-stable for step ratios below 1 + sqrt(2); keep a margin
    max_ratio = 2.0

    def _next_step(self, t_end: float) -> tuple[float, float]:
        """(the step asked for, the step to take): h, cut to end on the frame time.

        For BDF2 the ratio to the previous step is capped at ``max_ratio``, and
        the last two steps before a frame share what is left instead of
        leaving a sliver (a sliver followed by a full step is a ratio of 10 or
        more, outside BDF2's zero-stability, measured on 7% of the steps before).
        """
        h_req = self.h
        left = t_end - self.time
        if self.order == 2 and len(self._history) >= 2:
            h_req = min(h_req, self.max_ratio * (self._history[-1][0] - self._history[-2][0]))
            if h_req < left < 2 * h_req:
                return h_req, left / 2
        return h_req, min(h_req, left)

    def _step_factor(self, err: float, order: int) -> float:
        """The standard controller: h scales as (atol / err)^(1 / (order + 1)), with a safety margin."""
        return max(0.2, self.safety * (self.atol / err) ** (1.0 / (order + 1)))

    def step(self) -> None:
        """Advance to the next frame time by error-controlled implicit sub-steps."""
        if self.terminated:
            return
        t_end = (round(self.time / self.dt) + 1) * self.dt  # frames on exact multiples of frame_dt
        self.last_work = (0, 0)
        self._restart_point()
        # no extrapolation or multistep history across a frame: a resumed run has none
        self._prev_step = None
        if not self._history_continues():
            self._history = [(self.time, self.atoms.positions.copy())]
        self._minv = None
        while self.time < t_end - 1e-9 * self.dt and not self.terminated:
            forces0, dv = self._forces_and_rates()
            h_req, h = self._next_step(t_end)
            saved = (self.atoms.positions.copy(), self.atoms.arrays[RADII].copy(), self.vol.copy(), self.time)
            self._tags_before = self.atoms.get_tags().copy()
            err, order = self._substep(h, forces0, dv)
            if self.terminated:
                return
            if err is not None and err > self.atol and h > self.h_min * (1 + 1e-12):
                pos, radii, vol, t = saved  # reject: back to the start of the sub-step, shorter h
                self.atoms.positions = pos
                self.atoms.arrays[RADII][:] = radii
                self.vol, self.time = vol, t
                self.atoms.info["time"] = t
                self.h = max(self.h_min, h * self._step_factor(err, order))
                self.n_rejected += 1
                continue
            self.n_substeps += 1
            if self._ends_run():
                return
            if self._removed_in_step:
                self._prev_step = None
                self._history = [(self.time, self.atoms.positions.copy())]
            else:
                self._prev_step = self.atoms.positions - self._last_r0
                self._history = [*self._history[-2:], (self.time, self.atoms.positions.copy())]
            self._prev_h = h
            grow = self.max_growth if not err else min(self.max_growth, self._step_factor(err, order))
            # a sub-step cut short by the frame time says nothing against the step asked for
            base, grow = (h_req, min(grow, 1.0)) if h < h_req else (h, grow)
            self.h = float(np.clip(base * grow, self.h_min, self.h_max))
        self.time = t_end
        self.atoms.info["time"] = self.time
        if self._history:  # the last sub-step lands on the frame time up to round-off: name it exactly
            self._history[-1] = (t_end, self._history[-1][1])

    # ------------------------------------------------- BDF2 history
    def _history_continues(self) -> bool:
        """True if the stored multistep history ends at the current state (same time, bubbles, positions)."""
        if not self._history:
            return False
        t, r = self._history[-1]
        return t == self.time and r.shape == self.atoms.positions.shape and np.array_equal(r, self.atoms.positions)

    def _write_frame(self) -> None:
        QuasistaticRipening._write_frame(self)
        if self._history_path is None or self.order == 1:
            return
        # the multistep history of this frame, so that a resumed run continues bit-identically
        # (a kill between the frame and this file costs only that: the run restarts BDF2 from one state)
        tmp = self._history_path.with_name(self._history_path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                times=np.array([t for t, _ in self._history]),
                positions=np.array([r for _, r in self._history]),
                tags=self.atoms.get_tags(),
            )
        os.replace(tmp, self._history_path)

    def _load_history(self) -> None:
        """Take the BDF2 history of the last frame from its side file, if it belongs to this state."""
        if self._history_path is None or not self._history_path.exists():
            return
        try:
            with np.load(self._history_path) as data:
                times, positions, tags = data["times"], data["positions"], data["tags"]
                self._history = [(float(t), np.array(r)) for t, r in zip(times, positions, strict=True)]
        except (OSError, ValueError, KeyError):
            return
        if not (np.array_equal(tags, self.atoms.get_tags()) and self._history_continues()):
            self._history = []

    def scramble(self, seed: int | None = None) -> None:
        """Random positions (radii, ids kept); the dynamics then relaxes them at its own, viscous pace."""
        self.atoms.positions = random_positions(self.atoms, np.random.default_rng(seed))
        self._prev_step = None
        self._history = [(self.time, self.atoms.positions.copy())]
        self.h = self.h_min


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}={value!r}: must be finite and > 0")
