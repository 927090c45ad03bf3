"""Ostwald ripening: the mass-flux law and volume-conserving bubble removal.

The paper's eq. (mass-flux), for bubble i with radius a_i and volume V_i::

    dV_i/dt = -alpha [ sum_j (1/a_i - 1/a_j) A_ij + b_mf (1/a_i - 1/<a>) a_i ]

* the sum runs over contacting bubbles j; A_ij is their contact area (the
  intersection circle pi h^2 in 3D, the chord 2h in 2D; see
  :func:`ase_foam.kernels.overlap_area`);
* <a> is the arithmetic mean radius of the live bubbles, so that the
  mean-field term ``b_mf (1 - a_i/<a>)`` sums to zero; the pair term is
  antisymmetric. Both conserve the total volume exactly (to round-off);
* b_mf << 1 makes rattlers (bubbles without contacts) shrink to zero.

Volumes are integrated, radii derived (a = (3V/4pi)^(1/3) in 3D, sqrt(V/pi)
in 2D). A bubble whose volume reaches zero or below is removed; its small
negative residual is taken from the bubbles it touched (at the last state
where it still had a radius) in proportion to their volumes, or from all
bubbles if it touched none, so the total volume is conserved exactly.
Removals are recorded (time, id, last radius).

Inside the integrators' loops a vanished bubble stays in the arrays with
volume and radius exactly 0 (every pair kernel skips it) until the loop
returns to Python, which drops all of them at once; its contacts are found
through the Verlet list (:func:`remove_vanished_listed`), so a removal costs
O(contacts) plus a scan of the partner array, not a return to Python, array
compaction and a search of every bubble.

De = xi alpha / eps is the ripening Deborah number (SI, dimensionless group
analysis): viscous relaxation time over ripening time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .neighbors import _bits_float, _float_bits, excursion_term, min_image, top_two

# the exponent third of the cube root's first guess (bits(x) / 3 + this is within ~3% of x^(1/3))
_CBRT_SEED = 0x2A9F7893782DA1CE


@njit(cache=True, nogil=True, inline="always")
def cube_root(x):
    """x^(1/3) of a positive normal float, within 1 ulp (tests/test_removals.py).

    numba's ``np.cbrt`` calls a scalar routine that costs ~10 ns and errs by
    up to 3 ulp (measured); this one is plain arithmetic that LLVM inlines
    and can vectorise: a first guess from the exponent bits, two Halley
    steps (cubic convergence: 3% -> 1e-5 -> 1e-15) and a Newton step for the
    last bit.
    """
    a = _bits_float(np.int64(_float_bits(x) * (1.0 / 3.0)) + _CBRT_SEED)
    t = a * a * a
    a = a * ((t + 2.0 * x) / (2.0 * t + x))  # the ratio first: a (t + 2x) would underflow for x < 1e-231
    t = a * a * a
    a = a * ((t + 2.0 * x) / (2.0 * t + x))
    a2 = a * a
    return a - (a2 * a - x) / (3.0 * a2)


@njit(cache=True, nogil=True, inline="always")
def radius_of_volume(v, dim):
    """a = (3V/4pi)^(1/3) in 3D, sqrt(V/pi) in 2D (V > 0)."""
    return cube_root(v * (3.0 / (4.0 * math.pi))) if dim == 3 else math.sqrt(v / math.pi)


@njit(cache=True, nogil=True)
def radii_from_volumes(vol, radii, dim):
    """Fill ``radii`` from ``vol`` (non-positive volume -> radius 0).

    Returns (mean radius of the live bubbles, largest radius, second largest).
    """
    n = vol.shape[0]
    total = 0.0
    live = 0
    top1 = 0.0
    top2 = 0.0
    for i in range(n):
        v = vol[i]
        if v > 0.0:
            a = radius_of_volume(v, dim)
            total += a
            live += 1
        else:
            a = 0.0
        radii[i] = a
        top1, top2 = top_two(top1, top2, a)
    mean = total / live if live > 0 else 0.0
    return mean, top1, top2


@njit(cache=True, nogil=True)
def volumes_from_radii(radii, vol, dim):
    for i in range(radii.shape[0]):
        a = radii[i]
        vol[i] = (4.0 / 3.0) * math.pi * a * a * a if dim == 3 else math.pi * a * a


@njit(cache=True, nogil=True)
def apply_rate_law(pair_flux, radii, mean_a, alpha, b_mf, dv):
    """dv <- -alpha (pair_flux + b_mf (1 - a_i/<a>)) for live bubbles, 0 for vanished ones."""
    n = radii.shape[0]
    inv_mean = 1.0 / mean_a if mean_a > 0.0 else 0.0
    for i in range(n):
        if radii[i] > 0.0:
            dv[i] = -alpha * (pair_flux[i] + b_mf * (1.0 - radii[i] * inv_mean))
        else:
            dv[i] = 0.0


@njit(cache=True, nogil=True, inline="always")
def _touching(k, i, pos, radii_before, H, Hinv, ortho):
    dx, dy, dz = min_image(pos[k, 0] - pos[i, 0], pos[k, 1] - pos[i, 1], pos[k, 2] - pos[i, 2], H, Hinv, ortho)
    s = radii_before[k] + radii_before[i]
    return dx * dx + dy * dy + dz * dz < s * s


@njit(cache=True, nogil=True)
def _share_with_all(vol, residual):
    """Take ``residual`` from every live bubble in proportion to its volume."""
    share = 0.0
    for i in range(vol.shape[0]):
        if vol[i] > 0.0:
            share += vol[i]
    if share > 0.0:
        for i in range(vol.shape[0]):
            if vol[i] > 0.0:
                vol[i] += residual * vol[i] / share


@njit(cache=True, nogil=True)
def _share_with_contacts(k, vol, pos, radii_before, H, Hinv, ortho, residual):
    """Take ``residual`` from the live bubbles touching k (searched among all), or from all if none."""
    n = vol.shape[0]
    share = 0.0
    for i in range(n):
        if i != k and vol[i] > 0.0 and _touching(k, i, pos, radii_before, H, Hinv, ortho):
            share += vol[i]
    if share > 0.0:
        for i in range(n):
            if vol[i] > 0.0 and _touching(k, i, pos, radii_before, H, Hinv, ortho):
                vol[i] += residual * vol[i] / share
    else:
        _share_with_all(vol, residual)


@njit(cache=True, nogil=True)
def remove_vanished(vol, pos, radii_before, H, Hinv, ortho, removed, n_removed):
    """Zero the volume of every bubble with vol <= 0, redistributing its residual.

    ``radii_before`` are the radii at the last state where the bubbles existed;
    contacts are taken there. ``removed[k]`` receives the indices; returns the
    new count. Vanished bubbles keep volume exactly 0 (radius 0) until the
    caller compacts the arrays. O(N) per removal, and removals are rare.
    """
    n = vol.shape[0]
    for k in range(n):
        if vol[k] > 0.0 or radii_before[k] <= 0.0:
            continue
        residual = vol[k]
        vol[k] = 0.0
        _share_with_contacts(k, vol, pos, radii_before, H, Hinv, ortho, residual)
        if n_removed < removed.shape[0]:
            removed[n_removed] = k
        n_removed += 1
    return n_removed


@njit(cache=True, nogil=True)
def largest_buffer_excursion(pos, radii_before, ref_pos, ref_rad):
    """max_i |r_i - r_i^ref| + (a_i^before - a_i^ref): how far the list's buffer is used at (pos, a^before)."""
    top = -np.inf
    for i in range(pos.shape[0]):
        e = excursion_term(pos, ref_pos, radii_before, ref_rad, i)
        if e > top:
            top = e
    return top


@njit(cache=True, nogil=True)
def list_owners(offsets, partners):
    """For each bubble j, the rows i whose list holds j (CSR: ``rows[start[j]:start[j + 1]]``, ascending).

    The transpose of the non-redundant list, O(list) to build: with it a
    vanished bubble's larger partners are found in O(contacts) instead of a
    scan of every list entry.
    """
    n = offsets.shape[0] - 1
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(offsets[n]):
        start[partners[p] + 1] += 1
    for j in range(n):
        start[j + 1] += start[j]
    fill = start[:-1].copy()
    rows = np.empty(offsets[n], dtype=partners.dtype)
    for i in range(n):
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            rows[fill[j]] = i
            fill[j] += 1
    return start, rows


@njit(cache=True, nogil=True, inline="always")
def _add_if_touching(i, k, vol, pos, radii_before, H, Hinv, ortho, found, m):
    if vol[i] > 0.0 and _touching(k, i, pos, radii_before, H, Hinv, ortho):
        if m == found.shape[0]:
            grown = np.empty(2 * m, dtype=np.int64)
            grown[:m] = found[:m]
            found = grown
        found[m] = i
        m += 1
    return found, m


@njit(cache=True, nogil=True)
def _listed_contacts(k, vol, pos, radii_before, H, Hinv, ortho, offsets, partners, owner_start, owner_rows):
    """Live bubbles touching k at (pos, radii_before), found through the list, in ascending index order.

    The list is non-redundant, owned by the larger bubble: k's own row holds
    its smaller partners; the larger ones hold k in theirs, looked up in the
    transpose (:func:`list_owners`) when given (``owner_start`` of length
    N + 1), else found by one scan of the partner array.
    """
    found = np.empty(32, dtype=np.int64)
    m = 0
    for p in range(offsets[k], offsets[k + 1]):
        found, m = _add_if_touching(partners[p], k, vol, pos, radii_before, H, Hinv, ortho, found, m)
    if owner_start.shape[0] == offsets.shape[0]:
        for q in range(owner_start[k], owner_start[k + 1]):
            found, m = _add_if_touching(owner_rows[q], k, vol, pos, radii_before, H, Hinv, ortho, found, m)
    else:
        for p in range(offsets[offsets.shape[0] - 1]):
            if partners[p] == k:
                i = np.searchsorted(offsets, p, side="right") - 1
                found, m = _add_if_touching(i, k, vol, pos, radii_before, H, Hinv, ortho, found, m)
    return np.sort(found[:m])


# what a removal changed beyond its contacts (whose radii it updates), the third value
# returned by remove_candidates: nothing; every live volume, by the rattlers' factor;
# volumes whose radii are stale (a residual shared by a search outside the list)
RATTLER_FACTOR = 1
EVERY_VOLUME = 2


@njit(cache=True, nogil=True)
def remove_candidates(
    vol, pos, radii_before, radii, inv_a, dim, H, Hinv, ortho, offsets, partners, owner_start, owner_rows,
    ref_pos, ref_rad, r_buffer, e_max, e_bound, candidates, n_candidates, live_volume, removed, rem_info, n_removed,
    t, step,
):  # fmt: skip
    """The removals of :func:`remove_vanished_listed` among ``candidates[:n_candidates]``, leaving the rattlers' scaling to the caller.

    ``e_bound``: ``e_max`` is an upper bound on the largest excursion term
    (the Euler loop carries one; inf: none); where a bubble fails the contact
    test with it, the exact maximum is computed (once) and the test taken
    again, so every decision is the exact test's.

    ``candidates``: ascending indices that hold every vanished bubble (the
    integrators' bubble pass records those that vanished in its step);
    ``n_candidates < 0`` scans every bubble. ``live_volume``: the summed
    volume of the live bubbles before any removal (NaN: summed here when a
    rattler needs it); the contacts' shares, which move each residual
    between live bubbles, are accounted on it. Returns (the new count, the
    sum of the radius changes, what changed beyond the contacts: 0,
    :data:`RATTLER_FACTOR` or :data:`EVERY_VOLUME`, the factor every live
    volume is to be multiplied by: 1 without rattlers). The caller applies
    the factor (:func:`scale_live`, or in its radius pass).
    """
    n = vol.shape[0]
    d_radii = 0.0
    everyone = 0
    rattlers = np.empty(0)
    n_rattlers = 0
    shared = 0.0  # the residuals taken from live bubbles so far: live_volume + shared is the live volume
    m_end = n if n_candidates < 0 else n_candidates
    for m in range(m_end):
        k = m if n_candidates < 0 else candidates[m]
        if vol[k] > 0.0 or radii_before[k] <= 0.0:
            continue
        residual = vol[k]
        vol[k] = 0.0
        e_k = excursion_term(pos, ref_pos, radii_before, ref_rad, k)
        if e_bound and e_k + e_max > r_buffer[0]:
            e_max = largest_buffer_excursion(pos, radii_before, ref_pos, ref_rad)
            e_bound = False
        if e_k + e_max <= r_buffer[0]:
            touching = _listed_contacts(
                k, vol, pos, radii_before, H, Hinv, ortho, offsets, partners, owner_start, owner_rows
            )
            share = 0.0
            for i in touching:
                share += vol[i]
            if share > 0.0:
                for i in touching:
                    vol[i] += residual * vol[i] / share
                    a = radius_of_volume(vol[i], dim) if vol[i] > 0.0 else 0.0
                    d_radii += a - radii[i]
                    radii[i] = a
                    if inv_a.shape[0] == n:
                        inv_a[i] = 1.0 / a if a > 0.0 else 0.0
                shared += residual
            else:
                if n_rattlers == rattlers.shape[0]:
                    grown = np.empty(max(8, 2 * n_rattlers))
                    grown[:n_rattlers] = rattlers[:n_rattlers]
                    rattlers = grown
                rattlers[n_rattlers] = residual
                n_rattlers += 1
        else:
            _share_with_contacts(k, vol, pos, radii_before, H, Hinv, ortho, residual)
            shared += residual
            everyone = EVERY_VOLUME
        if n_removed < removed.shape[0]:
            removed[n_removed] = k
            rem_info[n_removed, 0] = t
            rem_info[n_removed, 1] = radii_before[k]
            rem_info[n_removed, 2] = step
        n_removed += 1
    factor = 1.0
    if n_rattlers:  # (live_volume > 0 while any bubble lives)
        if live_volume != live_volume:
            live_volume = 0.0
            for i in range(n):
                if vol[i] > 0.0:
                    live_volume += vol[i]
        else:
            live_volume += shared
        for m in range(n_rattlers):
            if live_volume > 0.0:
                factor *= 1.0 + rattlers[m] / live_volume
                live_volume += rattlers[m]
        everyone = max(everyone, RATTLER_FACTOR)
    return n_removed, d_radii, everyone, factor


@njit(cache=True, nogil=True)
def scale_live(vol, factor):
    """Multiply every live (positive) volume by ``factor``: the rattlers' share of :func:`remove_candidates`."""
    for i in range(vol.shape[0]):
        if vol[i] > 0.0:
            vol[i] *= factor


@njit(cache=True, nogil=True)
def remove_vanished_listed(
    vol, pos, radii_before, radii, inv_a, dim, H, Hinv, ortho, offsets, partners, owner_start, owner_rows,
    ref_pos, ref_rad, r_buffer, e_max, removed, rem_info, n_removed, t, step,
):  # fmt: skip
    """:func:`remove_vanished` with the contacts found through the Verlet list; records each removal.

    Same rule as :func:`remove_vanished`: contacts at ``pos`` with
    ``radii_before``, their volumes summed in ascending index order, so a
    bubble with contacts gives the same volumes to the bit. The list holds
    every such contact while
    e_k + max_i e_i <= r_buffer, e_i = |r_i - r_i^ref| + (a_i^before - a_i^ref)
    (the buffer criterion of :mod:`ase_foam.neighbors` at this state);
    ``e_max`` is that maximum (NaN: computed here); where it fails every
    bubble is searched. ``owner_start``, ``owner_rows``: the list's transpose
    (:func:`list_owners`), or empty arrays to scan the list instead.

    A rattler's residual is shared by every live bubble, which scales all
    volumes by 1 + r/S (S the live volume). The rattlers of one call (in the
    dynamics most removals are rattlers: b_mf shrinks them) are applied
    together, after the bubbles with contacts, as the product of their
    factors: one pass over the foam instead of one per rattler, the same
    volumes to round-off.

    ``radii`` and ``inv_a`` (if of length N) of the bubbles whose volume
    changed are updated when only contacts changed. ``removed[m]`` gets the
    index and ``rem_info[m]`` (t, last radius, step), in index order, for m
    below the capacity. Returns (the new count, which may exceed the
    capacity; the sum of the radius changes; whether every volume changed, so
    that the caller recomputes all radii).
    """
    n_removed, d_radii, everyone, factor = remove_candidates(
        vol, pos, radii_before, radii, inv_a, dim, H, Hinv, ortho, offsets, partners, owner_start, owner_rows,
        ref_pos, ref_rad, r_buffer, np.inf if e_max != e_max else e_max, e_max != e_max, owner_start[:0], -1, np.nan,
        removed, rem_info, n_removed, t, step,
    )  # fmt: skip
    if factor != 1.0:
        scale_live(vol, factor)
    return n_removed, d_radii, everyone > 0
