"""Numba pair loops of the harmonic bubble model (Methods, eq. soft-sphere potential).

For a pair with centre distance ``r < s = a_i + a_j``::

    V(r)   = (eps / 2) (1 - r / s)^2
    F_ij   = (eps / s) (1 - r / s) r_ij / r        (force on i from j, r_ij = r_i - r_j)
    w_ij   = r_ij (x) F_ij                          (pair virial, symmetric)

Every loop runs over the non-redundant list of :mod:`ase_foam.neighbors`; the
list may hold pairs that are not in contact (the Verlet buffer), which each
loop skips. Results are bit-reproducible: the force loops split the rows into
blocks by N alone (:func:`n_blocks`), so the order of summation never depends
on the thread count; the other loops are serial.

Coincident centres (``r = 0`` inside contact) have no force direction. The
loops skip such a pair and record it in ``status = [i, j]`` so the Python
caller can raise a clear error instead of writing NaN.

Voigt order everywhere is ASE's: xx, yy, zz, yz, xz, xy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .neighbors import (  # noqa: F401
    BLOCK_ROWS,
    MAX_BLOCKS,
    _block_bounds,
    any_moved,
    excursion_decision,
    min_image,
    moved_positions,
    moved_segment,
    n_blocks,
    prefetch_row,
    store_moved,
)


@njit(cache=True, nogil=True, inline="always")
def _contact(r2, s, eps):
    """Pair energy e and force factor g (F_ij = g r_ij) of a contact at r^2 < s^2.

    The overlap is formed as (s - r)/s, exact to a few ulps even for the tiny
    overlaps of a packing near jamming, and with a single division.
    """
    r = math.sqrt(r2)
    inv_sr = 1.0 / (s * r)
    ov = (s - r) * (r * inv_sr)
    return 0.5 * eps * ov * ov, eps * ov * inv_sr


# From about this many bubbles on the gathers of the partners' rows wait on memory (the
# state is far larger than L2), and the gather loop asks for the rows of the entry
# PREFETCH ahead: the kernels at N = 1e6 cost 10-13% less (flux 88 -> 76, forces 68 ->
# 61 ns per bubble); at N = 1e5, whose Z-ordered partners are mostly in cache still, a
# prefetch gains nothing and costs 1-2%.
PREFETCH_MIN = 200_000
PREFETCH = 64


# From this many bubbles on the force loop takes its owners from _chunk_owners and adds
# each entry to its owner in list order (see _energy_forces_rows); the flux loop always does
MARKS_MIN = 10_000


# The force loop that makes the calculator's positions pass as it goes (moved_energy_forces) makes it
# over PASS_ROWS rows at a time: 512-8192 cost the same at N = 1e5 (measured)
PASS_ROWS = 2048


# Pairs are processed in chunks of CHUNK list entries, across row boundaries: rows of
# the half list hold ~4 pairs in 3D, too few to fill a vector register, a chunk fills many.
CHUNK = 64


@njit(cache=True, nogil=True)
def _prefetch_chunk(pos, radii, inv_radii, partners, p0, m, flux):
    """Ask the cache for the rows of the partners :data:`PREFETCH` entries ahead of entries p0 .. p0+m-1."""
    last = partners.shape[0] - 1
    for q in range(m):
        k = partners[min(p0 + q + PREFETCH, last)]
        prefetch_row(pos, k)
        prefetch_row(radii, k)
        if flux:
            prefetch_row(inv_radii, k)


@njit(cache=True, nogil=True, inline="always")
def _chunk_owners(offsets, p0, m, i, bi, mark):
    """Owners of list entries p0 .. p0+m-1 into ``bi``; ``i``: a row at or before the first one's owner.

    A loop over entries that steps the owner when a row ends mispredicts once
    per row (~4 list entries in 3D). Here the rows that end inside the chunk
    are marked at their end (one loop over rows, which mispredicts once per
    chunk), and the owners are a running sum of the marks (no branch). With
    each entry then added to its owner in list order (no branch either), the
    force loop costs 10-15% less from N = 1e4 on and the flux loop 5-14%
    (measured at N = 1e4-1e6). Empty rows add to the same mark and are stepped
    over. Returns the owner of the last entry.
    """
    while offsets[i + 1] <= p0:
        i += 1
    for q in range(m + 1):
        mark[q] = 0
    end = p0 + m
    k = i
    e = offsets[k + 1]
    while e < end:
        mark[e - p0] += 1
        k += 1
        e = offsets[k + 1]
    for q in range(m):
        i += mark[q]
        bi[q] = i
    return i


@njit(cache=True, nogil=True, inline="always")
def _gather_chunk(
    pos, radii, offsets, partners, p0, m, i, bi, bx, by, bz, bs, H, Hinv, ortho, inv_radii, ba, bj, bq, flux, marks,
    prefetch, mark,
):  # fmt: skip
    """Owners, separations r_i - r_j and a_i + a_j of list entries p0 .. p0+m-1.

    In a skewed box the separations are minimum images already; in an
    orthorhombic one they are raw, and the arithmetic pass takes the image
    with :func:`_box_image`, where it vectorises. With ``flux`` also a_i, a_j
    and 1/a_i - 1/a_j into (ba, bj, bq), in the same loop: a second gather
    loop costs the flux kernel ~8 ns per bubble (measured at N = 1e4). Returns
    the owner of the last entry (rows are in order: the owner only ever
    advances, and the next chunk starts its search there). The owners come
    from :func:`_chunk_owners` with ``marks`` (room ``mark``), else from a
    loop that steps them as rows end. With ``prefetch`` (from
    :data:`PREFETCH_MIN` bubbles on) it asks the cache for the rows of the
    entry :data:`PREFETCH` ahead (a hint: the results are the same). The
    flags are constants at each call site, so that each inlined copy keeps
    only its own code: a prefetch call present in the loop, even never
    taken, cost the serial force loop ~12% at N = 1e4 (measured).
    """
    if prefetch:
        _prefetch_chunk(pos, radii, inv_radii, partners, p0, m, flux)
    last = _chunk_owners(offsets, p0, m, i, bi, mark) if marks else i
    end = offsets[i + 1]
    for q in range(m):
        if marks:
            i = bi[q]
        else:  # step the owner as rows end
            while end <= p0 + q:
                i += 1
                end = offsets[i + 1]
            bi[q] = i
        j = partners[p0 + q]
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        dz = pos[i, 2] - pos[j, 2]
        if not ortho:
            dx, dy, dz = min_image(dx, dy, dz, H, Hinv, ortho)
        bx[q] = dx
        by[q] = dy
        bz[q] = dz
        ai = radii[i]
        aj = radii[j]
        bs[q] = ai + aj
        if flux:
            ba[q] = ai
            bj[q] = aj
            bq[q] = inv_radii[i] - inv_radii[j]
    return last if marks else i


@njit(cache=True, nogil=True, inline="always")
def _box_image(dx, dy, dz, box):
    """The minimum image in an orthorhombic box ``box = (lx, ly, lz, 1/lx, 1/ly, 1/lz)``, written out so
    that a loop over a chunk vectorises (the box as scalars: loads from H inside the loop block it)."""
    lx, ly, lz, ix, iy, iz = box
    return dx - lx * np.rint(dx * ix), dy - ly * np.rint(dy * iy), dz - lz * np.rint(dz * iz)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _energy_forces_rows(
    pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, r0, r1, sj, sf, marks, prefetch, moved=None
):
    """:func:`energy_forces` over rows r0 .. r1-1: forces on bubbles outside them go to (sj, sf).

    With ``marks`` the owners come from :func:`_chunk_owners` and each entry
    adds its force to its owner, then to its partner, in list order (no branch
    per row); without, the owner's force is summed in registers and added when
    its row ends, as the row-by-row loop does. The first costs 15-20% less
    from N = 1e4 on, the second 15-20% less at N = 1e3, where the force loop's
    arithmetic is too short to hide the marks' running sum (measured;
    :data:`MARKS_MIN`). Call it with ``marks`` a constant: each inlined copy
    then has the other scheme's branches folded away (a run-time flag costs
    ~20% at N = 1e3). Both are bit-identical to their row loop (tested).

    With ``moved = (snap, r_new, r_old, z_new, z_old, acc)`` the loop also
    makes the calculator's positions pass over its rows
    (:func:`ase_foam.neighbors.moved_segment`, ``pos`` being the user's
    positions), :data:`PASS_ROWS` rows at a time once their pairs are done,
    while those rows are still in cache. The sums are the loop's alone.

    Returns (energy, coincident pairs, end of the spill, which starts at offsets[r0]).
    """
    box = (H[0, 0], H[1, 1], H[2, 2], Hinv[0, 0], Hinv[1, 1], Hinv[2, 2])
    bi = np.empty(CHUNK, dtype=np.int64)
    mark = np.empty(CHUNK + 1, dtype=np.int64)
    bx = np.empty(CHUNK)
    by = np.empty(CHUNK)
    bz = np.empty(CHUNK)
    bs = np.empty(CHUNK)
    for i in range(r0, r1):
        forces[i, 0] = 0.0
        forces[i, 1] = 0.0
        forces[i, 2] = 0.0
    energy = 0.0
    coincident = 0
    p_lo = offsets[r0]
    p_hi = offsets[r1]
    spill = p_lo
    i = r0
    owner = r0
    fxi = 0.0
    fyi = 0.0
    fzi = 0.0
    passed = r0  # rows before it have had the pass
    for p0 in range(p_lo, p_hi, CHUNK):
        m = min(CHUNK, p_hi - p0)
        i = _gather_chunk(
            pos, radii, offsets, partners, p0, m, i, bi, bx, by, bz, bs, H, Hinv, ortho, radii, bs, bs, bs, False,
            marks, prefetch, mark,
        )  # fmt: skip
        if moved is not None and i - passed >= PASS_ROWS:  # rows before i have all their pairs done
            snap, r_new, r_old, z_new, z_old, acc = moved
            moved_segment(pos, snap, r_new, r_old, z_new, z_old, passed, i, acc)
            passed = i
        for q in range(m):
            dx = bx[q]
            dy = by[q]
            dz = bz[q]
            if ortho:
                dx, dy, dz = _box_image(dx, dy, dz, box)
            r2 = dx * dx + dy * dy + dz * dz
            s = bs[q]
            r = np.sqrt(r2)
            inv_sr = 1.0 / (s * r)
            touch = (r2 < s * s) & (r2 > 0.0)
            coincident += r2 == 0.0
            ov = (s - r) * (r * inv_sr) if touch else 0.0
            bs[q] = ov * ov  # the pair energy / (eps / 2)
            g = eps * ov * inv_sr if touch else 0.0
            bx[q] = g * dx  # the pair force F_ij
            by[q] = g * dy
            bz[q] = g * dz
        for q in range(m):
            a = bi[q]
            j = partners[p0 + q]
            energy += 0.5 * eps * bs[q]
            fx = bx[q]
            fy = by[q]
            fz = bz[q]
            if marks:
                forces[a, 0] += fx
                forces[a, 1] += fy
                forces[a, 2] += fz
            else:
                if a != owner:  # a row ends: its sum goes in where the row-by-row loop puts it
                    forces[owner, 0] += fxi
                    forces[owner, 1] += fyi
                    forces[owner, 2] += fzi
                    owner = a
                    fxi = 0.0
                    fyi = 0.0
                    fzi = 0.0
                fxi += fx
                fyi += fy
                fzi += fz
            if r0 <= j < r1:
                forces[j, 0] -= fx
                forces[j, 1] -= fy
                forces[j, 2] -= fz
            else:
                sj[spill] = j
                sf[spill, 0] = fx
                sf[spill, 1] = fy
                sf[spill, 2] = fz
                spill += 1
    if moved is not None:
        snap, r_new, r_old, z_new, z_old, acc = moved
        moved_segment(pos, snap, r_new, r_old, z_new, z_old, passed, r1, acc)
    if r1 > r0 and not marks:
        forces[owner, 0] += fxi
        forces[owner, 1] += fyi
        forces[owner, 2] += fzi
    return energy, coincident, spill


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def energy_forces_blocks(
    pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, status, nblocks, spill=None, moved=None
):
    """:func:`energy_forces` with the rows in ``nblocks`` blocks, one thread each (any thread count).

    ``moved = (snap, r_new, r_old, z_new, z_old, acc)``, ``acc`` (nblocks, 3):
    each block also makes the calculator's positions pass over its rows
    (:func:`_energy_forces_rows`), into its row of ``acc``.
    """
    n = pos.shape[0]
    bounds = _block_bounds(n, nblocks)
    sj, sf = _spill_room(offsets[n] if nblocks > 1 else 0, spill, 3)
    energies = np.zeros(nblocks)
    coincident = np.zeros(nblocks, dtype=np.int64)
    spilled = np.zeros(nblocks, dtype=np.int64)
    ahead = n >= PREFETCH_MIN
    for b in prange(nblocks):
        r0 = bounds[b]
        r1 = bounds[b + 1]
        if moved is not None:  # the flags are constants at each call site: each inlined copy keeps its own code
            snap, r_new, r_old, z_new, z_old, acc = moved
            block_moved = (snap, r_new, r_old, z_new, z_old, acc[b])
            if ahead:
                e, c, end = _energy_forces_rows(
                    pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, r0, r1, sj, sf, True, True, block_moved
                )
            else:
                e, c, end = _energy_forces_rows(
                    pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, r0, r1, sj, sf, True, False,
                    block_moved,
                )  # fmt: skip
        elif ahead:
            e, c, end = _energy_forces_rows(
                pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, r0, r1, sj, sf, True, True
            )
        else:
            e, c, end = _energy_forces_rows(
                pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, r0, r1, sj, sf, True, False
            )
        energies[b] = e
        coincident[b] = c
        spilled[b] = end
    energy = _join_blocks(offsets, bounds, energies, spilled, sj, sf, forces, forces[:0, 0])
    if coincident.sum():  # rare: find the pair for the caller's error message
        _find_coincident(pos, radii, H, Hinv, ortho, offsets, partners, status)
    return energy


@njit(cache=True, nogil=True)
def spill_buffers(m, columns):
    """Room (sj, sf) for ``m`` spilled entries of ``columns`` values (3: forces, 4: forces and fluxes)."""
    return np.empty(m, dtype=np.int64), np.empty((m, columns))


@njit(cache=True, nogil=True)
def spill_for(offsets, spill):
    """``spill`` if it holds every entry of the list (blocked sizes only), else a buffer a quarter larger."""
    n = offsets.shape[0] - 1
    m = offsets[n] if n_blocks(n) > 1 else 0
    if spill[0].shape[0] >= m:
        return spill
    return spill_buffers(m + m // 4, spill[1].shape[1])


@njit(cache=True, nogil=True, inline="always")
def _spill_room(m, spill, columns):
    """The caller's spill buffers where they hold ``m`` entries, fresh ones otherwise."""
    if spill is not None:
        sj, sf = spill
        if sj.shape[0] >= m and sf.shape[0] >= m and sf.shape[1] == columns:
            return sj, sf
    return spill_buffers(m, columns)


@njit(cache=True, nogil=True)
def _join_blocks(offsets, bounds, energies, spilled, sj, sf, forces, flux):
    """The blocks' energies summed and their spilled forces (and fluxes, if ``sf`` has a 4th column) added, in block order."""
    energy = 0.0
    for b in range(energies.shape[0]):
        energy += energies[b]
        for p in range(offsets[bounds[b]], spilled[b]):
            j = sj[p]
            forces[j, 0] -= sf[p, 0]
            forces[j, 1] -= sf[p, 1]
            forces[j, 2] -= sf[p, 2]
            if sf.shape[1] > 3:
                flux[j] -= sf[p, 3]
    return energy


@njit(cache=True, nogil=True, error_model="numpy")
def energy_forces(pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, status, spill=None):
    """Total energy; ``forces`` (N, 3) is overwritten with the total force on each bubble.

    The list is walked in chunks of :data:`CHUNK` entries, each in three
    passes: gather the owners and raw separations, then the arithmetic with
    no branch or indirection (minimum image, square root, division: LLVM
    vectorises it, and these bound a scalar loop), then scatter the forces.
    Whether a listed pair touches is close to a coin toss, so the middle pass
    evaluates every listed pair and a non-contact contributes exactly +0.0.
    Forces and energy are bit-identical to the row-by-row loop with a branch
    on contact (tested), so trajectories do not change with the batching; its
    order of summation is that of the owner scheme of N (:data:`MARKS_MIN`,
    :func:`_energy_forces_rows`).

    From N = 2 * BLOCK_ROWS on, rows go in :func:`n_blocks` blocks over the
    threads numba is given (:func:`energy_forces_blocks`); the sums then
    differ from the serial loop's at round-off, the same for any thread count.
    ``spill``: optional room (sj, sf) for the forces spilled across blocks
    (:func:`spill_buffers` with 3 columns), kept by a caller that loops.
    """
    n = pos.shape[0]
    nblocks = n_blocks(n)
    if nblocks > 1:
        return energy_forces_blocks(pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, status, nblocks, spill)
    # one block: the serial loop, without a parallel launch (~10 us, a quarter of the loop at N = 1e3)
    none_j = np.empty(0, dtype=np.int64)
    none_f = np.empty((0, 3))
    if n >= MARKS_MIN:  # two call sites: each inlined copy has its scheme as a constant, its other branches folded
        energy, coincident, _ = _energy_forces_rows(
            pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, 0, n, none_j, none_f, True, False
        )
    else:
        energy, coincident, _ = _energy_forces_rows(
            pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, 0, n, none_j, none_f, False, False
        )
    if coincident:
        _find_coincident(pos, radii, H, Hinv, ortho, offsets, partners, status)
    return energy


@njit(cache=True, nogil=True, inline="always")
def _list_and_state_stand(res, r_buffer):
    """From the pass's report: positions finite, radii and numbers unchanged, and the list valid (no rebuild)."""
    return not (res[1] != 0.0 or res[6] != 0.0 or (res[5] != 0.0 and res[4] > r_buffer))


@njit(cache=True, nogil=True)
def moved_energy_forces(
    new, snap, work, order, radii, ref_pos, ref_rad, dim, r_new, r_old, z_new, z_old, excursion, r_buffer, z_tol,
    H, Hinv, ortho, offsets, partners, eps, forces, status, res, speculate,
):  # fmt: skip
    """A calculator call in which at most the positions moved: :func:`ase_foam.neighbors.moved_positions`, then
    :func:`energy_forces` on the kernels' rows (``work``, or ``snap`` where empty) where that pass leaves nothing
    to decide, in one call from Python (a dispatch costs ~1-2 us, a tenth of the pair loop at N = 1e3).

    Returns (energy, whether the kernel's result stands). It does not
    where nothing moved, a position is not finite, radii or numbers changed,
    a 2D foam left its plane by more than ``z_tol``, or the list must be
    rebuilt: the caller decides those from ``res`` as after
    :func:`moved_positions`.

    With ``speculate``, in row blocks, where the kernels read the copy
    (``work`` empty: 3D in the user's order) and something moved, the force
    loop reads ``new`` and makes the pass as it goes
    (:func:`energy_forces_blocks`): at N = 1e5 the pass then streams the
    arrays while the loop has them in cache, instead of evicting the
    loop's state before it runs: ``get_forces`` at N = 1e5 went 62 -> 54 ns per bubble, 1.33x -> 1.15x
    the loop alone on an Intel Xeon (measured, interleaved with the pass then
    the loop); on an AMD Zen 5 it tied or lost, so the calculator times both
    ways (``calculator._Race``). Its result is the same, bit for bit, and
    stands unless the pass finds one of the cases above; the caller
    speculates only where the last step makes a rebuild unlikely, as the loop
    is then made again.
    """
    n = snap.shape[0]
    nblocks = n_blocks(n)
    if speculate and nblocks > 1 and work.shape[0] == 0 and any_moved(new, snap):
        acc = np.zeros((nblocks, 3), dtype=np.int64)
        status[0] = -1
        status[1] = -1
        energy = energy_forces_blocks(
            new, radii, H, Hinv, ortho, offsets, partners, eps, forces, status, nblocks, None,
            (snap, r_new, r_old, z_new, z_old, acc),
        )  # fmt: skip
        store_moved(res, acc[:, 0].max(), acc[:, 1].max(), np.inf, -np.inf, acc[:, 2].max())
        excursion_decision(res, excursion, r_buffer, snap, radii, ref_pos, ref_rad)
        return energy, _list_and_state_stand(res, r_buffer)
    moved_positions(new, snap, work, order, radii, ref_pos, ref_rad, dim, r_new, r_old, z_new, z_old, excursion,
                    r_buffer, res)  # fmt: skip
    if res[0] == 0.0 or not _list_and_state_stand(res, r_buffer):
        return 0.0, False
    if dim == 2 and res[3] - res[2] > z_tol:
        return 0.0, False
    status[0] = -1
    status[1] = -1
    energy = energy_forces(work if work.shape[0] > 0 else snap, radii, H, Hinv, ortho, offsets, partners, eps,
                           forces, status)  # fmt: skip
    return energy, True


@njit(cache=True, nogil=True)
def _find_coincident(pos, radii, H, Hinv, ortho, offsets, partners, status):
    """Record in ``status`` a listed pair at zero separation with a_i + a_j > 0."""
    for i in range(pos.shape[0]):
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            if dx * dx + dy * dy + dz * dz == 0.0 and radii[i] + radii[j] > 0.0:
                status[0] = i
                status[1] = j
                return


@njit(cache=True, nogil=True, inline="always")
def _add_half_virial(w, b, wxx, wyy, wzz, wyz, wxz, wxy):
    w[b, 0] += 0.5 * wxx
    w[b, 1] += 0.5 * wyy
    w[b, 2] += 0.5 * wzz
    w[b, 3] += 0.5 * wyz
    w[b, 4] += 0.5 * wxz
    w[b, 5] += 0.5 * wxy


@njit(cache=True, nogil=True)
def pair_properties(
    pos,
    radii,
    H,
    Hinv,
    ortho,
    offsets,
    partners,
    eps,
    forces,
    energies,
    virial,
    bubble_virials,
    want_energies,
    want_virial,
    want_bubble_virials,
    status,
):
    """Energy and forces plus, on request, per-bubble energies and virials.

    ``virial`` (6,) receives sum over pairs of r_ij (x) F_ij; ``bubble_virials``
    (N, 6) receives half of each pair's virial on each partner. Arrays whose
    flag is False are left untouched (pass size-0 placeholders).
    """
    n = pos.shape[0]
    forces[:, :] = 0.0
    if want_energies:
        energies[:] = 0.0
    if want_virial:
        virial[:] = 0.0
    if want_bubble_virials:
        bubble_virials[:, :] = 0.0
    energy = 0.0
    for i in range(n):
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ai = radii[i]
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2], H, Hinv, ortho)
            s = ai + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s:
                if r2 == 0.0:
                    status[0] = i
                    status[1] = j
                    continue
                e, g = _contact(r2, s, eps)
                energy += e
                fx = g * dx
                fy = g * dy
                fz = g * dz
                forces[i, 0] += fx
                forces[i, 1] += fy
                forces[i, 2] += fz
                forces[j, 0] -= fx
                forces[j, 1] -= fy
                forces[j, 2] -= fz
                if want_energies:
                    energies[i] += 0.5 * e
                    energies[j] += 0.5 * e
                if want_virial or want_bubble_virials:
                    wxx = dx * fx
                    wyy = dy * fy
                    wzz = dz * fz
                    wyz = dy * fz
                    wxz = dx * fz
                    wxy = dx * fy
                    if want_virial:
                        virial[0] += wxx
                        virial[1] += wyy
                        virial[2] += wzz
                        virial[3] += wyz
                        virial[4] += wxz
                        virial[5] += wxy
                    if want_bubble_virials:
                        _add_half_virial(bubble_virials, i, wxx, wyy, wzz, wyz, wxz, wxy)
                        _add_half_virial(bubble_virials, j, wxx, wyy, wzz, wyz, wxz, wxy)
    return energy


@njit(cache=True, nogil=True, inline="always")
def overlap_area(r2, inv_r2, ai, aj, dim):
    """Contact area A_ij of two overlapping bubbles (chord length in 2D); ``inv_r2`` = 1/r^2.

    3D: area pi h^2 of the circle in which the spheres intersect; 2D: chord 2h.
    Once the lens reaches the equator of the smaller bubble (r^2 <= a_big^2 -
    a_small^2, which includes one bubble inside the other) the area saturates
    at the smaller bubble's full cross-section, pi a_small^2 (2 a_small in 2D).
    This keeps A_ij continuous and monotone in r; see docs/model.md.
    Written with selects rather than an early return, so that the chunked
    :func:`forces_flux` vectorises a loop that calls it.
    """
    big = ai if ai >= aj else aj
    small = aj if ai >= aj else ai
    q = r2 + ai * ai - aj * aj
    h2 = ai * ai - 0.25 * q * q * inv_r2
    h2 = 0.0 if h2 < 0.0 else h2
    if dim == 3:
        full = math.pi * small * small
        lens = math.pi * h2
    else:
        full = 2.0 * small
        lens = 2.0 * math.sqrt(h2)
    return full if r2 <= big * big - small * small else lens


@njit(cache=True, nogil=True)
def inverse_radii(radii, out):
    """out[i] = 1/a_i (0 for a vanished bubble), so pair loops need no division per contact."""
    for i in range(radii.shape[0]):
        out[i] = 1.0 / radii[i] if radii[i] > 0.0 else 0.0


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _forces_flux_rows(
    pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, force_scale, r0, r1, sj, sf,
    prefetch,
):  # fmt: skip
    """:func:`forces_flux` over rows r0 .. r1-1: force and flux of bubbles outside them go to (sj, sf[:, :4]).

    The owners always come from :func:`_chunk_owners`, each entry added to its owner in list order (at
    N = 1e3 the register sums of the force loop gain nothing here). ``prefetch``: a constant at each call site.
    """
    box = (H[0, 0], H[1, 1], H[2, 2], Hinv[0, 0], Hinv[1, 1], Hinv[2, 2])
    bi = np.empty(CHUNK, dtype=np.int64)
    mark = np.empty(CHUNK + 1, dtype=np.int64)
    bx = np.empty(CHUNK)
    by = np.empty(CHUNK)
    bz = np.empty(CHUNK)
    bs = np.empty(CHUNK)  # a_i + a_j, then the pair energy / (eps / 2)
    ba = np.empty(CHUNK)  # a_i
    bj = np.empty(CHUNK)  # a_j
    bq = np.empty(CHUNK)  # 1/a_i - 1/a_j, then the pair flux
    bg = np.empty(CHUNK)
    for i in range(r0, r1):
        forces[i, 0] = 0.0
        forces[i, 1] = 0.0
        forces[i, 2] = 0.0
        flux[i] = 0.0
    energy = 0.0
    coincident = 0
    p_lo = offsets[r0]
    p_hi = offsets[r1]
    spill = p_lo
    i = r0
    for p0 in range(p_lo, p_hi, CHUNK):
        m = min(CHUNK, p_hi - p0)
        i = _gather_chunk(
            pos, radii, offsets, partners, p0, m, i, bi, bx, by, bz, bs, H, Hinv, ortho, inv_radii, ba, bj, bq, True,
            True, prefetch, mark,
        )  # fmt: skip
        for q in range(m):
            dx = bx[q]
            dy = by[q]
            dz = bz[q]
            if ortho:
                dx, dy, dz = _box_image(dx, dy, dz, box)
                bx[q] = dx
                by[q] = dy
                bz[q] = dz
            r2 = dx * dx + dy * dy + dz * dz
            s = bs[q]
            ai = ba[q]
            aj = bj[q]
            r = np.sqrt(r2)
            inv_sr = 1.0 / (s * r)
            inv_r = s * inv_sr
            live = (ai > 0.0) & (aj > 0.0)
            touch = (r2 < s * s) & live & (r2 > 0.0)
            coincident += (r2 == 0.0) & live
            ov = (s - r) * (r * inv_sr) if touch else 0.0
            area = overlap_area(r2, inv_r * inv_r, ai, aj, dim)
            bq[q] = bq[q] * area if touch else 0.0
            bs[q] = ov * ov
            bg[q] = eps * ov * inv_sr * force_scale if touch else 0.0
        for q in range(m):
            a = bi[q]
            j = partners[p0 + q]
            energy += 0.5 * eps * bs[q]
            g = bg[q]
            fx = g * bx[q]
            fy = g * by[q]
            fz = g * bz[q]
            forces[a, 0] += fx
            forces[a, 1] += fy
            forces[a, 2] += fz
            flux[a] += bq[q]
            if r0 <= j < r1:
                flux[j] -= bq[q]
                forces[j, 0] -= fx
                forces[j, 1] -= fy
                forces[j, 2] -= fz
            else:
                sj[spill] = j
                sf[spill, 0] = fx
                sf[spill, 1] = fy
                sf[spill, 2] = fz
                sf[spill, 3] = bq[q]
                spill += 1
    return energy, coincident, spill


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def forces_flux_blocks(
    pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, status, force_scale, nblocks,
    spill=None,
):  # fmt: skip
    """:func:`forces_flux` with the rows in ``nblocks`` blocks, one thread each (any thread count)."""
    n = pos.shape[0]
    bounds = _block_bounds(n, nblocks)
    sj, sf = _spill_room(offsets[n] if nblocks > 1 else 0, spill, 4)
    energies = np.zeros(nblocks)
    coincident = np.zeros(nblocks, dtype=np.int64)
    spilled = np.zeros(nblocks, dtype=np.int64)
    ahead = n >= PREFETCH_MIN
    for b in prange(nblocks):
        if ahead:  # two call sites: each inlined copy has the flag as a constant
            e, c, end = _forces_flux_rows(
                pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, force_scale,
                bounds[b], bounds[b + 1], sj, sf, True,
            )  # fmt: skip
        else:
            e, c, end = _forces_flux_rows(
                pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, force_scale,
                bounds[b], bounds[b + 1], sj, sf, False,
            )  # fmt: skip
        energies[b] = e
        coincident[b] = c
        spilled[b] = end
    energy = _join_blocks(offsets, bounds, energies, spilled, sj, sf, forces, flux)
    if coincident.sum():
        _find_coincident(pos, radii, H, Hinv, ortho, offsets, partners, status)
    return energy


@njit(cache=True, nogil=True, error_model="numpy")
def forces_flux(
    pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, status, force_scale=1.0,
    spill=None,
):  # fmt: skip
    """Energy, forces and the nearest-neighbour ripening flux in one pass.

    ``flux[i]`` receives sum_j (1/a_i - 1/a_j) A_ij over contacts, the bracketed
    pair term of the paper's eq. (mass-flux); the caller multiplies by -alpha
    and adds the mean-field term. Antisymmetric by construction, so it sums to
    zero to round-off. ``forces`` receive ``force_scale`` F (1/xi gives the
    velocities of the overdamped dynamics without another pass). A bubble that
    vanished within a multi-stage step (a = 0) takes no part.

    Chunked like :func:`energy_forces` (gather, branch-free arithmetic with
    :func:`overlap_area`, scatter, the owners from :func:`_chunk_owners` and
    each pair added to its owner, then to its partner, in list order), and
    bit-identical to the row-by-row loop with branches in that order.

    Blocked over threads like :func:`energy_forces` from N = 2 * BLOCK_ROWS on.
    ``spill``: optional (sj, sf) room for the forces and fluxes spilled across
    blocks (:func:`spill_buffers`), which a caller that loops keeps: a fresh
    one costs page faults every call (~4 ns per bubble at N = 1e6).
    """
    n = pos.shape[0]
    nblocks = n_blocks(n)
    if nblocks > 1:
        return forces_flux_blocks(
            pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, status, force_scale,
            nblocks, spill,
        )  # fmt: skip
    none_j = np.empty(0, dtype=np.int64)
    none_f = np.empty((0, 4))
    energy, coincident, _ = _forces_flux_rows(
        pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, force_scale, 0, n,
        none_j, none_f, False,
    )  # fmt: skip
    if coincident:
        _find_coincident(pos, radii, H, Hinv, ortho, offsets, partners, status)
    return energy


@njit(cache=True, nogil=True)
def count_contacts(pos, radii, H, Hinv, ortho, offsets, partners, z):
    """Coordination numbers z_i (pairs with r < a_i + a_j); returns the number of contacts."""
    n = pos.shape[0]
    z[:] = 0
    m = 0
    for i in range(n):
        ai = radii[i]
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = ai + radii[j]
            if dx * dx + dy * dy + dz * dz < s * s:
                z[i] += 1
                z[j] += 1
                m += 1
    return m


@njit(cache=True, nogil=True)
def contact_pairs(pos, radii, H, Hinv, ortho, offsets, partners, n_contacts, ci, cj, dist):
    """Fill (ci, cj, dist) with the ``n_contacts`` contacting pairs (ci owns the pair)."""
    n = pos.shape[0]
    m = 0
    for i in range(n):
        ai = radii[i]
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = ai + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s and m < n_contacts:
                ci[m] = i
                cj[m] = j
                dist[m] = math.sqrt(r2)
                m += 1
    return m


@njit(cache=True, nogil=True, inline="always")
def _pair_stiffness(dx, dy, dz, r, s, eps, K):
    """3x3 block d^2 V / dr_i dr_i of one contact: V'' n n^T + (V'/r)(I - n n^T)."""
    ov = (s - r) / s
    d1 = -eps * ov / s  # V'(r)
    d2 = eps / (s * s)  # V''(r)
    n0 = dx / r
    n1 = dy / r
    n2 = dz / r
    t = d1 / r
    nn = (n0, n1, n2)
    for a in range(3):
        for b in range(3):
            K[a, b] = (d2 - t) * nn[a] * nn[b]
        K[a, a] += t


@njit(cache=True, nogil=True)
def hessian_coo(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, status):
    """COO triplets of the (dim N) x (dim N) Hessian of the total energy at fixed radii."""
    n = pos.shape[0]
    # count contacts first so the triplet arrays are allocated once
    nc = 0
    for i in range(n):
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = radii[i] + radii[j]
            if dx * dx + dy * dy + dz * dz < s * s:
                nc += 1
    nb = dim * dim
    size = (4 * nc + n) * nb
    rows = np.empty(size, dtype=np.int64)
    cols = np.empty(size, dtype=np.int64)
    vals = np.zeros(size)
    K = np.empty((3, 3))
    diag = np.zeros((n, 3, 3))
    m = 0
    for i in range(n):
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = radii[i] + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s:
                if r2 == 0.0:
                    status[0] = i
                    status[1] = j
                    continue
                _pair_stiffness(dx, dy, dz, math.sqrt(r2), s, eps, K)
                for a in range(dim):
                    for b in range(dim):
                        diag[i, a, b] += K[a, b]
                        diag[j, a, b] += K[a, b]
                        rows[m] = dim * i + a
                        cols[m] = dim * j + b
                        vals[m] = -K[a, b]
                        m += 1
                        rows[m] = dim * j + a
                        cols[m] = dim * i + b
                        vals[m] = -K[a, b]
                        m += 1
    for i in range(n):
        for a in range(dim):
            for b in range(dim):
                rows[m] = dim * i + a
                cols[m] = dim * i + b
                vals[m] = diag[i, a, b]
                m += 1
    return rows[:m], cols[:m], vals[:m]


@njit(cache=True, nogil=True, error_model="numpy")
def hessian_matvec(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, v, out):
    """out = H v for v of shape (N, 3) (z ignored in 2D), without forming H.

    Each contact adds K (v_i - v_j) to i and its negative to j, with
    K = V'' n n^T + (V'/r)(I - n n^T) applied as two dot products rather than
    a 3x3 block: this product is the inner loop of the CG line search.
    Chunked like :func:`energy_forces` and bit-identical to the row loop.
    """
    if pos.shape[0] >= PREFETCH_MIN:  # two call sites: each inlined copy has the flag as a constant
        _matvec_rows(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, v, out, True)
    else:
        _matvec_rows(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, v, out, False)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _matvec_rows(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, v, out, prefetch):
    """:func:`hessian_matvec`'s loop; ``prefetch`` a constant at each call site (see :func:`_gather_chunk`)."""
    n = pos.shape[0]
    out[:, :] = 0.0
    n_pairs = offsets[n]
    box = (H[0, 0], H[1, 1], H[2, 2], Hinv[0, 0], Hinv[1, 1], Hinv[2, 2])
    bi = np.empty(CHUNK, dtype=np.int64)
    mark = np.empty(CHUNK + 1, dtype=np.int64)
    bx = np.empty(CHUNK)
    by = np.empty(CHUNK)
    bz = np.empty(CHUNK)
    bs = np.empty(CHUNK)
    wx = np.empty(CHUNK)
    wy = np.empty(CHUNK)
    wz = np.empty(CHUNK)
    i = 0
    owner = 0
    ox = 0.0
    oy = 0.0
    oz = 0.0
    for p0 in range(0, n_pairs, CHUNK):
        m = min(CHUNK, n_pairs - p0)
        i = _gather_chunk(
            pos, radii, offsets, partners, p0, m, i, bi, bx, by, bz, bs, H, Hinv, ortho, radii, bs, bs, bs, False,
            False, prefetch, mark,
        )  # fmt: skip
        for q in range(m):
            a = bi[q]
            j = partners[p0 + q]
            wx[q] = v[a, 0] - v[j, 0]
            wy[q] = v[a, 1] - v[j, 1]
            wz[q] = v[a, 2] - v[j, 2]
        for q in range(m):
            dx = bx[q]
            dy = by[q]
            dz = bz[q]
            if ortho:
                dx, dy, dz = _box_image(dx, dy, dz, box)
            r2 = dx * dx + dy * dy + dz * dz
            s = bs[q]
            touch = (r2 < s * s) & (r2 > 0.0)
            r = np.sqrt(r2)
            c1 = 1.0 / (s * r)  # the one division: 1/s = r c1, 1/r = s c1
            inv_s2 = (r * c1) * (r * c1)
            inv_r = s * c1
            t = -eps * (s - r) * inv_s2 * inv_r  # V'(r) / r
            c = eps * inv_s2 - t  # V'' - V'/r, along n
            g = c * (dx * wx[q] + dy * wy[q] + dz * wz[q]) * inv_r * inv_r
            kx = g * dx + t * wx[q]
            ky = g * dy + t * wy[q]
            kz = g * dz + t * wz[q]
            wx[q] = kx if touch else 0.0
            wy[q] = ky if touch else 0.0
            wz[q] = kz if touch else 0.0
        for q in range(m):
            a = bi[q]
            if a != owner:
                out[owner, 0] += ox
                out[owner, 1] += oy
                out[owner, 2] += oz
                owner = a
                ox = 0.0
                oy = 0.0
                oz = 0.0
            j = partners[p0 + q]
            ox += wx[q]
            oy += wy[q]
            oz += wz[q]
            out[j, 0] -= wx[q]
            out[j, 1] -= wy[q]
            out[j, 2] -= wz[q]
    if n > 0:
        out[owner, 0] += ox
        out[owner, 1] += oy
        out[owner, 2] += oz
    if dim == 2:
        for i in range(n):
            out[i, 2] = 0.0


@njit(cache=True, nogil=True)
def contact_stiffness(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, ci, cj, K):
    """Per-contact stiffness blocks of the Hessian: H = sum_c K_c (e_i - e_j)(e_i - e_j)^T.

    Fills ``ci``, ``cj`` and ``K`` (capacity >= listed pairs); returns the
    number of contacts. In 2D the z rows and columns are zero.
    """
    n = pos.shape[0]
    m = 0
    Kt = np.empty((3, 3))
    for i in range(n):
        ai = radii[i]
        if ai <= 0.0:
            continue
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            if radii[j] <= 0.0:
                continue
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = ai + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s and r2 > 0.0:
                _pair_stiffness(dx, dy, dz, math.sqrt(r2), s, eps, Kt)
                for a in range(3):
                    for b in range(3):
                        K[m, a, b] = Kt[a, b] if (a < dim and b < dim) else 0.0
                ci[m] = i
                cj[m] = j
                m += 1
    return m
