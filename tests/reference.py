"""Independent brute-force O(N^2) references for the tests.

Written from the paper's formulas with plain numpy and explicit enumeration of
periodic images (no minimum-image rounding, no neighbour list), so that they
share no code with ase_foam.
"""

from __future__ import annotations

import itertools

import numpy as np


def _images(cell: np.ndarray, dim: int) -> np.ndarray:
    rng = range(-1, 2)
    shifts = [s for s in itertools.product(rng, rng, rng if dim == 3 else [0])]
    return np.array(shifts, dtype=float) @ cell


def _pair_geometry(pos, a, cell, dim):
    """Yield (i, j, r_ij vector, r, s) for every overlapping pair i < j over all images."""
    n = len(a)
    iu, ju = np.triu_indices(n, k=1)
    s = a[iu] + a[ju]
    for sh in _images(cell, dim):
        rij = pos[iu] - (pos[ju] + sh)
        r = np.linalg.norm(rij, axis=1)
        m = r < s
        yield iu[m], ju[m], rij[m], r[m], s[m]


def brute_force(positions, radii, cell, dim, eps=1.0):
    """Energy, forces, per-bubble energies, virial stress (ASE convention) and per-bubble stresses."""
    pos = np.asarray(positions, float)
    a = np.asarray(radii, float)
    cell = np.asarray(cell, float)
    n = len(a)
    measure = abs(np.linalg.det(cell)) if dim == 3 else abs(np.cross(cell[0], cell[1])[2])
    energy = 0.0
    forces = np.zeros((n, 3))
    energies = np.zeros(n)
    sig = np.zeros((n, 3, 3))
    for i, j, rij, r, s in _pair_geometry(pos, a, cell, dim):
        e = 0.5 * eps * (1 - r / s) ** 2
        f = (eps / s * (1 - r / s) / r)[:, None] * rij
        energy += e.sum()
        np.add.at(energies, i, e / 2)
        np.add.at(energies, j, e / 2)
        np.add.at(forces, i, f)
        np.add.at(forces, j, -f)
        w = rij[:, :, None] * f[:, None, :]
        np.add.at(sig, i, -0.5 * w)
        np.add.at(sig, j, -0.5 * w)
    voigt = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    stresses = np.stack([sig[:, p, q] for p, q in voigt], axis=1) / measure
    return {
        "energy": energy,
        "forces": forces,
        "energies": energies,
        "stress": stresses.sum(axis=0),
        "stresses": stresses,
        "sigma": sig,
    }


def brute_contacts(positions, radii, cell, dim):
    pos = np.asarray(positions, float)
    a = np.asarray(radii, float)
    pairs = set()
    for i, j, _, _, _ in _pair_geometry(pos, a, np.asarray(cell, float), dim):
        pairs.update(zip(i.tolist(), j.tolist(), strict=True))
    return pairs


def overlap_area(r, ai, aj, dim):
    """Contact area (3D) or chord (2D), saturating at the smaller bubble's cross-section."""
    big, small = max(ai, aj), min(ai, aj)
    if r**2 <= big**2 - small**2:
        return np.pi * small**2 if dim == 3 else 2 * small
    x = (r**2 + ai**2 - aj**2) / (2 * r)
    h2 = max(ai**2 - x**2, 0.0)
    return np.pi * h2 if dim == 3 else 2 * np.sqrt(h2)


def ripening_rate(positions, radii, cell, dim, alpha=0.05, b_mf=0.04):
    """dV_i/dt of the paper's eq. (mass-flux), brute force."""
    pos = np.asarray(positions, float)
    a = np.asarray(radii, float)
    dv = np.zeros(len(a))
    for i, j, _, r, _ in _pair_geometry(pos, a, np.asarray(cell, float), dim):
        for p, q, rr in zip(i, j, r, strict=True):
            area = overlap_area(rr, a[p], a[q], dim)
            dv[p] += (1 / a[p] - 1 / a[q]) * area
            dv[q] += (1 / a[q] - 1 / a[p]) * area
    dv += b_mf * (1 / a - 1 / a.mean()) * a
    return -alpha * dv
