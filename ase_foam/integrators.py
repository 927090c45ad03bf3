"""Time integrators for xi dr/dt = F(r, a), dV/dt = Q(r, a): one numba loop for all.

The state is y = (positions r, volumes V); radii follow from volumes. The
right-hand side f(y) = (F/xi, Q) comes from one pass over the neighbour list
(:func:`ase_foam.kernels.forces_flux`).

Methods (``METHODS``), all behind :func:`advance`:

``euler``
    Explicit Euler, the paper's method; 1 force evaluation per step; stable
    for dt < 2 xi / lambda_max.
``heun``
    Heun / explicit trapezoidal RK2; 2 evaluations; same real stability
    interval as Euler (|1 + z + z^2/2| <= 1 on [-2, 0]), error O(dt^2).
``rk4``
    Classical Runge-Kutta; 4 evaluations; stable to dt < 2.785 xi / lambda_max.
``bs23``
    Bogacki-Shampine 3(2) embedded pair with error control (first same as
    last: 3 evaluations per accepted step). The tolerance ``rtol`` applies to
    displacements in units of the mean radius and to relative volume changes.
    An embedded estimate notices an unstable mode only after it has grown to
    the size of the tolerance (at rtol = 1e-2 that is a fraction of an
    overlap: the run falls apart), so the step is also capped at 0.9 of the
    stability limit 2.51 xi / lambda_max, re-estimated every frame.
``ros1``
    Linearly implicit (Rosenbrock) Euler for the positions: (I + dt H/xi) dr =
    dt F/xi, one sparse solve per step; ripening explicit. L-stable, so no
    dt limit from lambda_max for a stable landscape; first order.
``ros2``
    The L-stable second-order Rosenbrock method ROS2 of Verwer et al. (1999),
    gamma = 1 + 1/sqrt(2), with the same matrix for both stages; ripening
    enters explicitly through the stage right-hand sides (its Jacobian is
    left out: the flux is not stiff, its time scale <a>^2/alpha >> xi/eps,
    and ROS2 keeps order 2 for any such approximate Jacobian, a W-method).

Implicit solves use preconditioned conjugate gradients (block Jacobi) on the
per-contact stiffness blocks, entirely in numba. The matrix I + c H is
positive definite unless the landscape has a negative curvature
|lambda_min| > 1/c; then the step is too long to resolve that instability and
the loop stops with a clear reason.

Divergence detection (explicit fixed-step methods): the loop stops when the
energy or a position turns non-finite, when a bubble moves more than
``max_disp`` mean radii in one step, when consecutive steps point in
opposite directions while growing for ``osc_limit`` steps in a row (a mode
with stability factor R(z) < -1, Euler's way of failing), or when the steps
freeze at a non-zero force for 100 steps (R(z) > 1, the way Heun and RK4
fail: the growing mode is caught by the contact nonlinearity in a *spurious
steady state* that is not a solution of the equations at all).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import kernels
from .neighbors import (
    _BOUND_SLACK,
    bound_clears,
    excursion_term,
    excursion_tops,
    max_image_contacts,
    rebuild,
    refresh,
    top_two,
)
from .ripening import (
    EVERY_VOLUME,
    apply_rate_law,
    cube_root,
    list_owners,
    radii_from_volumes,
    radius_of_volume,
    remove_candidates,
    remove_vanished_listed,
)

EULER, HEUN, RK4, BS23, ROS1, ROS2 = 0, 1, 2, 3, 4, 5
METHODS = {"euler": EULER, "heun": HEUN, "rk4": RK4, "bs23": BS23, "ros1": ROS1, "ros2": ROS2}
EXPLICIT_FIXED = ("euler", "heun", "rk4")
ADAPTIVE = ("bs23",)
IMPLICIT = ("ros1", "ros2")
EVALS_PER_STEP = {"euler": 1, "heun": 2, "rk4": 4, "bs23": 3, "ros1": 1, "ros2": 2}
ORDER = {"euler": 1, "heun": 2, "rk4": 4, "bs23": 3, "ros1": 1, "ros2": 2}

# stop codes
RUNNING, TIME_REACHED, REMOVAL, SPANNING, DIVERGED, COINCIDENT, SOLVER_FAILED, DT_UNDERFLOW, TOO_FEW = range(9)
STOP_REASONS = {
    RUNNING: "steps",
    TIME_REACHED: "time",
    REMOVAL: "removal",
    SPANNING: "spanning",
    DIVERGED: "diverged",
    COINCIDENT: "coincident",
    SOLVER_FAILED: "solver",
    DT_UNDERFLOW: "dt_underflow",
    TOO_FEW: "too_few",
}

# indices into the float parameter array ``prm``
P_XI, P_ALPHA, P_BMF, P_EPS, P_RIPEN, P_RTOL, P_MAXDISP, P_OSC, P_CGTOL, P_CGMAX, P_HALFH, P_DTMIN, P_DTMAX = range(13)
P_STOPRULE = 13  # 0: stop when a_1 + a_2 >= half the box height; 1: when a pair touches through two images
P_MINB = 14  # stop (TOO_FEW) when fewer live bubbles remain
N_PRM = 15
# indices into the float state ``fs``
F_T, F_DT, F_ENERGY, F_TSTOP, F_MEANA, F_KSTALL = range(6)
N_FS = 6
# indices into the integer counters ``cnt``
C_EVALS, C_BUILDS, C_ACCEPTED, C_REJECTED, C_OSC, C_CGITER, C_HAVEK1, C_MINN, C_STALL = range(9)
N_CNT = 9
STALL_STEPS = 100  # consecutive frozen steps (with undiminished force) that reveal a spurious steady state

GAMMA_ROS2 = 1.0 + 1.0 / math.sqrt(2.0)


def tableau(method: str):
    """Butcher tableau (A, b, b_error, c) of the explicit methods (b_error: b - b_hat)."""
    if method == "euler":
        A = np.zeros((1, 1))
        b = np.array([1.0])
        e = np.zeros(1)
    elif method == "heun":
        A = np.array([[0.0, 0.0], [1.0, 0.0]])
        b = np.array([0.5, 0.5])
        e = np.zeros(2)
    elif method == "rk4":
        A = np.zeros((4, 4))
        A[1, 0] = 0.5
        A[2, 1] = 0.5
        A[3, 2] = 1.0
        b = np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6])
        e = np.zeros(4)
    elif method == "bs23":
        A = np.zeros((4, 4))
        A[1, 0] = 0.5
        A[2, 1] = 0.75
        A[3, 0], A[3, 1], A[3, 2] = 2 / 9, 1 / 3, 4 / 9
        b = np.array([2 / 9, 1 / 3, 4 / 9, 0.0])
        bhat = np.array([7 / 24, 1 / 4, 1 / 3, 1 / 8])
        e = b - bhat
    else:
        A = np.zeros((1, 1))
        b = np.array([1.0])
        e = np.zeros(1)
    return A, b, e


def n_stages(method: str) -> int:
    """How many stage slopes (f at a stage state) ``method`` keeps: the rows of ``kp`` and ``kv`` it uses.

    The explicit methods one per stage of their tableau (bs23's last is
    FSAL, f(y_new)); ros1 f(y) and the solve's solution, ros2 the second
    stage's right-hand side and solution too (the solutions are the next
    step's warm starts). Slopes that a method never touches are not
    allocated: at N = 1e6 Euler's three spare rows were 72 MB that every
    removal's compaction copied, the first time by page faults (~100 ms).
    """
    if method == "ros1":
        return 2
    if method == "ros2":
        return 4
    return tableau(method)[0].shape[0]


@njit(cache=True, nogil=True)
def stage_state(A, s, h, pos, vol, kp, kv, ypos, yvol):
    """The state of Runge-Kutta stage ``s``: y + h sum_q A[s, q] k_q, for positions and volumes."""
    n = pos.shape[0]
    for i in range(n):
        for a in range(3):
            acc = 0.0
            for q in range(s):
                acc += A[s, q] * kp[q, i, a]
            ypos[i, a] = pos[i, a] + h * acc
        acc = 0.0
        for q in range(s):
            acc += A[s, q] * kv[q, i]
        yvol[i] = vol[i] + h * acc


@njit(cache=True, nogil=True)
def forces_and_rates(
    pos, radii, inv_a, H, Hinv, ortho, dim, offsets, partners, eps, ripen, mean_a, alpha, b_mf, kp, kv, status
):
    """kp <- F and kv <- dV/dt by the rate law (zero without ripening; ``inv_a`` is then unused); the energy."""
    if ripen:
        kernels.inverse_radii(radii, inv_a)
        energy = kernels.forces_flux(pos, radii, inv_a, H, Hinv, ortho, dim, offsets, partners, eps, kp, kv, status)
        apply_rate_law(kv, radii, mean_a, alpha, b_mf, kv)
    else:
        energy = kernels.energy_forces(pos, radii, H, Hinv, ortho, offsets, partners, eps, kp, status)
        kv[:] = 0.0
    return energy


@njit(cache=True, nogil=True)
def _rhs(
    pos,
    vol,
    radii,
    H,
    Hinv,
    ortho,
    dim,
    prm,
    skin,
    cell_size,
    ref_pos,
    ref_rad,
    r_buffer,
    offsets,
    partners,
    kp,
    kv,
    fs,
    cnt,
    status,
    radii_valid,
):
    """k = f(y): kp <- F/xi, kv <- dV/dt. Returns (energy, offsets, partners).

    Radii are derived from ``vol`` unless ``radii_valid`` (then ``radii`` and
    ``fs[F_MEANA]`` already describe this state).
    """
    if radii_valid or prm[P_RIPEN] == 0.0:
        # without ripening the radii are fixed and exact (no V -> a round trip)
        mean_a = fs[F_MEANA]
    else:
        mean_a, _, _ = radii_from_volumes(vol, radii, dim)
        fs[F_MEANA] = mean_a
    offsets, partners, rebuilt = refresh(
        pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners
    )
    if rebuilt:
        cnt[C_BUILDS] += 1
    cnt[C_EVALS] += 1
    ripen = prm[P_RIPEN] > 0.0
    energy = forces_and_rates(
        pos, radii, np.empty(pos.shape[0] if ripen else 0), H, Hinv, ortho, dim, offsets, partners,
        prm[P_EPS], ripen, mean_a, prm[P_ALPHA], prm[P_BMF], kp, kv, status,
    )  # fmt: skip
    inv_xi = 1.0 / prm[P_XI]
    n = pos.shape[0]
    for i in range(n):
        kp[i, 0] *= inv_xi
        kp[i, 1] *= inv_xi
        kp[i, 2] *= inv_xi
    return energy, offsets, partners


@njit(cache=True, nogil=True, inline="always")
def _apply_block(Dinv, i, r, z):
    z[i, 0] = Dinv[i, 0, 0] * r[i, 0] + Dinv[i, 0, 1] * r[i, 1] + Dinv[i, 0, 2] * r[i, 2]
    z[i, 1] = Dinv[i, 1, 0] * r[i, 0] + Dinv[i, 1, 1] * r[i, 1] + Dinv[i, 1, 2] * r[i, 2]
    z[i, 2] = Dinv[i, 2, 0] * r[i, 0] + Dinv[i, 2, 1] * r[i, 1] + Dinv[i, 2, 2] * r[i, 2]


@njit(cache=True, nogil=True)
def _pcg(ci, cj, K, m, c, Dinv, b, x, r, z, p, Ap, tol, maxiter):
    """Solve (I + c H) x = b by block-Jacobi PCG, H = sum_contacts K. Returns iterations, -1 on failure.

    ``x`` holds the starting guess on entry (the previous step's solution:
    successive steps solve nearly the same system). Plain loops, no
    temporary arrays inside the iteration.
    """
    n = b.shape[0]
    bnorm2 = 0.0
    for i in range(n):
        for a in range(3):
            bnorm2 += b[i, a] * b[i, a]
    if bnorm2 == 0.0:
        for i in range(n):
            for a in range(3):
                x[i, a] = 0.0
        return 0
    tol2 = tol * tol * bnorm2
    # warm start from the x passed in (the previous step's solution): r = b - (I + c H) x
    for i in range(n):
        for a in range(3):
            r[i, a] = b[i, a] - x[i, a]
            if not math.isfinite(x[i, a]):
                x[i, a] = 0.0
                r[i, a] = b[i, a]
    for q in range(m):
        i = ci[q]
        j = cj[q]
        d0 = x[i, 0] - x[j, 0]
        d1 = x[i, 1] - x[j, 1]
        d2 = x[i, 2] - x[j, 2]
        for a in range(3):
            acc = c * (K[q, a, 0] * d0 + K[q, a, 1] * d1 + K[q, a, 2] * d2)
            r[i, a] -= acc
            r[j, a] += acc
    rr0 = 0.0
    for i in range(n):
        for a in range(3):
            rr0 += r[i, a] * r[i, a]
    if rr0 <= tol2:
        return 0
    rz = 0.0
    for i in range(n):
        _apply_block(Dinv, i, r, z)
        for a in range(3):
            p[i, a] = z[i, a]
            rz += r[i, a] * z[i, a]
    for it in range(1, maxiter + 1):
        # Ap = p + c sum_contacts K (p_i - p_j) on i, minus on j
        for i in range(n):
            for a in range(3):
                Ap[i, a] = p[i, a]
        for q in range(m):
            i = ci[q]
            j = cj[q]
            d0 = p[i, 0] - p[j, 0]
            d1 = p[i, 1] - p[j, 1]
            d2 = p[i, 2] - p[j, 2]
            for a in range(3):
                acc = c * (K[q, a, 0] * d0 + K[q, a, 1] * d1 + K[q, a, 2] * d2)
                Ap[i, a] += acc
                Ap[j, a] -= acc
        pAp = 0.0
        for i in range(n):
            for a in range(3):
                pAp += p[i, a] * Ap[i, a]
        if not pAp > 0.0:
            return -1  # indefinite: the step cannot resolve a negative curvature
        step = rz / pAp
        rr = 0.0
        for i in range(n):
            for a in range(3):
                x[i, a] += step * p[i, a]
                r[i, a] -= step * Ap[i, a]
                rr += r[i, a] * r[i, a]
        if rr <= tol2:
            return it
        rz_new = 0.0
        for i in range(n):
            _apply_block(Dinv, i, r, z)
            for a in range(3):
                rz_new += r[i, a] * z[i, a]
        beta = rz_new / rz
        for i in range(n):
            for a in range(3):
                p[i, a] = z[i, a] + beta * p[i, a]
        rz = rz_new
    return -1


@njit(cache=True, nogil=True)
def _block_jacobi(ci, cj, K, m, c, n, Dinv):
    """Inverses of the 3x3 diagonal blocks of I + c H (closed form: symmetric, positive for c H >= -I)."""
    D = np.zeros((n, 3, 3))
    for i in range(n):
        for a in range(3):
            D[i, a, a] = 1.0
    for q in range(m):
        i = ci[q]
        j = cj[q]
        for a in range(3):
            for b in range(3):
                D[i, a, b] += c * K[q, a, b]
                D[j, a, b] += c * K[q, a, b]
    for i in range(n):
        a00, a01, a02 = D[i, 0, 0], D[i, 0, 1], D[i, 0, 2]
        a10, a11, a12 = D[i, 1, 0], D[i, 1, 1], D[i, 1, 2]
        a20, a21, a22 = D[i, 2, 0], D[i, 2, 1], D[i, 2, 2]
        c00 = a11 * a22 - a12 * a21
        c01 = a02 * a21 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a10 * c01 + a20 * c02
        if det == 0.0 or not math.isfinite(det):
            for a in range(3):
                for b in range(3):
                    Dinv[i, a, b] = 1.0 if a == b else 0.0
            continue
        inv = 1.0 / det
        Dinv[i, 0, 0] = c00 * inv
        Dinv[i, 0, 1] = c01 * inv
        Dinv[i, 0, 2] = c02 * inv
        Dinv[i, 1, 0] = (a12 * a20 - a10 * a22) * inv
        Dinv[i, 1, 1] = (a00 * a22 - a02 * a20) * inv
        Dinv[i, 1, 2] = (a02 * a10 - a00 * a12) * inv
        Dinv[i, 2, 0] = (a10 * a21 - a11 * a20) * inv
        Dinv[i, 2, 1] = (a01 * a20 - a00 * a21) * inv
        Dinv[i, 2, 2] = (a00 * a11 - a01 * a10) * inv


@njit(cache=True, nogil=True)
def _ends_run(pos, radii, H, Hinv, ortho, dim, prm, top1):
    """Called once a_1 + a_2 >= half the box height: does the stop rule end the run now?"""
    if prm[P_STOPRULE] == 0.0:
        return True
    return max_image_contacts(pos, radii, H, Hinv, ortho, dim, prm[P_HALFH], top1) >= 2


@njit(cache=True, nogil=True)
def _top_two_radii(radii):
    """The two largest radii."""
    top1 = top2 = 0.0
    for i in range(radii.shape[0]):
        top1, top2 = top_two(top1, top2, radii[i])
    return top1, top2


@njit(cache=True, nogil=True, inline="always")
def _unstable(dot, dn2, dp2, k2, h, prm, fs, cnt):
    """The explicit methods' two failure signatures, updated with this step; True when one is confirmed.

    (1) a mode with R(z) < -1 flips sign and grows from step to step (Euler);
    (2) a mode with R(z) > 1 grows monotonically until the contact
    nonlinearity traps it in a spurious steady state: the step vanishes
    although the force does not (Heun, RK4). A true solution moves by about
    h k1 per step.
    """
    if dot < -0.5 * math.sqrt(dn2 * dp2) and dn2 > dp2:
        cnt[C_OSC] += 1
        if cnt[C_OSC] >= prm[P_OSC]:
            return True
    else:
        cnt[C_OSC] = 0
    if k2 > 0.0 and dn2 < 1e-4 * h * h * k2:
        if cnt[C_STALL] == 0:
            fs[F_KSTALL] = k2
        cnt[C_STALL] += 1
        if cnt[C_STALL] >= STALL_STEPS:
            if k2 >= 0.25 * fs[F_KSTALL]:
                return True
            cnt[C_STALL] = 0
    else:
        cnt[C_STALL] = 0
    return False


@njit(cache=True, nogil=True, inline="always")
def _fused_eval(
    pos, radii, inv_a, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer,
    offsets, partners, e_top, excursion, eps, xi, ripen, kp0, kv0, fs, cnt, status, spill,
):  # fmt: skip
    """The fused loop's k1 at the current state: kp0 <- F/xi, kv0 <- pair flux; list rebuilt if stale.

    ``e_top`` and ``excursion`` are upper bounds on the largest Verlet-buffer
    excursion term and on the excursion (the sum of the two largest) at this
    state (:func:`_bounds_after_step`). Only when the bound reaches the
    buffer are both computed exactly, and the list is rebuilt only if the
    exact excursion exceeds the buffer: the rebuilds of the exact test, with
    no sweep for it in most steps. ``spill``: the kernels' room for what
    crosses blocks (:func:`ase_foam.kernels.spill_buffers`), kept by the loop
    and grown with the list. Returns (offsets, partners, e_top, excursion,
    spill), the bounds exact where computed, 0 after a rebuild.
    """
    if not bound_clears(excursion, r_buffer[0]):
        e_top, excursion = excursion_tops(pos, radii, ref_pos, ref_rad)
    if excursion > r_buffer[0]:
        offsets, partners, _ = rebuild(
            pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, partners
        )
        cnt[C_BUILDS] += 1
        e_top = excursion = 0.0  # the reference is this state
        spill = kernels.spill_for(offsets, spill)
    cnt[C_EVALS] += 1
    if ripen:
        fs[F_ENERGY] = kernels.forces_flux(
            pos, radii, inv_a, H, Hinv, ortho, dim, offsets, partners, eps, kp0, kv0, status, 1.0 / xi, spill
        )
    else:
        fs[F_ENERGY] = (
            kernels.energy_forces(pos, radii, H, Hinv, ortho, offsets, partners, eps / xi, kp0, status, spill) * xi
        )
        kv0[:] = 0.0
    cnt[C_HAVEK1] = 1
    return offsets, partners, e_top, excursion, spill


@njit(cache=True, nogil=True, inline="always")
def _bounds_after_step(e_top, excursion, max_d2, max_da):
    """Bounds on the excursion terms after an Euler step from bounds before it.

    Bubble i's term e_i = |r_i - r_i^ref| + (a_i - a_i^ref) grows in a step
    by at most |d_i| + (a_i^new - a_i) (the triangle inequality), so the
    largest term and the sum of the two largest grow by at most once and
    twice max |d| + max da. The removals' contact test needs the terms at
    the new positions with the radii before the step: at most e_top + max |d|.
    Returns (e_top, excursion, that bound).
    """
    d = math.sqrt(max_d2)
    grow = d + max_da
    return e_top + grow, excursion + 2.0 * grow, e_top + d


# per-block partial results of the Euler bubble pass (columns of ``part``)
(
    R_DOT, R_DN2, R_DP2, R_K2, R_MAXD2, R_SUMA, R_LIVE, R_TOP1, R_TOP2, R_MAXDA, R_VANISHED, R_SUMV,
) = range(12)  # fmt: skip
N_PART = 12
# rows per chunk of the passes' vectorised cube roots (two chunk buffers stay in L1)
ROOT_CHUNK = 256


@njit(cache=True, nogil=True, inline="always")
def _euler_bubbles(
    i0, i1, h, pos, vol, radii, inv_a, kp0, kv0, dprev, rad_before, ref_pos, ref_rad, ripen, alpha, b_mf, inv_mean,
    dim, gone, out,
):  # fmt: skip
    """The Euler step's pass over bubbles i0 .. i1-1: moves, volumes, radii and the partial diagnostics in ``out``.

    Applies the rate law, moves the bubbles, updates volumes and radii, and
    accumulates the divergence diagnostics (sums), the largest displacement
    and radius growth (which bound the Verlet-buffer excursion of the new
    state, see :func:`_bounds_after_step`), <a>'s sum and count and the top
    two radii, so no other O(N) sweep is needed. For the removals it also
    sums the live volume and writes the bubbles that vanished to
    ``gone[i0:]``, their count in ``out[R_VANISHED]``.
    """
    dot = 0.0
    dn2 = 0.0
    dp2 = 0.0
    k2 = 0.0
    max_d2 = 0.0
    sum_a = 0.0
    live = 0
    top1 = 0.0
    top2 = 0.0
    max_da = -np.inf
    n_gone = 0
    sum_v = 0.0
    new_vol = np.empty(ROOT_CHUNK)
    new_rad = np.empty(ROOT_CHUNK)
    for c0 in range(i0, i1, ROOT_CHUNK):
        c1 = min(i1, c0 + ROOT_CHUNK)
        if ripen:
            # the rate law and the cube roots of a chunk first, in a loop without branches that LLVM
            # vectorises: the root is ~20 dependent flops, the pass's largest cost when scalar
            for i in range(c0, c1):
                a = radii[i]
                v = vol[i] + h * (-alpha * (kv0[i] + b_mf * (1.0 - a * inv_mean)))
                v = v if a > 0.0 else vol[i]
                new_vol[i - c0] = v
                new_rad[i - c0] = radius_of_volume(v if v > 0.0 else 1.0, dim)
        for i in range(c0, c1):
            kx = kp0[i, 0]
            ky = kp0[i, 1]
            kz = kp0[i, 2]
            dx = h * kx
            dy = h * ky
            dz = h * kz
            dot += dx * dprev[i, 0] + dy * dprev[i, 1] + dz * dprev[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            dn2 += d2
            dp2 += dprev[i, 0] ** 2 + dprev[i, 1] ** 2 + dprev[i, 2] ** 2
            k2 += kx * kx + ky * ky + kz * kz
            if d2 > max_d2:
                max_d2 = d2
            dprev[i, 0] = dx
            dprev[i, 1] = dy
            dprev[i, 2] = dz
            pos[i, 0] += dx
            pos[i, 1] += dy
            pos[i, 2] += dz
            a = radii[i]
            rad_before[i] = a
            if ripen and a > 0.0:
                v = new_vol[i - c0]
                vol[i] = v
                if v > 0.0:
                    a = new_rad[i - c0]
                    inv_a[i] = 1.0 / a
                    sum_v += v
                else:
                    a = 0.0
                    inv_a[i] = 0.0
                    gone[i0 + n_gone] = i
                    n_gone += 1
                radii[i] = a
            if a > 0.0:
                sum_a += a
                live += 1
            top1, top2 = top_two(top1, top2, a)
            da = a - rad_before[i]
            if da > max_da:
                max_da = da
    out[R_DOT] = dot
    out[R_DN2] = dn2
    out[R_DP2] = dp2
    out[R_K2] = k2
    out[R_MAXD2] = max_d2
    out[R_SUMA] = sum_a
    out[R_LIVE] = live
    out[R_TOP1] = top1
    out[R_TOP2] = top2
    out[R_MAXDA] = max_da
    out[R_VANISHED] = n_gone
    out[R_SUMV] = sum_v


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _euler_bubbles_blocks(
    nblocks, h, pos, vol, radii, inv_a, kp0, kv0, dprev, rad_before, ref_pos, ref_rad, ripen, alpha, b_mf, inv_mean,
    dim, gone, part,
):  # fmt: skip
    """:func:`_euler_bubbles` over the blocks of :func:`ase_foam.kernels.n_blocks`, one thread each."""
    n = pos.shape[0]
    for b in prange(nblocks):
        _euler_bubbles(
            (n * b) // nblocks, (n * (b + 1)) // nblocks, h, pos, vol, radii, inv_a, kp0, kv0, dprev, rad_before,
            ref_pos, ref_rad, ripen, alpha, b_mf, inv_mean, dim, gone, part[b],
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _merge_blocks(part):
    """The whole pass's diagnostics from the blocks', summed in block order (one block: its own values)."""
    dot = dn2 = dp2 = k2 = sum_a = 0.0
    max_d2 = 0.0
    live = 0
    top1 = top2 = 0.0
    max_da = -np.inf
    vanished = False
    for b in range(part.shape[0]):
        dot += part[b, R_DOT]
        dn2 += part[b, R_DN2]
        dp2 += part[b, R_DP2]
        k2 += part[b, R_K2]
        sum_a += part[b, R_SUMA]
        live += int(part[b, R_LIVE])
        if part[b, R_MAXD2] > max_d2 or part[b, R_MAXD2] != part[b, R_MAXD2]:
            max_d2 = part[b, R_MAXD2]
        top1, top2 = top_two(top1, top2, part[b, R_TOP1])
        top1, top2 = top_two(top1, top2, part[b, R_TOP2])
        max_da = max(max_da, part[b, R_MAXDA])
        vanished = vanished or part[b, R_VANISHED] > 0.0
    return dot, dn2, dp2, k2, max_d2, sum_a, live, top1, top2, max_da, vanished


@njit(cache=True, nogil=True)
def _gone_of_blocks(part, gone, n):
    """The vanished bubbles of the blocks' ``gone[i0_b:]`` runs packed to the front of ``gone`` (ascending), their
    count, and the live volume (summed in block order)."""
    nblocks = part.shape[0]
    m = 0
    live_volume = 0.0
    for b in range(nblocks):
        i0 = (n * b) // nblocks
        for q in range(int(part[b, R_VANISHED])):
            gone[m] = gone[i0 + q]  # m <= i0 + q: packing forward never overwrites an unread entry
            m += 1
        live_volume += part[b, R_SUMV]
    return m, live_volume


@njit(cache=True, nogil=True, inline="always")
def _chunk_roots(c0, c1, vol, dim, factor, roots):
    """Live volumes of rows c0 .. c1-1 times ``factor``, their radii into ``roots[:c1 - c0]`` (a loop with no
    branch, which LLVM vectorises: see _euler_bubbles)."""
    for i in range(c0, c1):
        v = vol[i]
        v = v * factor if v > 0.0 else v
        vol[i] = v
        roots[i - c0] = radius_of_volume(v if v > 0.0 else 1.0, dim)


@njit(cache=True, nogil=True, inline="always")
def _shrunk_rows(i0, i1, vol, radii, inv_a, dim, factor, from_volumes, out):
    """Rows i0 .. i1-1 of :func:`_shrunk_radii`: out[0], out[1] = (sum of live a, live count)."""
    total = 0.0
    live = 0
    if not from_volumes:
        # R(f V) = f^(1/3) R(V) (f^(1/2) in 2D): the radii and 1/a scaled, within ~2 ulp of
        # the roots (a < 1 factor never grows a radius), a pass of products at memory speed
        s = cube_root(factor) if dim == 3 else math.sqrt(factor)
        inv_s = 1.0 / s
        for i in range(i0, i1):
            v = vol[i]
            up = v > 0.0  # a vanished bubble has a = 1/a = 0 already
            vol[i] = v * factor if up else v
            a = radii[i] * s
            radii[i] = a
            inv_a[i] = inv_a[i] * inv_s
            total += a
            live += up
        out[0] = total
        out[1] = live
        return
    roots = np.empty(ROOT_CHUNK)
    for c0 in range(i0, i1, ROOT_CHUNK):
        c1 = min(i1, c0 + ROOT_CHUNK)
        _chunk_roots(c0, c1, vol, dim, factor, roots)
        for i in range(c0, c1):
            if vol[i] > 0.0:
                a = roots[i - c0]
                radii[i] = a
                inv_a[i] = 1.0 / a
                total += a
                live += 1
            else:
                radii[i] = 0.0
                inv_a[i] = 0.0
    out[0] = total
    out[1] = live


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _shrunk_blocks(nblocks, vol, radii, inv_a, dim, factor, from_volumes, part):
    n = vol.shape[0]
    for b in prange(nblocks):
        _shrunk_rows(
            (n * b) // nblocks, (n * (b + 1)) // nblocks, vol, radii, inv_a, dim, factor, from_volumes, part[b]
        )


@njit(cache=True, nogil=True, error_model="numpy")
def _shrunk_radii(vol, radii, inv_a, dim, factor, from_volumes, part):
    """Every live volume times ``factor``, and the radii, 1/a and <a> that follow, after a removal.

    ``from_volumes``: the radii from the volumes (some volumes changed on
    their own: a vanished bubble's residual shared by a search outside the
    list); otherwise every radius is current and only the rattlers' factor
    is applied, as f^(1/3) to the radii and f^(-1/3) to 1/a, which is R(f V)
    to round-off at a fraction of the roots' cost. A removal only takes
    volume from live bubbles (its residual is negative, and a rattler's
    factor below 1), so no radius grows: the Verlet-buffer bounds and the top
    two radii from before stay bounds, and this pass leaves them alone (the
    radii and volumes only: half the memory traffic of
    :func:`_radii_refresh`). Returns <a>.
    """
    nblocks = part.shape[0]
    if nblocks == 1:
        _shrunk_rows(0, vol.shape[0], vol, radii, inv_a, dim, factor, from_volumes, part[0])
    else:
        _shrunk_blocks(nblocks, vol, radii, inv_a, dim, factor, from_volumes, part)
    total = 0.0
    live = 0
    for b in range(nblocks):
        total += part[b, 0]
        live += int(part[b, 1])
    return total / live if live > 0 else 0.0


@njit(cache=True, nogil=True, inline="always")
def _radii_rows(i0, i1, vol, radii, inv_a, pos, ref_pos, ref_rad, dim, from_volumes, out):
    """Rows i0 .. i1-1 of :func:`_radii_refresh`: out = (sum of live a, live count, top two a, top two excursions, NaN)."""
    total = 0.0
    live = 0
    top1 = 0.0
    top2 = 0.0
    e1 = -np.inf
    e2 = -np.inf
    nan = 0.0
    roots = np.empty(ROOT_CHUNK)
    for c0 in range(i0, i1, ROOT_CHUNK):
        c1 = min(i1, c0 + ROOT_CHUNK)
        if from_volumes:
            _chunk_roots(c0, c1, vol, dim, 1.0, roots)
        for i in range(c0, c1):
            if from_volumes:
                if vol[i] > 0.0:
                    a = roots[i - c0]
                    total += a
                    live += 1
                else:
                    a = 0.0
                radii[i] = a
            else:
                a = radii[i]
            inv_a[i] = 1.0 / a if a > 0.0 else 0.0
            top1, top2 = top_two(top1, top2, a)
            e = excursion_term(pos, ref_pos, radii, ref_rad, i)  # radii[i] is a by now
            if e != e:
                nan = 1.0
            e1, e2 = top_two(e1, e2, e)
    out[0] = total
    out[1] = live
    out[2] = top1
    out[3] = top2
    out[4] = e1
    out[5] = e2
    out[6] = nan


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _radii_blocks(nblocks, vol, radii, inv_a, pos, ref_pos, ref_rad, dim, from_volumes, part):
    n = pos.shape[0]
    for b in prange(nblocks):
        _radii_rows(
            (n * b) // nblocks, (n * (b + 1)) // nblocks, vol, radii, inv_a, pos, ref_pos, ref_rad, dim,
            from_volumes, part[b],
        )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _radii_refresh(vol, radii, inv_a, pos, ref_pos, ref_rad, dim, from_volumes, part):
    """Radii from volumes (if ``from_volumes``), 1/a, <a> of the live bubbles, the top two radii and the
    Verlet-buffer excursion, in one pass over the blocks of :func:`ase_foam.kernels.n_blocks`.

    One block: the same values as :func:`ase_foam.ripening.radii_from_volumes`,
    :func:`ase_foam.kernels.inverse_radii` and
    :func:`ase_foam.neighbors.max_pair_excursion` in turn. Returns (<a>, top1, top2, the largest
    excursion term, the excursion: the sum of the two largest).
    """
    nblocks = part.shape[0]
    if nblocks == 1:
        _radii_rows(0, pos.shape[0], vol, radii, inv_a, pos, ref_pos, ref_rad, dim, from_volumes, part[0])
    else:
        _radii_blocks(nblocks, vol, radii, inv_a, pos, ref_pos, ref_rad, dim, from_volumes, part)
    total = 0.0
    live = 0
    top1 = top2 = 0.0
    e1 = e2 = -np.inf
    nan = False
    for b in range(nblocks):
        total += part[b, 0]
        live += int(part[b, 1])
        top1, top2 = top_two(top1, top2, part[b, 2])
        top1, top2 = top_two(top1, top2, part[b, 3])
        e1, e2 = top_two(e1, e2, part[b, 4])
        e1, e2 = top_two(e1, e2, part[b, 5])
        nan = nan or part[b, 6] > 0.0
    mean = total / live if live > 0 else 0.0
    if nan:
        return mean, top1, top2, np.inf, np.inf
    return mean, top1, top2, e1, e1 + e2


@njit(cache=True, nogil=True, error_model="numpy")
def _euler_loop(
    pos,
    vol,
    radii,
    H,
    Hinv,
    ortho,
    dim,
    prm,
    skin,
    cell_size,
    ref_pos,
    ref_rad,
    r_buffer,
    offsets,
    partners,
    fs,
    cnt,
    kp0,
    kv0,
    rad_before,
    dprev,
    removed,
    rem_info,
    status,
    max_steps,
):
    """Explicit Euler, fused: one pass over the list (forces and fluxes) and one over the bubbles per step.

    The bubble pass (:func:`_euler_bubbles`) applies the rate law, moves the
    bubbles, updates volumes and radii, accumulates the divergence diagnostics
    and what bounds the Verlet-buffer excursion of the new state, so no other
    O(N) sweep is needed; from N = 2 * BLOCK_ROWS on it runs in the force loops' blocks,
    one thread each, its sums merged in block order (thread-count independent).
    Same arithmetic as the generic path; ``kv0`` holds the *pair* flux here.
    """
    n = pos.shape[0]
    xi = prm[P_XI]
    h = fs[F_DT]
    eps = prm[P_EPS]
    ripen = prm[P_RIPEN] > 0.0
    alpha = prm[P_ALPHA]
    b_mf = prm[P_BMF]
    max_disp = prm[P_MAXDISP]
    steps = 0
    stop = RUNNING
    n_removed = 0
    nblocks = kernels.n_blocks(n)  # the force loops' blocks: results do not depend on the thread count
    part = np.zeros((nblocks, N_PART))
    inv_a = np.empty(n)
    gone = np.empty(n, dtype=np.int64)  # the bubbles that vanished in a step, from the bubble pass
    # radii and <a> from the volumes at every entry (the caller may have changed volumes), 1/a
    # and the list's excursion: the same pass, in the same blocks, as after a removal below
    mean_a, _, _, e_top, excursion = _radii_refresh(vol, radii, inv_a, pos, ref_pos, ref_rad, dim, ripen, part)
    if ripen:
        fs[F_MEANA] = mean_a
    owner_start = np.empty(0, dtype=np.int64)  # the list's transpose, built at the first removal after a build
    owner_rows = np.empty(0, dtype=partners.dtype)
    owners_of_build = -1
    spill = kernels.spill_for(offsets, kernels.spill_buffers(0, 4 if ripen else 3))
    while True:
        if cnt[C_HAVEK1] == 0:
            offsets, partners, e_top, excursion, spill = _fused_eval(
                pos, radii, inv_a, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer,
                offsets, partners, e_top, excursion, eps, xi, ripen, kp0, kv0, fs, cnt, status, spill,
            )  # fmt: skip
            if status[0] >= 0:
                stop = COINCIDENT
                break
            if not math.isfinite(fs[F_ENERGY]):
                stop = DIVERGED
                break
        if steps >= max_steps:
            break
        mean_a = fs[F_MEANA]
        inv_mean = 1.0 / mean_a if mean_a > 0.0 else 0.0
        if nblocks == 1:
            _euler_bubbles(
                0, n, h, pos, vol, radii, inv_a, kp0, kv0, dprev, rad_before, ref_pos, ref_rad, ripen, alpha, b_mf,
                inv_mean, dim, gone, part[0],
            )  # fmt: skip
        else:
            _euler_bubbles_blocks(
                nblocks, h, pos, vol, radii, inv_a, kp0, kv0, dprev, rad_before, ref_pos, ref_rad, ripen, alpha,
                b_mf, inv_mean, dim, gone, part,
            )  # fmt: skip
        dot, dn2, dp2, k2, max_d2, sum_a, live, top1, top2, max_da, vanished = _merge_blocks(part)
        e_top, excursion, e_removal = _bounds_after_step(e_top, excursion, max_d2, max_da)
        fs[F_T] += h
        steps += 1
        cnt[C_ACCEPTED] += 1
        cnt[C_HAVEK1] = 0
        if live > 0:
            fs[F_MEANA] = sum_a / live
        if not math.isfinite(dn2) or math.sqrt(max_d2) > max_disp * mean_a:  # (a NaN d2 leaves max_d2 alone)
            stop = DIVERGED
            break
        if _unstable(dot, dn2, dp2, k2, h, prm, fs, cnt):
            stop = DIVERGED
            break
        if vanished:
            # the vanished bubbles stay in place with a = 0 (the kernels skip them) until the
            # caller drops them; the volumes their removal changed give new radii, <a> and excursion
            if owners_of_build != cnt[C_BUILDS]:  # the list changed: its transpose, once per build
                owner_start, owner_rows = list_owners(offsets, partners)
                owners_of_build = cnt[C_BUILDS]
            n_gone, live_volume = _gone_of_blocks(part, gone, n)
            # the contact test (the list where e_k + max_i e_i <= r_buffer) takes the bound on the
            # maximum, made exact where a bubble fails it: the exact test's decisions
            e_removal += _BOUND_SLACK * (abs(e_removal) + r_buffer[0])
            n_removed, d_radii, everyone, factor = remove_candidates(
                vol, pos, rad_before, radii, inv_a, dim, H, Hinv, ortho, offsets, partners, owner_start, owner_rows,
                ref_pos, ref_rad, r_buffer, e_removal, True, gone, n_gone, live_volume, removed, rem_info, n_removed,
                fs[F_T], steps,
            )  # fmt: skip
            # the volumes only shrank (the residuals are negative): top1, top2 and the excursion
            # bounds stay bounds
            if everyone:  # the rattlers' factor applied in the radius pass
                fs[F_MEANA] = _shrunk_radii(vol, radii, inv_a, dim, factor, everyone == EVERY_VOLUME, part)
            elif live > 0:  # <a> follows the contacts' radius changes
                fs[F_MEANA] = (sum_a + d_radii) / live
            if n_removed >= removed.shape[0] // 2:
                stop = REMOVAL  # the caller drains the records
                break
            if n - n_removed < prm[P_MINB]:
                stop = TOO_FEW
                break
        if ripen and top1 + top2 >= prm[P_HALFH]:
            top1, top2 = _top_two_radii(radii)  # exact: after a removal these were bounds
            if top1 + top2 >= prm[P_HALFH] and _ends_run(pos, radii, H, Hinv, ortho, dim, prm, top1):
                stop = SPANNING
                break
    if cnt[C_HAVEK1] == 0 and stop != COINCIDENT and stop != DIVERGED:
        offsets, partners, e_top, excursion, spill = _fused_eval(
            pos, radii, inv_a, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer,
            offsets, partners, e_top, excursion, eps, xi, ripen, kp0, kv0, fs, cnt, status, spill,
        )  # fmt: skip
    return steps, stop, offsets, partners, n_removed


@njit(cache=True, nogil=True)
def _rosenbrock_stages(
    method, h, pos, vol, radii, rad_before, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer,
    offsets, partners, fs, cnt, kp, kv, ypos, yvol, status, work,
):  # fmt: skip
    """ROS1's or ROS2's step from y = (pos, vol) into (ypos, yvol); returns (stop, offsets, partners).

    Each stage solves (I + c H) k = f with c = gamma h / xi, H the contacts'
    Hessian at y, by block-Jacobi CG (``work``: its arrays, allocated once per
    call); ``kp[0]``/``kv[0]`` hold f(y) on entry. ``stop`` is RUNNING unless
    a solve failed (SOLVER_FAILED: the landscape's negative curvature beats
    1/c) or two centres coincided at ROS2's second stage (COINCIDENT).
    """
    ci, cj, Kc, Dinv, w1, w2, w3, w4 = work
    n = pos.shape[0]
    gamma = 1.0 if method == ROS1 else GAMMA_ROS2
    c = gamma * h / prm[P_XI]
    m = kernels.contact_stiffness(pos, rad_before, H, Hinv, ortho, dim, offsets, partners, prm[P_EPS], ci, cj, Kc)
    _block_jacobi(ci, cj, Kc, m, c, n, Dinv)
    it = _pcg(ci, cj, Kc, m, c, Dinv, kp[0], kp[1], w1, w2, w3, w4, prm[P_CGTOL], int(prm[P_CGMAX]))
    if it < 0:
        return SOLVER_FAILED, offsets, partners
    cnt[C_CGITER] += it
    for i in range(n):
        for a in range(3):
            ypos[i, a] = pos[i, a] + h * kp[1, i, a]
        yvol[i] = vol[i] + h * kv[0, i]
    if method == ROS1:
        return RUNNING, offsets, partners
    # ROS2's second stage: f at the first stage's end point, less 2 k_1, through the same matrix
    _, offsets, partners = _rhs(
        ypos, yvol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners,
        kp[2], kv[2], fs, cnt, status, False,
    )  # fmt: skip
    if status[0] >= 0:
        return COINCIDENT, offsets, partners
    for i in range(n):
        for a in range(3):
            kp[2, i, a] -= 2.0 * kp[1, i, a]
    it = _pcg(ci, cj, Kc, m, c, Dinv, kp[2], kp[3], w1, w2, w3, w4, prm[P_CGTOL], int(prm[P_CGMAX]))
    if it < 0:
        return SOLVER_FAILED, offsets, partners
    cnt[C_CGITER] += it
    for i in range(n):
        for a in range(3):
            ypos[i, a] = pos[i, a] + h * (1.5 * kp[1, i, a] + 0.5 * kp[3, i, a])
        yvol[i] = vol[i] + 0.5 * h * (kv[0, i] + kv[2, i])
    return RUNNING, offsets, partners


@njit(cache=True, nogil=True)
def _runge_kutta_stages(
    A, bw, h, pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer,
    offsets, partners, fs, cnt, kp, kv, ypos, yvol, status,
):  # fmt: skip
    """An explicit Runge-Kutta step (tableau ``A``, weights ``bw``) from y into (ypos, yvol).

    ``kp[0]``/``kv[0]`` hold f(y) on entry; stages 1 .. S-1 go to ``kp[s]``/
    ``kv[s]``. Returns (stop, energy at the last stage, offsets, partners):
    stop is RUNNING, COINCIDENT or DIVERGED (a non-finite stage energy).
    """
    S = A.shape[0]
    n = pos.shape[0]
    e_s = 0.0
    for s in range(1, S):
        stage_state(A, s, h, pos, vol, kp, kv, ypos, yvol)
        e_s, offsets, partners = _rhs(
            ypos, yvol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets,
            partners, kp[s], kv[s], fs, cnt, status, False,
        )  # fmt: skip
        if status[0] >= 0:
            return COINCIDENT, e_s, offsets, partners
        if not math.isfinite(e_s):
            return DIVERGED, e_s, offsets, partners
    for i in range(n):
        for a in range(3):
            acc = 0.0
            for q in range(S):
                acc += bw[q] * kp[q, i, a]
            ypos[i, a] = pos[i, a] + h * acc
        acc = 0.0
        for q in range(S):
            acc += bw[q] * kv[q, i]
        yvol[i] = vol[i] + h * acc
    return RUNNING, e_s, offsets, partners


@njit(cache=True, nogil=True)
def _embedded_error(be, h, kp, kv, vol, dim, rtol, mean_a, n_live):
    """BS23's error estimate h sum_q be_q k_q, as an RMS over the live bubbles' dim + 1 components.

    Displacements are in units of rtol <a>, volume changes in units of
    rtol V_i; bubbles that vanished but are still in the arrays add nothing.
    """
    S = be.shape[0]
    err2 = 0.0
    sc_len = rtol * mean_a
    for i in range(vol.shape[0]):
        for a in range(dim):
            acc = 0.0
            for q in range(S):
                acc += be[q] * kp[q, i, a]
            err2 += (h * acc / sc_len) ** 2
        acc = 0.0
        for q in range(S):
            acc += be[q] * kv[q, i]
        sc_v = rtol * max(abs(vol[i]), 1e-12)
        err2 += (h * acc / sc_v) ** 2
    return math.sqrt(err2 / max(n_live * (dim + 1), 1))


@njit(cache=True, nogil=True)
def _step_displacements(pos, ypos, dprev):
    """dprev <- the step's displacements ypos - pos; returns (max_i |d_i|^2, d . d_prev, d . d, d_prev . d_prev),
    what the divergence tests read (the largest move, and whether steps alternate in sign while growing)."""
    max_d2 = 0.0
    dot = 0.0
    dn2 = 0.0
    dp2 = 0.0
    for i in range(pos.shape[0]):
        for a in range(3):
            d = ypos[i, a] - pos[i, a]
            dot += d * dprev[i, a]
            dn2 += d * d
            dp2 += dprev[i, a] * dprev[i, a]
            dprev[i, a] = d
        di2 = dprev[i, 0] ** 2 + dprev[i, 1] ** 2 + dprev[i, 2] ** 2
        if di2 > max_d2:
            max_d2 = di2
    return max_d2, dot, dn2, dp2


@njit(cache=True, nogil=True)
def _after_step(
    pos, vol, radii, rad_before, kv, H, Hinv, ortho, dim, prm, ref_pos, ref_rad, r_buffer, offsets, partners,
    fs, cnt, removed, rem_info, n_removed, steps,
):  # fmt: skip
    """The events of an accepted step: removals of the bubbles whose volume reached zero, then (ripening) the
    radii and <a> from the volumes and the ends of the run. Returns (stop, n_removed)."""
    vanished = False
    for i in range(vol.shape[0]):
        if vol[i] <= 0.0 and rad_before[i] > 0.0:
            vanished = True
            break
    if vanished:
        # radii, <a> and the top two follow from the volumes below
        n_removed, _, _ = remove_vanished_listed(
            vol, pos, rad_before, radii, kv[1, :0], dim, H, Hinv, ortho, offsets, partners,
            np.empty(0, dtype=np.int64), partners[:0], ref_pos, ref_rad, r_buffer, np.nan, removed, rem_info,
            n_removed, fs[F_T], steps,
        )  # fmt: skip
        cnt[C_HAVEK1] = 0
        if n_removed >= removed.shape[0] // 2:
            return REMOVAL, n_removed
    if prm[P_RIPEN] > 0.0:
        mean_a, top1, top2 = radii_from_volumes(vol, radii, dim)
        fs[F_MEANA] = mean_a
        if top1 + top2 >= prm[P_HALFH] and _ends_run(pos, radii, H, Hinv, ortho, dim, prm, top1):
            return SPANNING, n_removed
        if vanished and pos.shape[0] - n_removed < prm[P_MINB]:
            return TOO_FEW, n_removed
    return RUNNING, n_removed


@njit(cache=True, nogil=True)
def advance(
    method, A, bw, be, pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer,
    offsets, partners, fs, cnt, kp, kv, ypos, yvol, rad_before, dprev, removed, rem_info, status, max_steps,
):  # fmt: skip
    """Advance up to ``max_steps`` accepted steps or until ``fs[F_TSTOP]``.

    Returns (steps, stop code, offsets, partners, n_removed). On exit with
    ``cnt[C_HAVEK1] == 1``, ``kp[0]``/``kv[0]`` hold f(y) and ``fs[F_ENERGY]``
    the energy of the final state. Euler has a loop of its own
    (:func:`_euler_loop`, one fused pass a step); the other methods step here:
    f(y), the stages (:func:`_runge_kutta_stages`, :func:`_rosenbrock_stages`),
    BS23's step control, the divergence tests, then the step's events
    (:func:`_after_step`).
    """
    if method == EULER:
        return _euler_loop(
            pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets,
            partners, fs, cnt, kp[0], kv[0], rad_before, dprev, removed, rem_info, status, max_steps,
        )  # fmt: skip
    n = pos.shape[0]
    steps = 0
    stop = RUNNING
    n_removed = 0
    adaptive = method == BS23
    implicit = method == ROS1 or method == ROS2
    explicit_fixed = not adaptive and not implicit
    t_stop = fs[F_TSTOP]
    cap = partners.shape[0] if implicit else 1
    nw = n if implicit else 1
    w1 = np.empty((nw, 3))
    work = (np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64), np.empty((cap, 3, 3)),
            np.empty((nw, 3, 3)), w1, np.empty_like(w1), np.empty_like(w1), np.empty_like(w1))  # fmt: skip
    e_s = 0.0
    h_nominal = 0.0
    radii_valid = False
    while True:
        if cnt[C_HAVEK1] == 0:
            fs[F_ENERGY], offsets, partners = _rhs(
                pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets,
                partners, kp[0], kv[0], fs, cnt, status, radii_valid,
            )  # fmt: skip
            radii_valid = True
            cnt[C_HAVEK1] = 1
            if status[0] >= 0:
                stop = COINCIDENT
                break
            if not math.isfinite(fs[F_ENERGY]):
                stop = DIVERGED
                break
        if steps >= max_steps:
            break
        if fs[F_T] >= t_stop:
            stop = TIME_REACHED
            break
        h = fs[F_DT]
        if adaptive and h > prm[P_DTMAX]:
            # an embedded error estimate only sees an unstable mode once it has
            # grown; capping h at the stability limit keeps it from growing
            h = prm[P_DTMAX]
            fs[F_DT] = h
        clipped = False
        if adaptive and fs[F_T] + h >= t_stop:
            h_nominal = h
            h = t_stop - fs[F_T]
            clipped = True
        mean_a = fs[F_MEANA]
        rad_before[:] = radii  # radii of the current state y (valid here)
        if implicit:
            stop, offsets, partners = _rosenbrock_stages(
                method, h, pos, vol, radii, rad_before, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad,
                r_buffer, offsets, partners, fs, cnt, kp, kv, ypos, yvol, status, work,
            )  # fmt: skip
        else:
            stop, e_s, offsets, partners = _runge_kutta_stages(
                A, bw, h, pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer,
                offsets, partners, fs, cnt, kp, kv, ypos, yvol, status,
            )  # fmt: skip
        if stop != RUNNING:
            break
        if adaptive:
            err = _embedded_error(be, h, kp, kv, vol, dim, prm[P_RTOL], mean_a, n - n_removed)
            if not math.isfinite(err) or err > 1.0:
                radii[:] = rad_before  # the stages left their own radii behind
                cnt[C_REJECTED] += 1
                fac = 0.2 if not math.isfinite(err) else max(0.2, 0.9 * err ** (-1.0 / 3.0))
                fs[F_DT] = h * fac
                if fs[F_DT] < prm[P_DTMIN]:
                    stop = DT_UNDERFLOW
                    break
                continue
            fs[F_DT] = h * min(5.0, max(0.2, 0.9 * err ** (-1.0 / 3.0) if err > 0.0 else 5.0))
        # the step is accepted unless it diverged
        max_d2, dot, dn2, dp2 = _step_displacements(pos, ypos, dprev)
        if not math.isfinite(max_d2) or math.sqrt(max_d2) > prm[P_MAXDISP] * mean_a:
            stop = DIVERGED
            break
        if explicit_fixed:
            k2 = 0.0
            for i in range(n):
                k2 += kp[0, i, 0] ** 2 + kp[0, i, 1] ** 2 + kp[0, i, 2] ** 2
            if _unstable(dot, dn2, dp2, k2, h, prm, fs, cnt):
                stop = DIVERGED
                break
        pos[:, :] = ypos
        vol[:] = yvol
        if clipped:
            fs[F_T] = t_stop  # land exactly on the requested time
            fs[F_DT] = max(fs[F_DT], h_nominal) if fs[F_DT] >= h else fs[F_DT]
        else:
            fs[F_T] += h
        steps += 1
        cnt[C_ACCEPTED] += 1
        if adaptive:  # first same as last: BS23's last stage is f(y_new)
            kp[0, :, :] = kp[A.shape[0] - 1]
            kv[0, :] = kv[A.shape[0] - 1]
            fs[F_ENERGY] = e_s
            cnt[C_HAVEK1] = 1
        else:
            cnt[C_HAVEK1] = 0
        stop, n_removed = _after_step(
            pos, vol, radii, rad_before, kv, H, Hinv, ortho, dim, prm, ref_pos, ref_rad, r_buffer, offsets, partners,
            fs, cnt, removed, rem_info, n_removed, steps,
        )  # fmt: skip
        if stop != RUNNING:
            break
        radii_valid = True
    if cnt[C_HAVEK1] == 0 and stop != COINCIDENT and stop != DIVERGED:
        # leave f(y) and the energy of the final state for the caller (and the next step)
        fs[F_ENERGY], offsets, partners = _rhs(
            pos, vol, radii, H, Hinv, ortho, dim, prm, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners,
            kp[0], kv[0], fs, cnt, status, radii_valid,
        )  # fmt: skip
        cnt[C_HAVEK1] = 1
    return steps, stop, offsets, partners, n_removed
