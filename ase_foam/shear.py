"""Sheared foams: a Lees-Edwards (tilting) periodic cell, overdamped flow, quasistatic strain steps.

Equation of motion
------------------
The bubbles move in an imposed affine background flow ``v(r) = gamma_dot(t) y e_x``
(flow along x, gradient along y) and the viscous drag acts on their velocity
*relative* to that flow, Durian's (1995) mean-field drag:

    xi (dr_i/dt - gamma_dot(t) y_i e_x) = F_i,            dV_i/dt as without shear.

This is the form in which the drag does no work on a bubble that moves with
the flow, so a foam sheared infinitely slowly (xi gamma_dot -> 0) follows its
energy minimum and the only stress is the contact stress; it is the form of
the linear-response theory of :func:`ase_foam.elasticity.dynamic_moduli`, with
which the oscillatory response is checked. It is the "affine-deformation
form" (cell deformed, positions mapped affinely with it, drag on the
non-affine motion; step for step the same for Euler under steady shear).
Drag on the total velocity with only the images moving would give a bubble
and its image, whose velocities differ by gamma_dot L_y, different drags:
not Lees-Edwards periodic.

Lees-Edwards as a tilting cell
------------------------------
The periodic images of a sheared foam move with the flow. With positions
never wrapped, the images are those of the triclinic cell

    a = (L_x, 0, 0),   b = (tilt, L_y, 0),   c = (0, 0, L_z),

with ``d tilt/dt = gamma_dot L_y``: a bubble at y + L_y is the image of the
one at y shifted by b, and it moves faster by exactly gamma_dot L_y. The
tilt is *remapped* by one L_x whenever it leaves [-L_x/2, L_x/2] (LAMMPS'
``fix deform ... remap x`` with flips): b and b - a span the same lattice, so
energies and forces are unchanged (to round-off; tested), and the cell never
becomes too skewed for the minimum-image convention. Contacts are minimum
images inside the sphere inscribed in the cell, so the radius limit uses the
smallest cell height over the whole tilt range.

Neighbour list: the Verlet test is done in the co-moving frame. A listed
pair changes its vector by the non-affine displacements of its bubbles plus
``Delta gamma y_ij e_x``; the list is rebuilt when the two largest
``|r_i - r_i^ref - Delta gamma y_i^ref e_x| + Delta a_i`` plus
``|Delta gamma| (s_max + r_buffer)`` exceed the buffer, so no contact is
ever missed (see :func:`_sheared_rhs`).

What is here
------------
* :class:`SteadyShear`, :class:`OscillatoryShear`: strain protocols gamma(t).
* ``RipeningDynamics(..., shear=SteadyShear(rate))``: the viscous dynamics
  with shear, ripening on or off, for the explicit fixed-step methods
  (euler, heun, rk4). Frames record the cell (ASE does) and
  ``info['shear_strain']`` (accumulated strain, not remapped) and
  ``info['shear_rate']``; ``RipeningDynamics.resume`` continues bit-exactly.
* :class:`QuasistaticShear`: the xi -> 0 limit, strain steps (affine
  deformation of cell and positions) each followed by a minimisation, with
  optional quasistatic ripening in between.
* :func:`lock_in`: G', G'' of an oscillatory run from its stress series.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import IO

import numpy as np
from ase import Atoms
from numba import njit

from .geometry import Box, FoamInputError, make_box
from .integrators import forces_and_rates, stage_state
from .neighbors import max_image_contacts, rebuild, top_two
from .quasistatic import QuasistaticRipening
from .ripening import radii_from_volumes, remove_vanished

# protocol kinds in the numba parameter array ``sprm``
STEADY, OSCILLATORY = 0, 1
# ``geo``: L_x, L_y, L_z, t_origin, tilt_origin (unremapped tilt at t_origin)
G_LX, G_LY, G_LZ, G_T0, G_TILT0 = range(5)
# ``sst``: strain at the last list build, 2 a_max at that build
S_GBUILD, S_SMAX = range(2)

SHEAR_INTEGRATORS = ("euler", "heun", "rk4")


# ---------------------------------------------------------------- protocols
class ShearProtocol:
    """A prescribed strain history gamma(t) (flow x, gradient y)."""

    kind = "none"

    def strain(self, t: float) -> float:
        return float(_gamma(self.sprm(), t))

    def rate(self, t: float) -> float:
        return float(_gamma_dot(self.sprm(), t))

    def sprm(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def todict(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.todict().items() if k != "kind")
        return f"{type(self).__name__}({args})"

    def __eq__(self, other) -> bool:
        return isinstance(other, ShearProtocol) and self.todict() == other.todict()


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r}: must be a finite number")
    return value


class SteadyShear(ShearProtocol):
    """Steady shear: gamma(t) = rate (t - t_start) for t >= t_start, 0 before.

    Parameters
    ----------
    rate : float
        Shear rate gamma_dot (any sign; 0 is allowed and shears nothing).
    t_start : float
        Time at which the shear starts (simulated time of the run).
    """

    kind = "steady"

    def __init__(self, rate: float, t_start: float = 0.0):
        self.gamma_dot = _finite("rate", rate)
        self.t_start = _finite("t_start", t_start)

    def sprm(self) -> np.ndarray:
        return np.array([STEADY, self.gamma_dot, self.t_start, 0.0])

    def todict(self) -> dict:
        return {"kind": self.kind, "rate": self.gamma_dot, "t_start": self.t_start}


class OscillatoryShear(ShearProtocol):
    """Oscillatory shear: gamma(t) = gamma0 sin(omega t + phase).

    Parameters
    ----------
    gamma0 : float
        Strain amplitude (>= 0).
    omega : float
        Angular frequency (> 0).
    phase : float
        Phase at t = 0; ``-omega t0`` makes a run that starts at time t0
        start unstrained.
    """

    kind = "oscillatory"

    def __init__(self, gamma0: float, omega: float, phase: float = 0.0):
        self.gamma0 = _finite("gamma0", gamma0)
        self.omega = _finite("omega", omega)
        self.phase = _finite("phase", phase)
        if self.gamma0 < 0:
            raise ValueError(f"gamma0={gamma0!r}: the strain amplitude must be >= 0")
        if self.omega <= 0:
            raise ValueError(f"omega={omega!r}: the angular frequency must be > 0")

    def sprm(self) -> np.ndarray:
        return np.array([OSCILLATORY, self.gamma0, self.omega, self.phase])

    def todict(self) -> dict:
        return {"kind": self.kind, "gamma0": self.gamma0, "omega": self.omega, "phase": self.phase}


def shear_from_dict(d: dict) -> ShearProtocol:
    """Rebuild a protocol from :meth:`ShearProtocol.todict` (as stored in frames)."""
    kind = d.get("kind")
    if kind == "steady":
        p = SteadyShear(d["rate"], d.get("t_start", 0.0))
    elif kind == "oscillatory":
        p = OscillatoryShear(d["gamma0"], d["omega"], d.get("phase", 0.0))
    else:
        raise ValueError(f"unknown shear protocol {d!r}")
    if "t_origin" in d:
        p.origin = (float(d["t_origin"]), float(d["tilt_origin"]))
    return p


@njit(cache=True, nogil=True, inline="always")
def _gamma(sprm, t):
    if sprm[0] == STEADY:
        return sprm[1] * max(t - sprm[2], 0.0)
    return sprm[1] * math.sin(sprm[2] * t + sprm[3])


@njit(cache=True, nogil=True, inline="always")
def _gamma_dot(sprm, t):
    if sprm[0] == STEADY:
        return sprm[1] if t >= sprm[2] else 0.0
    return sprm[1] * sprm[2] * math.cos(sprm[2] * t + sprm[3])


# --------------------------------------------------------------- the cell
def lees_edwards_lengths(cell: np.ndarray, dim: int) -> tuple[float, float, float, float]:
    """(L_x, L_y, L_z, tilt) of a cell in Lees-Edwards form; FoamInputError otherwise."""
    H = np.asarray(cell, dtype=np.float64).reshape(3, 3)
    scale = float(np.abs(H).max())
    off = [H[0, 1], H[0, 2], H[1, 2], H[2, 0], H[2, 1]]
    if H[0, 0] <= 0 or H[1, 1] <= 0 or H[2, 2] <= 0 or max(abs(v) for v in off) > 1e-12 * scale:
        raise FoamInputError(
            "shear needs a Lees-Edwards cell: a = (L_x, 0, 0), b = (tilt, L_y, 0), c = (0, 0, L_z) "
            f"(flow along x, gradient along y{'' if dim == 3 else ', the plane of a 2D foam'}); "
            f"got cell={H.tolist()}. Rotate the foam so that the shear plane is xy"
        )
    return float(H[0, 0]), float(H[1, 1]), float(H[2, 2]), float(H[1, 0])


def lees_edwards_cell(lx: float, ly: float, lz: float, tilt: float) -> np.ndarray:
    """The cell matrix with the tilt remapped into [-L_x/2, L_x/2]."""
    tilt = tilt - lx * np.rint(tilt / lx)
    return np.array([[lx, 0.0, 0.0], [tilt, ly, 0.0], [0.0, 0.0, lz]])


@njit(cache=True, nogil=True)
def _cell_at(t, sprm, geo, H, Hinv):
    """Fill H, Hinv with the remapped Lees-Edwards cell at time t; return the unremapped tilt."""
    lx, ly, lz = geo[G_LX], geo[G_LY], geo[G_LZ]
    tilt = geo[G_TILT0] + (_gamma(sprm, t) - _gamma(sprm, geo[G_T0])) * ly
    w = tilt - lx * np.rint(tilt / lx)
    H[:, :] = 0.0
    Hinv[:, :] = 0.0
    H[0, 0] = lx
    H[1, 0] = w
    H[1, 1] = ly
    H[2, 2] = lz
    Hinv[0, 0] = 1.0 / lx
    Hinv[1, 0] = -w / (lx * ly)
    Hinv[1, 1] = 1.0 / ly
    Hinv[2, 2] = 1.0 / lz
    return tilt


@njit(cache=True, nogil=True, inline="always")
def _half_min_height(Hinv, dim):
    h = np.inf
    for k in range(dim):
        h = min(h, 1.0 / math.sqrt(Hinv[0, k] ** 2 + Hinv[1, k] ** 2 + Hinv[2, k] ** 2))
    return 0.5 * h


# ---------------------------------------------------------- numba stepping
# indices shared with ase_foam.integrators (kept in step by test_shear)
_P_XI, _P_ALPHA, _P_BMF, _P_EPS, _P_RIPEN, _P_MAXDISP = 0, 1, 2, 3, 4, 6
_F_T, _F_DT, _F_ENERGY, _F_MEANA = 0, 1, 2, 4
_C_EVALS, _C_BUILDS, _C_ACCEPTED, _C_HAVEK1 = 0, 1, 2, 6
_RUNNING, _REMOVAL, _SPANNING, _DIVERGED, _COINCIDENT = 0, 2, 3, 4, 5


@njit(cache=True, nogil=True)
def _sheared_rhs(
    t, pos, vol, radii, inv_a, H, Hinv, dim, prm, sprm, geo, sst, skin, cell_size,
    ref_pos, ref_rad, r_buffer, offsets, partners, kp, kv, fs, cnt, status, radii_from_vol,
):  # fmt: skip
    """kp <- F/xi + gamma_dot(t) y e_x, kv <- dV/dt, with the cell of time t. Returns (energy, offsets, partners).

    The Verlet test in the co-moving frame (module docstring): a pair at
    |r_ij| >= s + r_buffer at the build can touch only once the non-affine
    excursions plus growths of its two bubbles exceed
    r_buffer - |Delta gamma| (s_max + r_buffer).
    """
    n = pos.shape[0]
    tilt = _cell_at(t, sprm, geo, H, Hinv)
    gam = tilt / geo[G_LY]
    # an untilted cell takes the kernels' orthorhombic path, bit for bit what an unsheared run does
    # (the 2D contact chord is ill-conditioned at tiny overlaps, so the two paths differ by ~1e-10)
    ortho = H[1, 0] == 0.0
    ripen = prm[_P_RIPEN] > 0.0
    if ripen and radii_from_vol:
        mean_a, _, _ = radii_from_volumes(vol, radii, dim)
        fs[_F_MEANA] = mean_a
    mean_a = fs[_F_MEANA]
    dg = gam - sst[S_GBUILD]
    e1 = -np.inf
    e2 = -np.inf
    for i in range(n):
        ex = pos[i, 0] - ref_pos[i, 0] - dg * ref_pos[i, 1]
        ey = pos[i, 1] - ref_pos[i, 1]
        ez = pos[i, 2] - ref_pos[i, 2]
        e = math.sqrt(ex * ex + ey * ey + ez * ez) + (radii[i] - ref_rad[i])
        if not (e == e):
            e = np.inf
        e1, e2 = top_two(e1, e2, e)
    if n < 2:
        e2 = 0.0
    if e1 + e2 + abs(dg) * (sst[S_SMAX] + r_buffer[0]) > r_buffer[0]:
        offsets, partners, _ = rebuild(
            pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, partners
        )
        sst[S_GBUILD] = gam
        sst[S_SMAX] = 2.0 * radii.max() if n else 0.0
        cnt[_C_BUILDS] += 1
    cnt[_C_EVALS] += 1
    energy = forces_and_rates(
        pos, radii, inv_a, H, Hinv, ortho, dim, offsets, partners, prm[_P_EPS], ripen, mean_a,
        prm[_P_ALPHA], prm[_P_BMF], kp, kv, status,
    )  # fmt: skip
    inv_xi = 1.0 / prm[_P_XI]
    gd = _gamma_dot(sprm, t)
    for i in range(n):
        kp[i, 0] = kp[i, 0] * inv_xi + gd * pos[i, 1]
        kp[i, 1] *= inv_xi
        kp[i, 2] *= inv_xi
    return energy, offsets, partners


@njit(cache=True, nogil=True)
def sheared_advance(
    A, bw, pos, vol, radii, H, Hinv, dim, prm, sprm, geo, sst, skin, cell_size,
    ref_pos, ref_rad, r_buffer, offsets, partners, fs, cnt, kp, kv, ypos, yvol,
    rad_before, removed, status, max_steps,
):  # fmt: skip
    """Up to ``max_steps`` explicit Runge-Kutta steps (tableau A, bw) of the sheared dynamics.

    Stage s is evaluated with the cell of its own time t + c_s h. Returns
    (steps, stop code, offsets, partners, n_removed) as
    :func:`ase_foam.integrators.advance` does; on exit H, Hinv hold the cell
    of the final time and no f(y) is left cached (``cnt[C_HAVEK1] = 0``).
    """
    n = pos.shape[0]
    S = A.shape[0]
    h = fs[_F_DT]
    ripen = prm[_P_RIPEN] > 0.0
    max_disp = prm[_P_MAXDISP]
    steps = 0
    stop = _RUNNING
    n_removed = 0
    inv_a = np.empty(n)
    if ripen:
        mean_a, _, _ = radii_from_volumes(vol, radii, dim)
        fs[_F_MEANA] = mean_a
    t_base = fs[_F_T]
    while steps < max_steps:
        t = t_base + steps * h
        rad_before[:] = radii
        mean_a = fs[_F_MEANA]
        failed = False
        for s in range(S):
            cs = 0.0
            for q in range(s):
                cs += A[s, q]
            stage_state(A, s, h, pos, vol, kp, kv, ypos, yvol)
            e_s, offsets, partners = _sheared_rhs(
                t + cs * h, ypos, yvol, radii, inv_a, H, Hinv, dim, prm, sprm, geo, sst, skin, cell_size,
                ref_pos, ref_rad, r_buffer, offsets, partners, kp[s], kv[s], fs, cnt, status, s > 0,
            )  # fmt: skip
            if s == 0:
                fs[_F_ENERGY] = e_s
            if status[0] >= 0:
                stop = _COINCIDENT
                failed = True
                break
            if not math.isfinite(e_s):
                stop = _DIVERGED
                failed = True
                break
        if failed:
            break
        # the non-affine part of the step (the affine flow is not a sign of divergence)
        dgam = (_cell_at(t + h, sprm, geo, H, Hinv) - _cell_at(t, sprm, geo, H, Hinv)) / geo[G_LY]
        max_d2 = 0.0
        for i in range(n):
            d2 = 0.0
            for a in range(3):
                acc = 0.0
                for q in range(S):
                    acc += bw[q] * kp[q, i, a]
                ypos[i, a] = pos[i, a] + h * acc
                d = ypos[i, a] - pos[i, a]
                if a == 0:
                    d -= dgam * pos[i, 1]
                d2 += d * d
            if not (d2 <= max_d2):
                max_d2 = d2
            acc = 0.0
            for q in range(S):
                acc += bw[q] * kv[q, i]
            yvol[i] = vol[i] + h * acc
        if not math.isfinite(max_d2) or math.sqrt(max_d2) > max_disp * mean_a:
            stop = _DIVERGED
            break
        pos[:, :] = ypos
        vol[:] = yvol
        steps += 1
        cnt[_C_ACCEPTED] += 1
        _cell_at(t + h, sprm, geo, H, Hinv)
        vanished = False
        for i in range(n):
            if vol[i] <= 0.0 and rad_before[i] > 0.0:
                vanished = True
                break
        if vanished:
            n_removed = remove_vanished(vol, pos, rad_before, H, Hinv, False, removed, n_removed)
            stop = _REMOVAL
            break
        if ripen:
            mean_a, top1, top2 = radii_from_volumes(vol, radii, dim)
            fs[_F_MEANA] = mean_a
        else:
            top1 = 0.0
            top2 = 0.0
            for i in range(n):
                top1, top2 = top_two(top1, top2, radii[i])
        half = _half_min_height(Hinv, dim)
        if top1 + top2 >= half and max_image_contacts(pos, radii, H, Hinv, False, dim, half, top1) >= 2:
            stop = _SPANNING
            break
    _cell_at(t_base + steps * h, sprm, geo, H, Hinv)
    fs[_F_T] = t_base + steps * h
    cnt[_C_HAVEK1] = 0
    return steps, stop, offsets, partners, n_removed


# ------------------------------------------------------- the dynamics hook
class ShearDrive:
    """The shear of one :class:`~ase_foam.dynamics.RipeningDynamics` run: cell, strain, stepping.

    Created by RipeningDynamics for ``shear=``; the dynamics calls
    :meth:`advance` in place of its own integrator call, :meth:`sync` when it
    writes its state into the Atoms, and stores :meth:`todict` in frames.
    """

    def __init__(self, protocol: ShearProtocol, atoms: Atoms, integrator: str, dim: int):
        if not isinstance(protocol, ShearProtocol):
            raise TypeError(
                f"shear={protocol!r}: pass a protocol such as ase_foam.shear.SteadyShear(rate) "
                "or OscillatoryShear(gamma0, omega)"
            )
        if integrator not in SHEAR_INTEGRATORS:
            raise ValueError(
                f"integrator={integrator!r} does not support shear: use one of {SHEAR_INTEGRATORS} "
                "(the adaptive and linearly implicit methods would need the cell's time dependence "
                "inside their step control and solves), or QuasistaticShear for the xi -> 0 limit"
            )
        self.protocol = protocol
        self.dim = dim
        lx, ly, lz, tilt = lees_edwards_lengths(atoms.cell.array, dim)
        t = float(atoms.info.get("time", 0.0))
        origin = getattr(protocol, "origin", None)
        if origin is not None:
            t0, tilt0 = origin
            # a resumed run: the stored origin gives the very same cells as the uninterrupted run
            if (
                abs(lees_edwards_cell(lx, ly, lz, tilt0 + (protocol.strain(t) - protocol.strain(t0)) * ly)[1, 0] - tilt)
                > 1e-9 * lx
            ):
                raise FoamInputError("the shear origin stored in the frame does not match its cell")
        else:
            t0, tilt0 = t, tilt
        self.geo = np.array([lx, ly, lz, t0, tilt0])
        self.sprm = protocol.sprm()
        # the most skewed cell the remap allows, or the largest tilt an oscillation reaches
        worst = lx / 2
        if isinstance(protocol, OscillatoryShear):
            worst = min(worst, abs(tilt) + 2 * protocol.gamma0 * ly)
        self.worst_box: Box = make_box(lees_edwards_cell(lx, ly, lz, worst), dim)
        self.H = np.zeros((3, 3))
        self.Hinv = np.zeros((3, 3))
        _cell_at(t, self.sprm, self.geo, self.H, self.Hinv)
        self.sst = np.zeros(2)
        self._seen_builds = -1

    @property
    def box(self) -> Box:
        return make_box(self.H, self.dim)

    def tilt(self, t: float) -> float:
        """Unremapped tilt at time t."""
        return float(_cell_at(t, self.sprm, self.geo, np.zeros((3, 3)), np.zeros((3, 3))))

    def strain(self, t: float) -> float:
        """Accumulated strain at time t (tilt / L_y, not remapped)."""
        return self.tilt(t) / self.geo[G_LY]

    def bind(self, dyn) -> None:
        """Attach to ``dyn`` (a RipeningDynamics), whose neighbour list and box this drive keeps in step."""
        self.dyn = dyn
        dyn.box = self.box

    def advance(
        self, method, A, bw, be, pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad,
        r_buffer, offsets, partners, fs, cnt, kp, kv, ypos, yvol, rad_before, dprev, removed, rem_info, status,
        max_steps,
    ):  # fmt: skip
        """Drop-in for :func:`ase_foam.integrators.advance` (same arguments and returns); H, Hinv, ortho,
        the error weights ``be`` and ``dprev`` are not used: the cell is this drive's, of each stage's time."""
        nl = self.dyn.nl
        if nl.n_builds != self._seen_builds:
            # the dynamics rebuilt the list in Python (frame, removal, scramble): restart the co-moving test
            self.sst[S_GBUILD] = self.strain(float(fs[_F_T]))
            self.sst[S_SMAX] = 2.0 * float(radii.max())
        out = sheared_advance(
            A, bw, pos, vol, radii, self.H, self.Hinv, dim, prm, self.sprm, self.geo, self.sst, skin, cell_size,
            ref_pos, ref_rad, r_buffer, offsets, partners, fs, cnt, kp, kv, ypos, yvol, rad_before, removed,
            status, max_steps,
        )  # fmt: skip
        self.dyn.box = self.box
        # this loop stops at every removal step: the records are of that step's end
        n_rec = min(out[4], len(removed))
        rem_info[:n_rec, 0] = fs[_F_T]
        rem_info[:n_rec, 1] = rad_before[removed[:n_rec]]
        rem_info[:n_rec, 2] = out[0]
        # a rebuild inside the loop leaves n_builds unchanged: only Python rebuilds reset the test
        self._seen_builds = nl.n_builds
        return out

    def sync(self, atoms: Atoms, t: float) -> None:
        """Write the cell and the strain of time t into ``atoms``."""
        _cell_at(t, self.sprm, self.geo, self.H, self.Hinv)
        atoms.set_cell(self.H.copy(), scale_atoms=False)
        atoms.info["shear_strain"] = self.strain(t)
        atoms.info["shear_rate"] = self.protocol.rate(t)

    def todict(self) -> dict:
        return {**self.protocol.todict(), "t_origin": float(self.geo[G_T0]), "tilt_origin": float(self.geo[G_TILT0])}


# ---------------------------------------------------------- xi -> 0 limit
def shear_atoms(atoms: Atoms, dgamma: float) -> None:
    """Shear ``atoms`` in place by ``dgamma`` (flow x, gradient y): affine x += dgamma y, cell tilted and remapped."""
    dim = 3 if all(atoms.pbc) else 2
    lx, ly, lz, tilt = lees_edwards_lengths(atoms.cell.array, dim)
    atoms.positions[:, 0] += dgamma * atoms.positions[:, 1]
    atoms.set_cell(lees_edwards_cell(lx, ly, lz, tilt + dgamma * ly), scale_atoms=False)


class QuasistaticShear(QuasistaticRipening):
    """Quasistatic shear (xi -> 0): strain steps, each an affine deformation followed by a minimisation.

    Each step of simulated time ``dt`` applies ``Delta gamma = gamma(t + dt) -
    gamma(t)`` of the protocol affinely (cell tilt, remapped, and positions),
    then, with ``ripening=True``, one quasistatic ripening step of the volumes
    (as :class:`~ase_foam.quasistatic.QuasistaticRipening`), and relaxes to
    max |F_i| < ``fmax``. Every frame is a minimum of the sheared cell and
    records ``info['shear_strain']``; ask for ``properties=("energy",
    "stress", ...)`` to store the stress-strain curve. The ratio of shear to
    ripening is set by the protocol's rate against ``alpha``.

    Parameters
    ----------
    atoms : ase.Atoms
        The foam, in a Lees-Edwards cell (see :func:`lees_edwards_lengths`).
    shear : ShearProtocol
        gamma(t); e.g. ``SteadyShear(1e-3)`` with ``dt = 1`` gives strain
        steps of 1e-3.
    ripening : bool
        Ripen between strain steps (default False: athermal quasistatic shear).
    **kwargs
        As for QuasistaticRipening (dt, alpha, b_mf, fmax, minimizer,
        trajectory, logfile, loginterval, properties, ...).
    """

    kind = "quasistatic-shear"

    def __init__(self, atoms: Atoms, shear: ShearProtocol | dict, ripening: bool = False, **kwargs):
        if isinstance(shear, dict):
            shear = shear_from_dict(shear)
        if not isinstance(shear, ShearProtocol):
            raise TypeError(f"shear={shear!r}: pass SteadyShear(rate) or OscillatoryShear(gamma0, omega)")
        dim = 3 if all(atoms.pbc) else 2
        lx, ly, lz, tilt = lees_edwards_lengths(atoms.cell.array, dim)
        self.shear = shear
        self.shear_ripening = bool(ripening)
        self.strain = float(atoms.info.get("shear_strain", tilt / ly))
        super().__init__(atoms, **kwargs)
        self.atoms.info["shear_strain"] = self.strain

    def todict(self) -> dict:
        d = super().todict()
        d.update(type=self.kind, shear=self.shear.todict(), ripening=self.shear_ripening)
        return d

    def step(self) -> None:
        if self.terminated:
            return
        dg = self.shear.strain(self.time + self.dt) - self.shear.strain(self.time)
        shear_atoms(self.atoms, dg)
        self.strain += dg
        self.atoms.info["shear_strain"] = self.strain
        self.box = make_box(self.atoms.cell.array, self.dim)
        self._restart_point()
        if self.shear_ripening:
            _, dv = self._forces_and_rates()
            if not self._ripen(self.dt, dv):
                return
        else:
            self.time += self.dt
            self.atoms.info["time"] = self.time
        with self._second_contact_ends_run():
            self._relax()
        if not self.terminated:
            self._ends_run()


# -------------------------------------------------------------- analysis
@dataclass
class LockIn:
    """Linear oscillatory moduli from a stress series: sigma(t) ~ gamma0 (G' sin + G'' cos)(omega t + phase)."""

    G_storage: float
    G_loss: float
    phase_deg: float
    residual: float
    periods: float

    @property
    def G_abs(self) -> float:
        return math.hypot(self.G_storage, self.G_loss)


def lock_in(
    t: np.ndarray, stress: np.ndarray, gamma0: float, omega: float, phase: float = 0.0, drift: bool = True
) -> LockIn:
    """G' and G'' by least squares on whole periods: sigma = c0 [+ c1 t] + gamma0 (G' sin + G'' cos)(omega t + phase).

    ``stress`` is sigma_xy (ASE's ``stress[5]``, positive = tensile, so a
    foam sheared along +x with gradient +y has sigma_xy > 0 and G' > 0).
    The drift term absorbs the slow relaxation of a transient; the phase is
    atan2(G'', G') (0 elastic, 90 degrees viscous). ``residual`` is the rms of
    the misfit over gamma0 |G*|: a large one means a non-linear response.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(stress, dtype=np.float64)
    if not (gamma0 > 0 and omega > 0):
        raise ValueError("gamma0 and omega must be > 0")
    periods = (t[-1] - t[0]) * omega / (2 * np.pi)
    arg = omega * t + phase
    cols = [np.ones_like(t)] + ([t - t.mean()] if drift else []) + [np.sin(arg), np.cos(arg)]
    X = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    gp, gpp = coef[-2] / gamma0, coef[-1] / gamma0
    res = y - X @ coef
    scale = gamma0 * max(math.hypot(gp, gpp), 1e-300)
    return LockIn(
        float(gp),
        float(gpp),
        float(np.degrees(np.arctan2(gpp, gp))),
        float(np.sqrt(np.mean(res**2)) / scale),
        float(periods),
    )


class StressRecorder:
    """Observer recording (t, strain, stress) of a sheared run; attach with ``dyn.attach(rec, interval=k)``."""

    def __init__(self, dyn):
        self.dyn = dyn
        self.t: list[float] = []
        self.strain: list[float] = []
        self.stress: list[np.ndarray] = []
        self.energy: list[float] = []
        self.mean_radius: list[float] = []

    def __call__(self) -> None:
        atoms = self.dyn.atoms
        self.t.append(self.dyn.get_time())
        self.strain.append(float(atoms.info.get("shear_strain", 0.0)))
        self.stress.append(atoms.get_stress())
        self.energy.append(float(atoms.get_potential_energy()))
        # a ripening foam coarsens: stresses scale as eps / <a>^d, so keep <a> to rescale them
        self.mean_radius.append(float(np.mean(atoms.arrays["radii"])))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "t": np.array(self.t),
            "strain": np.array(self.strain),
            "stress": np.array(self.stress).reshape(-1, 6),
            "energy": np.array(self.energy),
            "mean_radius": np.array(self.mean_radius),
        }


def sheared_ripening(atoms: Atoms, xi: float, shear: ShearProtocol, trajectory: str | os.PathLike | None = None,
                     logfile: IO | str | None = None, **kwargs):  # fmt: skip
    """``RipeningDynamics(atoms, xi, shear=shear, ...)``, the viscous dynamics with shear."""
    from .dynamics import RipeningDynamics

    return RipeningDynamics(atoms, xi=xi, shear=shear, trajectory=trajectory, logfile=logfile, **kwargs)


__all__ = [
    "SHEAR_INTEGRATORS",
    "LockIn",
    "OscillatoryShear",
    "QuasistaticShear",
    "ShearDrive",
    "ShearProtocol",
    "SteadyShear",
    "StressRecorder",
    "lees_edwards_cell",
    "lees_edwards_lengths",
    "lock_in",
    "shear_atoms",
    "shear_from_dict",
    "sheared_ripening",
]
