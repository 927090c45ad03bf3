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

De = xi alpha / eps is the ripening Deborah number (SI, dimensionless group
analysis): viscous relaxation time over ripening time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .neighbors import min_image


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
    c3 = 3.0 / (4.0 * math.pi)
    for i in range(n):
        v = vol[i]
        if v > 0.0:
            a = np.cbrt(v * c3) if dim == 3 else math.sqrt(v / math.pi)
            total += a
            live += 1
        else:
            a = 0.0
        radii[i] = a
        if a > top1:
            top2 = top1
            top1 = a
        elif a > top2:
            top2 = a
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
        share = 0.0
        for i in range(n):
            if i != k and vol[i] > 0.0 and _touching(k, i, pos, radii_before, H, Hinv, ortho):
                share += vol[i]
        touching = share > 0.0
        if not touching:
            for i in range(n):
                if vol[i] > 0.0:
                    share += vol[i]
        if share > 0.0:
            for i in range(n):
                if vol[i] > 0.0 and (not touching or _touching(k, i, pos, radii_before, H, Hinv, ortho)):
                    vol[i] += residual * vol[i] / share
        if n_removed < removed.shape[0]:
            removed[n_removed] = k
        n_removed += 1
    return n_removed
