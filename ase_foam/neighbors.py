"""Polydisperse cell list and Verlet buffer (the paper's SI, Algorithm 1).

The list is *non-redundant*: bubble ``i`` stores only partners ``j`` that are
smaller (``a_j < a_i``, ties broken by index ``j < i``), so each pair appears
once. Because the larger bubble owns the pair, ``i`` only has to search
``ceil((2 a_i + r_buffer) / l_c)`` cells out: a small bubble searches a few
cells, a large one more, which is what makes a single cell size ``l_c``
(about the mean radius) efficient for a broad radius distribution. Within a
cell the bubbles are sorted by radius, so the scan of a cell stops at the first
bubble that is not smaller than ``i``.

Verlet buffer: the list keeps every pair with ``r < a_i + a_j + r_buffer``.
A pair absent from the list can come into contact only after
``(|dr_i| + da_i) + (|dr_j| + da_j) > r_buffer``, where ``dr`` is the
displacement and ``da`` the *signed* radius growth since the last build. The
cheap sufficient test sums the two largest per-bubble values. With it the
buffered results are identical to a fresh build (to summation-order round-off).

Storage is CSR: partners of ``i`` are ``partners[offsets[i]:offsets[i+1]]``.
Memory is linear in N; the partner array grows by doubling inside the build,
so it can never overflow.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from llvmlite.binding import llvm_version_info
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from .geometry import Box

# The cells' side in mean radii where none is given. Measured on relaxed Weibull foams (one thread, the
# dynamics' skin 0.1, rows sorted): a build took 388 / 343 / 313 ns per bubble at 3 / 4 / 5 <a> for N = 1e3
# in 3D, 413 / 361 / 333 at 1e4, 497 / 486 / 394 at 1e6; in 2D 418 / 374 / 334 at 1e5 (217 / 265 / 239 at
# 1e3). 6 <a> leaves too few cells across a small box (1531 at 1e3 in 3D).
CELL_MEAN_RADII = 5.0


@njit(cache=True, nogil=True, inline="always")
def min_image(dx, dy, dz, H, Hinv, ortho):
    """Nearest periodic image of a difference vector (positions never wrapped)."""
    if ortho:
        dx -= H[0, 0] * np.rint(dx * Hinv[0, 0])
        dy -= H[1, 1] * np.rint(dy * Hinv[1, 1])
        dz -= H[2, 2] * np.rint(dz * Hinv[2, 2])
        return dx, dy, dz
    s0 = dx * Hinv[0, 0] + dy * Hinv[1, 0] + dz * Hinv[2, 0]
    s1 = dx * Hinv[0, 1] + dy * Hinv[1, 1] + dz * Hinv[2, 1]
    s2 = dx * Hinv[0, 2] + dy * Hinv[1, 2] + dz * Hinv[2, 2]
    s0 -= np.rint(s0)
    s1 -= np.rint(s1)
    s2 -= np.rint(s2)
    return (
        s0 * H[0, 0] + s1 * H[1, 0] + s2 * H[2, 0],
        s0 * H[0, 1] + s1 * H[1, 1] + s2 * H[2, 1],
        s0 * H[0, 2] + s1 * H[1, 2] + s2 * H[2, 2],
    )


# the intrinsic's name takes its pointer type: opaque from LLVM 15 on, i8* before
_PREFETCH_INTRINSIC = "llvm.prefetch.p0" if llvm_version_info[0] >= 15 else "llvm.prefetch.p0i8"


@intrinsic
def prefetch_row(typingctx, arr, row):
    """Hint the cache to fetch ``arr[row]`` (the row's first element; a hint: never faults, changes nothing)."""

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        zero = context.get_constant(types.intp, 0)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]] + [zero] * (aryty.ndim - 1),
                                       wraparound=False)  # fmt: skip
        i8p = ir.PointerType(ir.IntType(8))
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, _PREFETCH_INTRINSIC)
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])  # read, keep, data
        return context.get_dummy_value()

    return types.void(arr, types.intp), codegen


@intrinsic
def _float_bits(typingctx, x):
    """The bits of a float64 as an int64 (a bit cast, no conversion)."""

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, i):
    """The float64 whose bits are the int64 ``i``."""

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


_SIGN_OFF = np.int64(0x7FFFFFFFFFFFFFFF)
_INF_MAGNITUDE = np.int64(0x7FF0000000000000)  # the bits of +inf: NaNs' magnitudes are above


@njit(cache=True, nogil=True, inline="always")
def _magnitude(x):
    """|x|'s bits as an int64: ordered as |x| for finite values and inf, above inf's for NaN (a max that vectorises)."""
    return _float_bits(x) & _SIGN_OFF


# Threads take fixed blocks of rows (the force loops of :mod:`ase_foam.kernels`, the list build): the block count depends on N only, never on the
# thread count, so results are bit-identical for any number of threads. A block
# writes its own rows' forces directly; a force on a bubble of another block is
# spilled and added after all blocks, in block order. On spatially ordered input
# (what the builders and the dynamics hand over) 4 blocks at N = 1e5 spill 7% of
# the pairs: one thread pays 8% for the blocks, two run 1.85x faster than the
# serial loop (12 blocks: 14%, +15% and 1.7x; docs/benchmarks.md).
BLOCK_ROWS = 16384
RUN_CHUNK = 32  # candidates tested at a time in the list build's branch-free loop
MAX_BLOCKS = 64
# A permutation of N >= SORT_MIN_BUBBLES rows (scattered input, see the calculator) gathers and
# scatters rows at random: asking for the row PERMUTE_AHEAD ahead takes 10-20% off each at N = 1e5-1e6.
PERMUTE_AHEAD = 16
GATHER_ROWS = 1024  # rows per chunk of the calculator's gather of sorted rows (24 KB: in L1)


@njit(cache=True, nogil=True)
def n_blocks(n):
    """Row blocks for N bubbles: the largest power of two <= N / BLOCK_ROWS (1: the serial loop), at most MAX_BLOCKS."""
    b = 1
    while 2 * b <= n // BLOCK_ROWS and 2 * b <= MAX_BLOCKS:
        b *= 2
    return b


@njit(cache=True, nogil=True, inline="always")
def _block_bounds(n, nblocks):
    bounds = np.empty(nblocks + 1, dtype=np.int64)
    for b in range(nblocks + 1):
        bounds[b] = (n * b) // nblocks
    return bounds


@njit(cache=True, nogil=True)
def max_image_contacts(pos, radii, H, Hinv, ortho, dim, half_height, top1):
    """The most periodic images through which one pair of bubbles overlaps at once.

    While it is at most 1 every contact is the minimum image (any overlapping
    image is, and the nearest one overlaps first), so minimum-image kernels are
    exact; the paper ends a run when it reaches 2 ("two bubbles ... form
    multiple contacts with each other"). Only pairs with a_i + a_j >=
    ``half_height`` (half the smallest box height) can reach 2, so the scan
    touches just the few largest bubbles; ``top1`` is the largest radius. A
    bubble overlapping its own image counts as 2 as well.
    """
    n = pos.shape[0]
    best = 0
    floor = half_height - top1
    nz = 1 if dim == 3 else 0
    for i in range(n):
        ai = radii[i]
        if ai < floor:
            continue
        for j in range(n):
            aj = radii[j]
            s = ai + aj
            if s < half_height or (j < i and aj >= floor):
                continue  # too small to touch twice, or a pair already counted
            if j == i:
                dx, dy, dz = 0.0, 0.0, 0.0
            else:
                dx, dy, dz = min_image(
                    pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho
                )
            count = 0
            for a in range(-1, 2):
                for b in range(-1, 2):
                    for c in range(-nz, nz + 1):
                        if j == i and a == 0 and b == 0 and c == 0:
                            continue
                        ex = dx + a * H[0, 0] + b * H[1, 0] + c * H[2, 0]
                        ey = dy + a * H[0, 1] + b * H[1, 1] + c * H[2, 1]
                        ez = dz + a * H[0, 2] + b * H[1, 2] + c * H[2, 2]
                        if ex * ex + ey * ey + ez * ez < s * s:
                            count += 1
            if j == i and count > 0:
                count = 2
            if count > best:
                best = count
    return best


@njit(cache=True, nogil=True, inline="always")
def _wrap_index(c, n):
    # |c| < 2n here; avoids integer division, which is slow in the innermost loops
    if c < 0:
        return c + n
    if c >= n:
        return c - n
    return c


@njit(cache=True, nogil=True, inline="always")
def _face_gap(o, u):
    """Distance, in cell lengths, from a point at u in its cell to the cell o cells away."""
    if o > 0:
        return o - u
    if o < 0:
        return u - o - 1.0
    return 0.0


@njit(cache=True, nogil=True, inline="always")
def _list_rows(
    i0, i1, m0, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start, members, spos, srad,
    clen, out, start, cap, counts,
):  # fmt: skip
    """Partners of rows i0 .. i1-1 (the search of :func:`build_half_list`) into out[start + m0 : start + cap].

    ``counts[i]`` receives each row's count. Returns (i1, entries written) when
    done, or (row, entries before it) when ``out`` may not hold that row, for
    the caller to grow it and go on from there.
    """
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    lo_k = np.empty(3, dtype=np.int64)
    cnt_k = np.empty(3, dtype=np.int64)
    ns_k = np.empty(3, dtype=np.int64)
    full_k = np.empty(3, dtype=np.bool_)
    hit = np.empty(RUN_CHUNK, dtype=np.int64)
    gy2 = np.zeros(ncell[1])  # a row's squared gaps to the rows and layers of cells it reaches
    gz2 = np.zeros(ncell[2])
    lx, ly, lz, ix, iy, iz = H[0, 0], H[1, 1], H[2, 2], Hinv[0, 0], Hinv[1, 1], Hinv[2, 2]
    m = m0
    for i in range(i0, i1):
        row_start = m
        ai = radii[i]
        if ai <= 0.0:
            counts[i] = 0
            continue  # a vanished bubble (a = 0) waiting to be dropped has no pairs
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        reach = 2.0 * ai + r_buffer
        reach2 = reach * reach
        for k in range(3):
            ns = int(math.ceil(reach / clen[k])) if k < dim else 0
            ns_k[k] = ns
            full_k[k] = 2 * ns + 1 >= ncell[k]
            if full_k[k]:
                lo_k[k] = 0
                cnt_k[k] = ncell[k]
            else:
                lo_k[k] = cidx[i, k] - ns
                cnt_k[k] = 2 * ns + 1
        # Prune columns of cells that lie entirely beyond the reach (the corners of the
        # square of columns); gaps are lower bounds of the distance to the cells.
        for oy in range(cnt_k[1]):
            gy2[oy] = 0.0 if full_k[1] else (_face_gap(oy - ns_k[1], ufrac[i, 1]) * clen[1]) ** 2
        if not full_k[2]:
            for oz in range(cnt_k[2]):
                gz2[oz] = (_face_gap(oz - ns_k[2], ufrac[i, 2]) * clen[2]) ** 2
        for ox in range(cnt_k[0]):
            gx = 0.0 if full_k[0] else _face_gap(ox - ns_k[0], ufrac[i, 0]) * clen[0]
            if gx * gx >= reach2:
                continue
            cx = _wrap_index(lo_k[0] + ox, nx)
            for oy in range(cnt_k[1]):
                gy = gy2[oy]  # (0 where full)
                gxy = gx * gx + gy if ortho else max(gx * gx, gy)
                if gxy >= reach2:
                    continue
                cy = _wrap_index(lo_k[1] + oy, ny)
                # The column's cells within the reach are consecutive in cell order, so their
                # members are one run of the sorted copies (two where z wraps), scanned in cell
                # order with no branch: a member not smaller than bubble i by (radius, index)
                # fails a test, and every member is written at the list's end, which advances
                # on a hit. One run per column instead of one loop per cell, each cut short by
                # an unpredictable break, is ~20% faster (N = 1e4-1e5); the tests of a run in
                # their own vectorised loop and the row's gaps to the cells computed once
                # (gy2, gz2) another ~22% (510 -> 400 ns per bubble). The same list.
                col = (cx * ny + cy) * nz
                oz0 = 0  # the column's cells within the reach: a run of oz (gaps fall, then rise)
                oz1 = cnt_k[2]
                if not full_k[2]:
                    while oz0 < oz1 and (gxy + gz2[oz0] if ortho else max(gxy, gz2[oz0])) >= reach2:
                        oz0 += 1
                    while oz1 > oz0 and (gxy + gz2[oz1 - 1] if ortho else max(gxy, gz2[oz1 - 1])) >= reach2:
                        oz1 -= 1
                z0 = lo_k[2] + oz0
                if z0 < 0:
                    z0 += nz
                z1 = z0 + (oz1 - oz0)
                for part in range(2):
                    if part == 0:
                        p0 = cell_start[col + z0]
                        p1 = cell_start[col + min(z1, nz)]
                    elif z1 > nz:
                        p0 = cell_start[col]
                        p1 = cell_start[col + z1 - nz]
                    else:
                        break
                    if m + (p1 - p0) > cap:
                        return i, row_start  # may not fit: the caller grows ``out`` and goes on from row i
                    for c0 in range(p0, p1, RUN_CHUNK):
                        c1 = min(c0 + RUN_CHUNK, p1)
                        # the tests first, in a loop with no branch and no store to the list, which
                        # LLVM vectorises (unsigned indices: no negative-index wraparound; the box
                        # in registers, min_image's arithmetic), then the writes
                        if ortho:
                            for q in range(c1 - c0):
                                p = np.uint64(c0 + q)
                                aj = srad[p]
                                dx = xi - spos[0, p]
                                dy = yi - spos[1, p]
                                dz = zi - spos[2, p]
                                dx -= lx * np.rint(dx * ix)
                                dy -= ly * np.rint(dy * iy)
                                dz -= lz * np.rint(dz * iz)
                                cut = ai + aj + r_buffer
                                smaller = (aj < ai) | ((aj == ai) & (members[p] < i))
                                hit[q] = (dx * dx + dy * dy + dz * dz < cut * cut) & smaller & (aj > 0.0)
                        else:
                            for q in range(c1 - c0):
                                p = np.uint64(c0 + q)
                                aj = srad[p]
                                dx, dy, dz = min_image(
                                    xi - spos[0, p], yi - spos[1, p], zi - spos[2, p], H, Hinv, ortho
                                )
                                cut = ai + aj + r_buffer
                                smaller = (aj < ai) | ((aj == ai) & (members[p] < i))
                                hit[q] = (dx * dx + dy * dy + dz * dz < cut * cut) & smaller & (aj > 0.0)
                        for q in range(c1 - c0):
                            out[np.uint64(start + m)] = members[np.uint64(c0 + q)]
                            m += hit[q]
        counts[i] = m - row_start
    return i1, m


@njit(cache=True, nogil=True, inline="always")
def _sort_rows(offsets, partners, i0, i1):
    """Rows i0 .. i1-1 of the list in ascending partner order (insertion sort: ~4 entries a row)."""
    for i in range(i0, i1):
        lo = offsets[i]
        for p in range(lo + 1, offsets[i + 1]):
            v = partners[p]
            q = p - 1
            while q >= lo and partners[q] > v:
                partners[q + 1] = partners[q]
                q -= 1
            partners[q + 1] = v


@njit(cache=True, nogil=True, parallel=True)
def _sort_rows_blocks(offsets, partners, nblocks):
    n = offsets.shape[0] - 1
    bounds = _block_bounds(n, nblocks)
    for b in prange(nblocks):
        _sort_rows(offsets, partners, bounds[b], bounds[b + 1])


@njit(cache=True, nogil=True)
def build_half_list(pos, radii, H, Hinv, ortho, dim, r_buffer, cell_size, partners, nblocks=0):
    """Build the non-redundant buffered list; returns (offsets, partners, n_pairs).

    ``partners`` is a work buffer, reused when large enough and replaced by a
    larger one (doubling) otherwise. The rows are searched in ``nblocks``
    blocks (0: :func:`n_blocks`), one thread each, and joined in order: the
    list is the same for any block or thread count.
    """
    n = pos.shape[0]
    heights = np.empty(3)
    ncell = np.ones(3, dtype=np.int64)
    for k in range(3):
        heights[k] = 1.0 / math.sqrt(Hinv[0, k] ** 2 + Hinv[1, k] ** 2 + Hinv[2, k] ** 2)
    for k in range(dim):
        ncell[k] = max(1, int(heights[k] / cell_size))
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    ntot = nx * ny * nz

    cidx = np.empty((n, 3), dtype=np.int64)
    ufrac = np.zeros((n, 3))  # position inside its cell, in cell units [0, 1)
    cell_of = np.empty(n, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            if k < dim:
                s = pos[i, 0] * Hinv[0, k] + pos[i, 1] * Hinv[1, k] + pos[i, 2] * Hinv[2, k]
                s -= math.floor(s)
                u = s * ncell[k]
                c = int(u)
                if c >= ncell[k]:
                    c = ncell[k] - 1
                elif c < 0:
                    c = 0
                cidx[i, k] = c
                ufrac[i, k] = min(max(u - c, 0.0), 1.0)
            else:
                cidx[i, k] = 0
        cell_of[i] = (cidx[i, 0] * ny + cidx[i, 1]) * nz + cidx[i, 2]

    # Counting sort by cell, then by radius within each cell (stable for ties).
    cell_start = np.zeros(ntot + 1, dtype=np.int64)
    for i in range(n):
        cell_start[cell_of[i] + 1] += 1
    for c in range(ntot):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell_of[i]
        members[fill[c]] = i
        fill[c] += 1
    for c in range(ntot):
        lo, hi = cell_start[c], cell_start[c + 1]
        for p in range(lo + 1, hi):  # insertion sort: cells hold a few bubbles
            m = members[p]
            am = radii[m]
            q = p - 1
            while q >= lo and (radii[members[q]] > am or (radii[members[q]] == am and members[q] > m)):
                members[q + 1] = members[q]
                q -= 1
            members[q + 1] = m

    # Candidates are scanned from copies in cell order: contiguous memory.
    spos = np.empty((3, n))
    srad = np.empty(n)
    for p in range(n):
        m = members[p]
        spos[0, p] = pos[m, 0]
        spos[1, p] = pos[m, 1]
        spos[2, p] = pos[m, 2]
        srad[p] = radii[m]

    clen = np.empty(3)
    for k in range(3):
        clen[k] = heights[k] / ncell[k] if k < dim else 0.0
    counts = np.empty(n, dtype=np.int64)
    if nblocks <= 0:
        nblocks = n_blocks(n)
    if nblocks == 1:
        m_pairs = 0
        i = 0
        while True:
            i, m_pairs = _list_rows(
                i, n, m_pairs, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start, members,
                spos, srad, clen, partners, 0, partners.shape[0], counts,
            )  # fmt: skip
            if i == n:
                break
            grown = np.empty(max(2 * partners.shape[0], 16), dtype=partners.dtype)
            grown[:m_pairs] = partners[:m_pairs]
            partners = grown
    else:
        partners, m_pairs = _list_blocks(
            nblocks, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start, members, spos, srad,
            clen, partners, counts,
        )  # fmt: skip
    offsets = np.empty(n + 1, dtype=np.int64)
    offsets[0] = 0
    for i in range(n):
        offsets[i + 1] = offsets[i] + counts[i]
    # Each row in ascending partner order: the list then depends on the pairs alone, not on the cells'
    # size or the search's order, and so do the kernels' sums (and their gathers go forward in memory).
    if nblocks == 1:
        _sort_rows(offsets, partners, 0, n)
    else:
        _sort_rows_blocks(offsets, partners, nblocks)
    return offsets, partners, m_pairs


@njit(cache=True, nogil=True, parallel=True)
def _list_blocks(
    nblocks, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start, members, spos, srad, clen,
    partners, counts,
):  # fmt: skip
    """The row search of :func:`build_half_list` in blocks, one thread each, joined in block order.

    Each block writes into its own slice of a work buffer sized from the last
    build (``partners``); a block that fills its slice is finished serially
    in a buffer of its own. Returns (partners, n_pairs).
    """
    n = pos.shape[0]
    bounds = _block_bounds(n, nblocks)
    cap = max(1024, (partners.shape[0] + partners.shape[0] // 4) // nblocks + 256)
    work = np.empty(nblocks * cap, dtype=partners.dtype)
    reached = np.zeros(nblocks, dtype=np.int64)
    written = np.zeros(nblocks, dtype=np.int64)
    for b in prange(nblocks):
        reached[b], written[b] = _list_rows(
            bounds[b], bounds[b + 1], 0, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start,
            members, spos, srad, clen, work, b * cap, cap, counts,
        )  # fmt: skip
    total = 0
    for b in range(nblocks):
        if reached[b] < bounds[b + 1]:
            total += 2 * written[b] + 2 * cap  # finished below with room to grow
        else:
            total += written[b]
    if partners.shape[0] < total:
        partners = np.empty(max(total, 2 * partners.shape[0]), dtype=partners.dtype)
    m = 0
    for b in range(nblocks):
        if m + written[b] > partners.shape[0]:  # an earlier block's serial finish took this block's room
            grown = np.empty(max(m + written[b], 2 * partners.shape[0]), dtype=partners.dtype)
            for q in range(m):
                grown[q] = partners[q]
            partners = grown
        for q in range(written[b]):
            partners[m + q] = work[b * cap + q]
        m += written[b]
        i = reached[b]
        while i < bounds[b + 1]:  # this block outgrew its slice: go on in partners itself
            i, m = _list_rows(
                i, bounds[b + 1], m, pos, radii, H, Hinv, ortho, dim, r_buffer, ncell, cidx, ufrac, cell_start,
                members, spos, srad, clen, partners, 0, partners.shape[0], counts,
            )  # fmt: skip
            if i < bounds[b + 1]:
                grown = np.empty(2 * partners.shape[0], dtype=partners.dtype)
                for q in range(m):
                    grown[q] = partners[q]
                partners = grown
    return partners, m


@njit(cache=True, nogil=True)
def _equal_values(a, b):
    for k in range(a.shape[0]):
        if a[k] != b[k]:
            return False
    return True


def same_array(a: np.ndarray, b: np.ndarray) -> bool:
    """Exact equality of two arrays (shape and values), cheap enough for every calculator call.

    ``np.array_equal`` costs a few microseconds of Python and a temporary per
    call, more than the pair loop's share of a small foam. Small arrays
    (cells, pbc) are compared as bytes, large numeric arrays by a numba loop;
    NaN is never equal to itself, as in ``np.array_equal``, except as identical
    bytes in a small array (a spurious "equal" there only skips a recheck of
    a state that was already refused).
    """
    if a.shape != b.shape or a.dtype != b.dtype:
        return a.shape == b.shape and bool(np.array_equal(a, b))
    if a.size <= 64 or a.dtype.kind not in "biuf":
        return a.tobytes() == b.tobytes()
    return bool(_equal_values(a.reshape(-1), b.reshape(-1)))  # no temporaries (tobytes copies both)


@njit(cache=True, nogil=True, inline="always")
def top_two(t1, t2, v):
    """The two largest of (t1 >= t2, v): the running top two of a loop."""
    if v > t1:
        return v, t1
    if v > t2:
        return t1, v
    return t1, t2


@njit(cache=True, nogil=True, inline="always")
def excursion_term(pos, ref_pos, radii, ref_rad, i):
    """Bubble i's term ``|r_i - r_i^ref| + (a_i - a_i^ref)`` of :func:`max_pair_excursion`."""
    dx = pos[i, 0] - ref_pos[i, 0]
    dy = pos[i, 1] - ref_pos[i, 1]
    dz = pos[i, 2] - ref_pos[i, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz) + (radii[i] - ref_rad[i])


@njit(cache=True, nogil=True, inline="always")
def excursion_rows(pos, radii, ref_pos, ref_rad, k0, k1):
    """(top1, top2, NaN seen) of the excursion terms of rows k0 .. k1-1."""
    top1 = -np.inf
    top2 = -np.inf
    nan = False
    for i in range(k0, k1):
        v = excursion_term(pos, ref_pos, radii, ref_rad, i)
        if v != v:
            nan = True
        else:
            top1, top2 = top_two(top1, top2, v)
    return top1, top2, nan


@njit(cache=True, nogil=True)
def merge_excursion_tops(per):
    """(the largest term, the excursion) from blocks' (top1, top2, NaN seen) rows, exact; (inf, inf) if NaN."""
    top1 = -np.inf
    top2 = -np.inf
    for b in range(per.shape[0]):
        if per[b, 2]:
            return np.inf, np.inf
        top1, top2 = top_two(top1, top2, per[b, 0])
        top1, top2 = top_two(top1, top2, per[b, 1])
    return top1, top1 + top2


@njit(cache=True, nogil=True)
def max_pair_excursion(pos, radii, ref_pos, ref_radii):
    """Sum of the two largest ``|r_i - r_i^ref| + (a_i - a_i^ref)`` (inf for a NaN state).

    The list built at ``ref`` stays exact while this is below ``r_buffer``.
    A NaN state forces a rebuild; callers check finiteness.
    """
    top1, top2, nan = excursion_rows(pos, radii, ref_pos, ref_radii, 0, pos.shape[0])
    return np.inf if nan else top1 + top2


# what moved_positions reports: [changed, not finite, z min, z max, excursion, exact, others changed, step bound]
_MOVED_FIELDS = 8
# relative slack of the excursion bound, far above its round-off: the bound never falls below the exact value
_BOUND_SLACK = 1e-9


@njit(cache=True, nogil=True, inline="always")
def rows_are_copy(order, dim):
    """Whether :func:`moved_positions` keeps the copy in the kernels' sorted rows (3D) rather than in ``snap``."""
    return order.shape[0] > 0 and dim == 3


@njit(cache=True, nogil=True, inline="always")
def _moved_rows(new, snap, work, order, dim, r_new, r_old, z_new, z_old, k0, k1, res):
    """The copy and checks of :func:`moved_positions` over rows k0 .. k1-1, into ``res``.

    Plain loops rather than one: each vectorises or streams on its own, and
    together they cost less than one fused loop (measured: ~3 against 5.4 ns
    per bubble at N = 1e4; chunks of rows kept in L1 across the loops cost
    more still, 7.5 ns). The positions go as one flat run of 3N values, whose
    checks are maxima of integer magnitudes (:func:`_magnitude`): LLVM
    vectorises that loop, and not one over rows of three (0.6 against 2.6 ns
    per bubble at N = 1e3-1e4); sorted 3D rows (:func:`rows_are_copy`) go
    by the gather instead, whose random reads bound it. res[4] gets
    3 max_c (step_c)^2, a bound on the largest squared step.
    """
    others = _others_changed(r_new, r_old, z_new, z_old, k0, k1, 0)
    step = 0  # the largest |x - x_snap|, and the largest |x|, as magnitudes
    size = 0
    z_lo = np.inf
    z_hi = -np.inf
    if rows_are_copy(order, dim):
        # sorted 3D rows: ``work`` is the copy, compared and refilled in row order (the caller refills ``snap``
        # from it when that is read): one random gather instead of a pass over the user's rows and a gather
        # GATHER_ROWS rows at a time: the gather alone into a buffer in L1, then the checks and the copy as
        # one flat run, which vectorises (a gather loop that also made the checks: 5.3 against 2.9 ns per
        # row at N = 1e4-1e5, measured)
        last = order.shape[0] - 1
        buf = np.empty(3 * GATHER_ROWS)
        flat_work = work.reshape(-1)
        for c0 in range(k0, k1, GATHER_ROWS):
            c1 = min(k1, c0 + GATHER_ROWS)
            for k in range(c0, c1):
                prefetch_row(new, order[min(k + PERMUTE_AHEAD, last)])
                u = order[k]
                b = 3 * (k - c0)
                buf[b] = new[u, 0]
                buf[b + 1] = new[u, 1]
                buf[b + 2] = new[u, 2]
            rows = flat_work[3 * c0 : 3 * c1]
            for q in range(3 * (c1 - c0)):
                w = np.uint64(q)
                x = buf[w]
                step = max(step, _magnitude(x - rows[w]))
                size = max(size, _magnitude(x))
                rows[w] = x
    else:
        step, size = _copy_flat(new, snap, k0, k1, step, size)
    if work.shape[0] > 0 and not rows_are_copy(order, dim):  # 2D: the kernels' rows have z = 0
        permuted = order.shape[0] > 0
        last = order.shape[0] - 1
        for k in range(k0, k1):
            if permuted:
                prefetch_row(new, order[min(k + PERMUTE_AHEAD, last)])
            u = order[k] if permuted else k
            z = new[u, 2]
            z_lo = min(z_lo, z)
            z_hi = max(z_hi, z)
            work[k, 0] = new[u, 0]
            work[k, 1] = new[u, 1]
            work[k, 2] = 0.0 if dim == 2 else z
    store_moved(res, step, size, z_lo, z_hi, others)


@njit(cache=True, nogil=True, inline="always")
def _others_changed(r_new, r_old, z_new, z_old, k0, k1, others):
    """``others`` or whether radii or numbers differ over rows k0 .. k1-1 (a change sends a call down ASE's full path)."""
    for q in range(k0, k1):
        k = np.uint64(q)
        others |= (r_new[k] != r_old[k]) | (z_new[k] != z_old[k])
    return others


@njit(cache=True, nogil=True, inline="always")
def _copy_flat(new, snap, k0, k1, step, size):
    """Rows k0 .. k1-1 of ``new`` into ``snap`` as one flat run, with the running maxima ``step`` of
    |x - x_snap| and ``size`` of |x| as magnitudes (:func:`_magnitude`).

    The indices are unsigned: with signed ones, and k0 not a constant, the
    wraparound of negative indices made LLVM vectorise the loop by gathers.
    """
    flat_new = new.reshape(-1)
    flat_snap = snap.reshape(-1)
    for q in range(3 * k0, 3 * k1):
        k = np.uint64(q)
        x = flat_new[k]
        step = max(step, _magnitude(x - flat_snap[k]))
        size = max(size, _magnitude(x))
        flat_snap[k] = x
    return step, size


@njit(cache=True, nogil=True)
def moved_segment(new, snap, r_new, r_old, z_new, z_old, k0, k1, acc):
    """The positions pass of :func:`moved_positions` (3D, user's order) over rows k0 .. k1-1, for a force
    loop that reads ``new`` and makes the pass as it goes (:func:`ase_foam.kernels.moved_energy_forces`).

    ``acc = [step, size, others]`` (int64) carries the running maxima of
    :func:`_copy_flat` and the radii or numbers check. Not inlined: compiled
    on its own its loops vectorise (checked in the assembly); inlined into the
    force loop, with signed indices then, they did not, and the pass cost ~5
    ns per bubble there against ~1 ns on its own (measured at N = 1e4).
    """
    acc[0], acc[1] = _copy_flat(new, snap, k0, k1, acc[0], acc[1])
    acc[2] = _others_changed(r_new, r_old, z_new, z_old, k0, k1, acc[2])


@njit(cache=True, nogil=True, inline="always")
def store_moved(res, step, size, z_lo, z_hi, others):
    """The pass's maxima and checks into ``res`` (see _MOVED_FIELDS): res[4] gets 3 max_c (step_c)^2."""
    res[0] = step != 0  # x - x_snap is +-0 only where x == x_snap; NaN or inf on either side is not
    res[1] = size >= _INF_MAGNITUDE  # an inf or a NaN
    res[2] = z_lo
    res[3] = z_hi
    step_c = _bits_float(step)
    res[4] = 3.0 * step_c * step_c
    res[5] = 0.0
    res[6] = others
    res[7] = np.inf


@njit(cache=True, nogil=True, inline="always")
def any_moved(new, snap):
    """Whether some value of ``new`` differs from ``snap``'s (as :func:`moved_positions` tells), stopping at the first."""
    flat_new = new.reshape(-1)
    flat_snap = snap.reshape(-1)
    for q in range(flat_new.shape[0]):
        k = np.uint64(q)
        if _magnitude(flat_new[k] - flat_snap[k]) != 0:
            return True
    return False


@njit(cache=True, nogil=True, parallel=True)
def _moved_blocks(new, snap, work, order, dim, r_new, r_old, z_new, z_old, nblocks, res):
    bounds = _block_bounds(snap.shape[0], nblocks)
    per = np.empty((nblocks, _MOVED_FIELDS))
    for b in prange(nblocks):
        _moved_rows(new, snap, work, order, dim, r_new, r_old, z_new, z_old, bounds[b], bounds[b + 1], per[b])
    res[:] = per[0]
    for b in range(1, nblocks):  # every field merges exactly (or, min, max)
        for f in (0, 1, 3, 6):
            res[f] = max(res[f], per[b, f])
        res[2] = min(res[2], per[b, 2])
        step2 = per[b, 4]  # NaN (a NaN position) stays NaN, as in the maxima of one block
        res[4] = step2 if step2 > res[4] or step2 != step2 else res[4]


@njit(cache=True, nogil=True, parallel=True)
def _excursion_blocks(rows, radii, ref_pos, ref_rad, nblocks):
    bounds = _block_bounds(rows.shape[0], nblocks)
    per = np.empty((nblocks, 3))
    for b in prange(nblocks):
        per[b, 0], per[b, 1], per[b, 2] = excursion_rows(rows, radii, ref_pos, ref_rad, bounds[b], bounds[b + 1])
    return merge_excursion_tops(per)


@njit(cache=True, nogil=True)
def excursion_tops(pos, radii, ref_pos, ref_rad):
    """(the largest excursion term, :func:`max_pair_excursion`), exact, in the blocks of :func:`n_blocks`."""
    nblocks = n_blocks(pos.shape[0])
    if nblocks > 1:
        return _excursion_blocks(pos, radii, ref_pos, ref_rad, nblocks)
    top1, top2, nan = excursion_rows(pos, radii, ref_pos, ref_rad, 0, pos.shape[0])
    return (np.inf, np.inf) if nan else (top1, top1 + top2)


@njit(cache=True, nogil=True)
def moved_positions(
    new, snap, work, order, radii, ref_pos, ref_rad, dim, r_new, r_old, z_new, z_old, excursion, r_buffer, res
):
    """One pass for a calculator call in which the positions may have moved.

    Copies the user's positions ``new`` into the calculator's copy ``snap``
    (both in the user's order) and into ``work``, the kernels' input in their
    row order ``order`` (``work`` empty: the kernels read ``snap``; ``order``
    empty: the identity), with z = 0 in 2D. In 3D with an ``order``, ``work``
    is the copy: the pass compares with it and refills it alone, and the
    caller refills ``snap`` from it (:func:`put_rows`) when ``snap`` is read
    (:func:`rows_are_copy`). On the way it finds whether
    anything moved, whether a position is not finite, the z range, and
    whether the user's radii ``r_new`` or numbers ``z_new`` differ from the
    copy's (see _MOVED_FIELDS for ``res``).

    The Verlet-list excursion of :func:`max_pair_excursion` (``ref_pos``,
    ``ref_rad``, ``radii`` in row order) is computed only when it may exceed
    ``r_buffer``: every bubble's term grows by at most its step, so
    ``excursion`` (the value, or a bound, at ``snap``) plus twice a bound on
    the largest step (sqrt(3) times its largest component) bounds it. Where the bound stays below ``r_buffer`` it is returned
    (res[5] = 0) and the list is valid; otherwise the exact value (res[5] =
    1). Rebuild decisions are therefore those of the exact test. From N = 2 *
    BLOCK_ROWS on the rows go in blocks over the threads numba is given; every
    result merges exactly, the same for any thread count.
    """
    n = snap.shape[0]
    nblocks = n_blocks(n)
    if nblocks > 1:
        _moved_blocks(new, snap, work, order, dim, r_new, r_old, z_new, z_old, nblocks, res)
    else:
        _moved_rows(new, snap, work, order, dim, r_new, r_old, z_new, z_old, 0, n, res)
    excursion_decision(res, excursion, r_buffer, work if work.shape[0] > 0 else snap, radii, ref_pos, ref_rad)


@njit(cache=True, nogil=True, inline="always")
def bound_clears(bound, r_buffer):
    """Whether a bound on the list's excursion stays below ``r_buffer`` by more than its round-off (False for NaN)."""
    return bound + _BOUND_SLACK * (abs(bound) + r_buffer) <= r_buffer


@njit(cache=True, nogil=True, inline="always")
def excursion_after_moves(excursion, max_step2, r_buffer, pos, radii, ref_pos, ref_rad):
    """The list's excursion after every bubble moved by at most sqrt(``max_step2``), radii unchanged.

    Each term grows by at most its step, so the sum of the two largest by at
    most twice the largest: ``excursion`` (the value or a bound before the
    moves) plus that is returned where it clears ``r_buffer``, else the exact
    excursion at ``pos`` (inf for a NaN state; a NaN step gives it too). The
    rebuilds are therefore those of the exact test, without its pass (a
    square root and the reference rows per bubble) in most steps.
    """
    bound = excursion + 2.0 * math.sqrt(max_step2)
    if bound_clears(bound, r_buffer):
        return bound
    return excursion_tops(pos, radii, ref_pos, ref_rad)[1]


@njit(cache=True, nogil=True, inline="always")
def excursion_decision(res, excursion, r_buffer, rows, radii, ref_pos, ref_rad):
    """After the pass: res[7] = twice the bound on the largest step, and res[4] the excursion's bound
    (res[5] = 0) where it stays below ``r_buffer``, else the exact excursion of ``rows`` (res[5] = 1)."""
    if res[1] or res[6]:
        return  # the caller takes the general path, which names the problem
    res[7] = 2.0 * math.sqrt(res[4])
    bound = excursion + res[7]
    if bound_clears(bound, r_buffer):
        res[4] = bound
        return
    res[4] = excursion_tops(rows, radii, ref_pos, ref_rad)[1]
    res[5] = 1.0


@njit(cache=True, nogil=True)
def rebuild(pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, partners):
    """Fresh build at the current state; updates ``ref_pos``, ``ref_rad``, ``r_buffer[0]`` in place.

    ``r_buffer = skin * <a>`` and, for ``cell_size <= 0``, ``l_c = 5 <a>``, both
    from the current mean radius. Returns (offsets, partners, n_pairs).
    """
    # <a> of the live bubbles: vanished ones (a = 0) may wait in the arrays to be dropped
    total = 0.0
    live = 0
    for i in range(pos.shape[0]):
        if radii[i] > 0.0:
            total += radii[i]
            live += 1
    mean_a = total / live if live > 0 else 1.0
    r_buffer[0] = skin * mean_a
    l_c = cell_size if cell_size > 0.0 else CELL_MEAN_RADII * mean_a
    offsets, partners, m = build_half_list(pos, radii, H, Hinv, ortho, dim, r_buffer[0], l_c, partners)
    ref_pos[:, :] = pos
    ref_rad[:] = radii
    return offsets, partners, m


@njit(cache=True, nogil=True)
def refresh(pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, offsets, partners):
    """Rebuild if the Verlet buffer is exhausted; returns (offsets, partners, rebuilt)."""
    if max_pair_excursion(pos, radii, ref_pos, ref_rad) > r_buffer[0]:
        offsets, partners, _ = rebuild(
            pos, radii, H, Hinv, ortho, dim, skin, cell_size, ref_pos, ref_rad, r_buffer, partners
        )
        return offsets, partners, True
    return offsets, partners, False


@njit(cache=True, nogil=True)
def take_rows(src, order, out):
    """out[k] = src[order[k]] for an (N, c) ``src`` (a foam into an internal order)."""
    last = order.shape[0] - 1
    if src.shape[1] == 3:  # positions, forces: a row's three copies written out (a loop over c: 2-2.5x slower)
        for k in range(order.shape[0]):
            prefetch_row(src, order[min(k + PERMUTE_AHEAD, last)])
            i = order[k]
            out[k, 0] = src[i, 0]
            out[k, 1] = src[i, 1]
            out[k, 2] = src[i, 2]
        return
    for k in range(order.shape[0]):
        prefetch_row(src, order[min(k + PERMUTE_AHEAD, last)])
        i = order[k]
        for c in range(src.shape[1]):
            out[k, c] = src[i, c]


@njit(cache=True, nogil=True)
def put_rows(src, order, out):
    """out[order[k]] = src[k] for an (N, c) ``src`` (per-bubble results back into the user's order)."""
    last = order.shape[0] - 1
    if src.shape[1] == 3:  # as in take_rows
        for k in range(order.shape[0]):
            prefetch_row(out, order[min(k + PERMUTE_AHEAD, last)])
            i = order[k]
            out[i, 0] = src[k, 0]
            out[i, 1] = src[k, 1]
            out[i, 2] = src[k, 2]
        return
    for k in range(order.shape[0]):
        prefetch_row(out, order[min(k + PERMUTE_AHEAD, last)])
        i = order[k]
        for c in range(src.shape[1]):
            out[i, c] = src[k, c]


@njit(cache=True, nogil=True)
def compact_stages(flat, stages, n, live, width):
    """Keep the rows ``live`` (ascending) of (stages, n, width) slopes held in ``flat``, in place.

    Afterwards ``flat[:stages * m * width]`` holds the (stages, m, width)
    array of the kept rows, m = len(live). Every row moves to an index no
    later than its own and the copy goes forward, so it never overwrites a
    row still to move. The kept rows go as runs of consecutive rows, each one
    flat copy; the rows before the first removal, in the first stage, do not
    move at all (about half of them, for the one stage of Euler).
    """
    m = live.shape[0]
    for s in range(stages):
        k = 0
        while k < m:
            k1 = k + 1
            while k1 < m and live[k1] == live[k1 - 1] + 1:
                k1 += 1
            src = (s * n + live[k]) * width
            dst = (s * m + k) * width
            if src != dst:
                for e in range((k1 - k) * width):
                    flat[dst + e] = flat[src + e]
            k = k1


@njit(cache=True, nogil=True)
def drop_bubbles(offsets, partners, keep):
    """The list without the bubbles where ``keep`` is False, renumbered; returns (offsets, partners, n_pairs).

    Every remaining entry keeps its place, so the list stays what a build at
    the reference state gave for the remaining bubbles: valid under the same
    buffer criterion, at O(list) cost instead of a rebuild's cell binning.
    In place: each row and entry moves to an index no later than its own, so
    the returned arrays are ``offsets[:m + 1]`` and ``partners`` itself (new
    arrays of the list's size cost page faults, ~10 ms at N = 1e6).
    """
    n = keep.shape[0]
    new_index = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if keep[i]:
            new_index[i] = m
            m += 1
        else:
            new_index[i] = -1
    q = 0
    row = 0
    lo = offsets[0]
    for i in range(n):
        hi = offsets[i + 1]  # read before row (<= i) is written
        if keep[i]:
            offsets[row] = q
            for p in range(lo, hi):
                j = new_index[partners[p]]
                if j >= 0:
                    partners[q] = j  # q <= p: an entry still to read is never overwritten
                    q += 1
            row += 1
        lo = hi
    offsets[m] = q
    return offsets[: m + 1], partners, q


def kept_rows(a: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The rows ``live`` (ascending) of ``a``, moved to its front in place; returns the view of them.

    ``a[live]`` for an array the caller owns, without a new array: at N = 1e6
    each new array of a removal's compaction cost its page faults (~5 ms per
    24 MB). Falls back to ``a[live]`` where ``a`` is not C-contiguous.
    """
    n = a.shape[0]
    if n == 0 or not a.flags.c_contiguous:
        return np.ascontiguousarray(a[live])
    compact_stages(a.reshape(-1), 1, n, live, a.size // n)
    return a[: len(live)]


class VerletList:
    """Buffered polydisperse half neighbour list, rebuilt only when needed.

    Parameters
    ----------
    skin : float
        Verlet buffer ``r_buffer`` as a fraction of the mean radius at each
        build (dimensionless, default 0.3). Larger skins mean fewer rebuilds but
        more list entries per force call: 0.3 suits FIRE from random starts
        (large moves), 0.1 the slow ripening dynamics, where most rebuilds come
        from bubble removals anyway (docs/benchmarks.md).
    cell_size : float or None
        Cell side ``l_c`` in length units. None uses :data:`CELL_MEAN_RADII`
        (5) mean radii: the paper suggests about one mean radius, but with the
        per-bubble search range a build's cost is each column of cells it
        visits more than each candidate it tests, and the Weibull foam builds
        ~4x faster with 3 <a> than with 1 <a>, 10-20% faster again with 5 <a>
        than with 3 (docs/benchmarks.md). Results do not depend on it, bit for
        bit: each row of the list is in ascending partner order.
    """

    def __init__(self, skin: float = 0.3, cell_size: float | None = None):
        if not (skin > 0 and math.isfinite(skin)):
            raise ValueError(f"skin={skin!r}: the Verlet buffer fraction must be finite and > 0")
        if cell_size is not None and not (cell_size > 0 and math.isfinite(cell_size)):
            raise ValueError(f"cell_size={cell_size!r}: must be None or a finite length > 0")
        self.skin = float(skin)
        self.cell_size = cell_size
        self._r_buffer = np.zeros(1)
        self.offsets = np.zeros(1, dtype=np.int64)
        self.partners = np.empty(0, dtype=np.int32)
        self.n_pairs = 0
        self.n_builds = 0
        self.ref_positions: np.ndarray | None = None
        self.ref_radii: np.ndarray | None = None
        self.ref_H: np.ndarray | None = None

    def build(self, positions: np.ndarray, radii: np.ndarray, box: Box) -> None:
        n = len(radii)
        if self.ref_positions is None or self.ref_positions.shape != (n, 3):
            self.ref_positions = np.empty((n, 3))
            self.ref_radii = np.empty(n)
        self.offsets, self.partners, self.n_pairs = rebuild(
            positions,
            radii,
            box.H,
            box.Hinv,
            box.ortho,
            box.dim,
            self.skin,
            self.cell_size_arg,
            self.ref_positions,
            self.ref_radii,
            self._r_buffer,
            self.partners,
        )
        self.ref_H = box.H.copy()
        self.n_builds += 1

    @property
    def cell_size_arg(self) -> float:
        """``cell_size`` as the numba loops take it (<= 0 means :data:`CELL_MEAN_RADII` <a>)."""
        return -1.0 if self.cell_size is None else float(self.cell_size)

    @property
    def r_buffer(self) -> float:
        return float(self._r_buffer[0])

    def needs_rebuild(self, positions: np.ndarray, radii: np.ndarray, box: Box) -> bool:
        if self.ref_positions is None or self.ref_positions.shape != positions.shape:
            return True
        if not same_array(self.ref_H, box.H):
            return True
        return max_pair_excursion(positions, radii, self.ref_positions, self.ref_radii) > self._r_buffer[0]

    def drop(self, keep: np.ndarray, live: np.ndarray | None = None) -> None:
        """Remove the bubbles where ``keep`` is False (vanished ones), without a rebuild.

        ``live``: ``np.flatnonzero(keep)``, where the caller has it already.
        """
        keep = np.ascontiguousarray(keep, dtype=np.bool_)
        self.offsets, self.partners, self.n_pairs = drop_bubbles(self.offsets, self.partners, keep)
        live = np.flatnonzero(keep) if live is None else live
        self.ref_positions = kept_rows(self.ref_positions, live)
        self.ref_radii = kept_rows(self.ref_radii, live)

    def update(self, positions: np.ndarray, radii: np.ndarray, box: Box) -> bool:
        """Make the list valid for this state; True if it was rebuilt."""
        if self.needs_rebuild(positions, radii, box):
            self.build(positions, radii, box)
            return True
        return False

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """All listed pairs (i, j), buffer pairs included."""
        n = len(self.offsets) - 1
        i = np.repeat(np.arange(n), np.diff(self.offsets))
        return i, self.partners[: self.n_pairs].astype(np.int64)
