"""Vector updates of the optimisers over the threads, with results independent of the thread count.

The force kernels split the bubbles into row blocks whose number depends on N
alone (:func:`ase_foam.neighbors.n_blocks`); the per-bubble updates of a
minimiser (FIRE's velocity mixing and move, the Verlet-list excursion, the
dot products that steer it) run in the same blocks here, one thread each.

* Element-wise updates give the same values in any blocking.
* Maxima (the largest force, the two largest excursions) merge exactly.
* Dot products are summed row by row inside a block, then block by block in
  block order: the same sum for any thread count, though not the same
  rounding as BLAS's ``np.dot``, which the serial loops (one block, N < 2 *
  BLOCK_ROWS) keep.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .neighbors import _block_bounds, excursion_term, merge_excursions, top_two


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
        m = 0.0
        for i in range(bounds[k], bounds[k + 1]):
            m = max(m, a[i, 0] ** 2 + a[i, 1] ** 2 + a[i, 2] ** 2)
        part[k] = m
    return math.sqrt(part.max())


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


@njit(cache=True, nogil=True, parallel=True)
def move_blocks(pos, vel, dt, maxstep, radii, ref_pos, ref_rad, nblocks):
    """pos <- pos + capped dt v; returns the Verlet-list excursion of the new positions.

    The excursion is :func:`ase_foam.neighbors.max_pair_excursion`'s (the sum
    of the two largest |r_i - r_i^ref| + a_i - a_i^ref, inf for a NaN state), exactly.
    """
    bounds = _block_bounds(pos.shape[0], nblocks)
    per = np.empty((nblocks, 3))
    for k in prange(nblocks):
        t1 = -np.inf
        t2 = -np.inf
        nan = False
        for i in range(bounds[k], bounds[k + 1]):  # the move and the excursion in one sweep of the block
            sx, sy, sz = capped_step(vel, i, dt, maxstep)
            pos[i, 0] += sx
            pos[i, 1] += sy
            pos[i, 2] += sz
            v = excursion_term(pos, ref_pos, radii, ref_rad, i)
            if v != v:
                nan = True
            else:
                t1, t2 = top_two(t1, t2, v)
        per[k, 0] = t1
        per[k, 1] = t2
        per[k, 2] = nan
    return merge_excursions(per)
