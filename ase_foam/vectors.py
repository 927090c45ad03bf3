"""Vector updates of the optimisers over the threads, with results independent of the thread count.

The force kernels split the bubbles into row blocks whose number depends on N
alone (:func:`ase_foam.neighbors.n_blocks`); the per-bubble updates of a
minimiser (FIRE's velocity mixing and move, the largest step, the dot
products that steer it) run in the same blocks here, one thread each.

* Element-wise updates give the same values in any blocking.
* Maxima (the largest force, the largest step) merge exactly.
* Dot products are summed row by row inside a block (FIRE's fused passes
  keep one running sum per component), then block by block in block order:
  the same sum for any thread count, though not the same rounding as BLAS's
  ``np.dot``, which the serial loops (one block, N < 2 * BLOCK_ROWS) keep.

FIRE's step goes in three passes (:func:`force_sums`, :func:`kick`,
:func:`mix_move`), each the single updates' arithmetic fused: at N = 1e5 the
step went 66-70 -> 63 ns per bubble on one thread (interleaved A/B). The move
reports its largest step, not the Verlet-list excursion: the caller bounds
the excursion from it and computes it exactly only when the bound reaches the
buffer (:func:`ase_foam.neighbors.excursion_after_moves`), as the ripening
loop and the calculator's positions pass do, with the same rebuilds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .neighbors import _block_bounds


@njit(cache=True, nogil=True, parallel=True)
def dot_blocks(a, b, nblocks):
    """sum(a * b) over (N, 3) arrays: rows in order inside each block, blocks in order."""
    bounds = _block_bounds(a.shape[0], nblocks)
    part = np.zeros(nblocks)
    for k in prange(nblocks):
        s = 0.0
        for i in range(bounds[k], bounds[k + 1]):
            s += a[i, 0] * b[i, 0]
            s += a[i, 1] * b[i, 1]
            s += a[i, 2] * b[i, 2]
        part[k] = s
    total = 0.0
    for k in range(nblocks):
        total += part[k]
    return total


@njit(cache=True, nogil=True, parallel=True)
def max_norm_blocks(a, nblocks):
    """max_i |a_i| of an (N, 3) array (exact in any blocking)."""
    bounds = _block_bounds(a.shape[0], nblocks)
    part = np.zeros(nblocks)
    for k in prange(nblocks):
        part[k] = max_norm2_rows(a, bounds[k], bounds[k + 1])
    return math.sqrt(part.max())


@njit(cache=True, nogil=True, inline="always")
def max_norm2_rows(a, r0, r1):
    """max |a_i|^2 over rows r0 .. r1-1 (0 for none)."""
    m = 0.0
    for i in range(r0, r1):
        m = max(m, a[i, 0] ** 2 + a[i, 1] ** 2 + a[i, 2] ** 2)
    return m


@njit(cache=True, nogil=True, parallel=True)
def axpby_blocks(y, alpha, beta, x, nblocks):
    """y <- alpha y + beta x, element-wise (alpha = 1 gives y + beta x exactly: 1.0 * y is y)."""
    bounds = _block_bounds(y.shape[0], nblocks)
    for k in prange(nblocks):
        for i in range(bounds[k], bounds[k + 1]):
            for d in range(3):
                y[i, d] = alpha * y[i, d] + beta * x[i, d]


@njit(cache=True, nogil=True, inline="always")
def capped_step(vel, i, dt, maxstep):
    """The displacement dt v_i of bubble i, scaled down to length ``maxstep`` if longer (maxstep <= 0: no cap)."""
    sx = dt * vel[i, 0]
    sy = dt * vel[i, 1]
    sz = dt * vel[i, 2]
    if maxstep > 0.0:
        d = math.sqrt(sx * sx + sy * sy + sz * sz)
        if d > maxstep:
            sx *= maxstep / d
            sy *= maxstep / d
            sz *= maxstep / d
    return sx, sy, sz


@njit(cache=True, nogil=True, inline="always")
def _force_sums_rows(f, v, r0, r1, out):
    """Rows r0 .. r1-1 into ``out = [max |f_i|^2, f . v, f . f, v . v]``."""
    m = 0.0
    px = py = pz = 0.0
    fx2 = fy2 = fz2 = 0.0
    vx2 = vy2 = vz2 = 0.0
    for i in range(r0, r1):
        fx, fy, fz = f[i, 0], f[i, 1], f[i, 2]
        vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
        m = max(m, fx * fx + fy * fy + fz * fz)
        px += fx * vx
        py += fy * vy
        pz += fz * vz
        fx2 += fx * fx
        fy2 += fy * fy
        fz2 += fz * fz
        vx2 += vx * vx
        vy2 += vy * vy
        vz2 += vz * vz
    out[0] = m
    out[1] = (px + py) + pz
    out[2] = (fx2 + fy2) + fz2
    out[3] = (vx2 + vy2) + vz2


@njit(cache=True, nogil=True, parallel=True)
def _force_sums_blocks(f, v, nblocks, out):
    bounds = _block_bounds(f.shape[0], nblocks)
    per = np.empty((nblocks, 4))
    for k in prange(nblocks):
        _force_sums_rows(f, v, bounds[k], bounds[k + 1], per[k])
    _merge_sums(per, out)


@njit(cache=True, nogil=True, inline="always")
def _merge_sums(per, out):
    """Blocks' rows of (max, sums...) into ``out``: the maxima exactly, the sums in block order."""
    out[0] = per[0, 0]
    for c in range(1, per.shape[1]):
        out[c] = per[0, c]
    for k in range(1, per.shape[0]):
        out[0] = max(out[0], per[k, 0])
        for c in range(1, per.shape[1]):
            out[c] += per[k, c]


@njit(cache=True, nogil=True)
def force_sums(f, v, nblocks, out):
    """``out = [max_i |f_i|^2, f . v, f . f, v . v]``: in blocks one pass (the same for any thread count);
    in one block the largest force, then BLAS's dot products, whose rounding the serial loops and ASE-style
    FIRE in numpy share (the optimiser amplifies a difference of one ulp to 1e-3 in a few hundred steps)."""
    if nblocks > 1:
        _force_sums_blocks(f, v, nblocks, out)
        return
    fl = f.reshape(-1)
    vl = v.reshape(-1)
    out[0] = max_norm2_rows(f, 0, f.shape[0])
    out[1] = np.dot(fl, vl)
    out[2] = np.dot(fl, fl)
    out[3] = np.dot(vl, vl)


@njit(cache=True, nogil=True, inline="always")
def _kick_rows(v, f, dt, r0, r1):
    """v <- v + dt f over rows r0 .. r1-1; returns the new v . v (one chain per component)."""
    sx = sy = sz = 0.0
    for i in range(r0, r1):
        vx = v[i, 0] + dt * f[i, 0]
        vy = v[i, 1] + dt * f[i, 1]
        vz = v[i, 2] + dt * f[i, 2]
        v[i, 0] = vx
        v[i, 1] = vy
        v[i, 2] = vz
        sx += vx * vx
        sy += vy * vy
        sz += vz * vz
    return (sx + sy) + sz


@njit(cache=True, nogil=True, parallel=True)
def _kick_blocks(v, f, dt, nblocks):
    bounds = _block_bounds(v.shape[0], nblocks)
    part = np.zeros(nblocks)
    for k in prange(nblocks):
        part[k] = _kick_rows(v, f, dt, bounds[k], bounds[k + 1])
    total = 0.0
    for k in range(nblocks):
        total += part[k]
    return total


@njit(cache=True, nogil=True)
def kick(v, f, dt, nblocks):
    """v <- v + dt f; returns |v|^2 after it, in the same pass in blocks (in one block BLAS's, as force_sums)."""
    if nblocks > 1:
        return _kick_blocks(v, f, dt, nblocks)
    vl = v.reshape(-1)
    fl = f.reshape(-1)
    for k in range(vl.shape[0]):
        vl[k] = vl[k] + dt * fl[k]
    return np.dot(vl, vl)


@njit(cache=True, nogil=True, inline="always")
def _mix_move_rows(pos, v, f, a, b, kick_dt, dt, maxstep, r0, r1, mix):
    """v <- a v + b f (with ``mix``), then v <- v + kick_dt f, then pos <- pos + the capped dt v, rows r0 .. r1-1;
    returns the largest squared step (NaN if a step is NaN)."""
    m = 0.0
    nan = 0
    kicked = kick_dt != 0.0
    for i in range(r0, r1):
        for d in range(3):
            x = a * v[i, d] + b * f[i, d] if mix else v[i, d]
            v[i, d] = x + kick_dt * f[i, d] if kicked else x
        sx, sy, sz = capped_step(v, i, dt, maxstep)
        pos[i, 0] += sx
        pos[i, 1] += sy
        pos[i, 2] += sz
        d2 = sx * sx + sy * sy + sz * sz
        m = max(m, d2)
        nan += d2 != d2
    return np.nan if nan else m  # a NaN step makes the caller's bound NaN: it takes the exact test


@njit(cache=True, nogil=True, parallel=True)
def _mix_move_blocks(pos, v, f, a, b, kick_dt, dt, maxstep, nblocks, mix):
    bounds = _block_bounds(pos.shape[0], nblocks)
    per = np.empty(nblocks)
    for k in prange(nblocks):
        per[k] = _mix_move_rows(pos, v, f, a, b, kick_dt, dt, maxstep, bounds[k], bounds[k + 1], mix)
    m = 0.0
    for k in range(nblocks):
        if per[k] != per[k]:
            return np.nan
        m = max(m, per[k])
    return m


@njit(cache=True, nogil=True)
def mix_move(pos, v, f, a, b, kick_dt, dt, maxstep, nblocks, mix):
    """FIRE's velocity mixing (v <- a v + b f, with ``mix``), a kick (v <- v + kick_dt f) and the capped move
    pos <- pos + dt v in one pass; returns max_i |step_i|^2 (NaN where a step is NaN), from which the caller
    bounds the Verlet-list excursion (:func:`ase_foam.neighbors.excursion_after_moves`). Each is the single update's
    arithmetic, element by element (``kick_dt = 0``: no kick), and the maximum is exact in any blocking."""
    if nblocks > 1:
        return _mix_move_blocks(pos, v, f, a, b, kick_dt, dt, maxstep, nblocks, mix)
    return _mix_move_rows(pos, v, f, a, b, kick_dt, dt, maxstep, 0, pos.shape[0], mix)
