"""Building foams: Weibull radii, a box from the packing fraction, random positions."""

from __future__ import annotations

import numpy as np
from ase import Atoms

from .geometry import RADII, FoamInputError, check_minimum_image, check_radii, make_box, sphere_volume

DEFAULT_SHAPE = 1.75
DEFAULT_SCALE = 0.73


def weibull_radii(
    n: int, shape: float = DEFAULT_SHAPE, scale: float = DEFAULT_SCALE, seed: int | None = None
) -> np.ndarray:
    """``n`` radii from the Weibull distribution P(a) ~ (k/lambda)(a/lambda)^(k-1) exp(-(a/lambda)^k).

    The paper's defaults k = 1.75, lambda = 0.73 resemble the quasistatic
    dynamical-scaling distribution, which shortens the approach to it.
    """
    if not (shape > 0 and np.isfinite(shape)):
        raise ValueError(f"shape={shape!r}: the Weibull shape k must be finite and > 0")
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"scale={scale!r}: the Weibull scale lambda must be finite and > 0")
    rng = np.random.default_rng(seed)
    a = scale * rng.weibull(shape, size=int(n))
    # a Weibull draw can be exactly 0 with probability ~1e-16 per bubble; such
    # a bubble would be removed at once anyway, so redraw it
    while np.any(a <= 0):
        bad = a <= 0
        a[bad] = scale * rng.weibull(shape, size=int(bad.sum()))
    return a


def morton_order(frac: np.ndarray, dim: int, bits: int = 10) -> np.ndarray:
    """Permutation sorting fractional coordinates along a Z-order curve.

    Numbering bubbles this way puts spatial neighbours close in memory, which
    keeps the pair loops cache-friendly for large N.
    """
    grid = np.clip((frac[:, :dim] % 1.0 * (1 << bits)).astype(np.uint64), 0, (1 << bits) - 1)
    code = np.zeros(len(frac), dtype=np.uint64)
    for b in range(bits):
        for k in range(dim):
            code |= ((grid[:, k] >> np.uint64(b)) & np.uint64(1)) << np.uint64(dim * b + k)
    return np.argsort(code, kind="stable")


def random_foam(
    n: int,
    phi: float = 0.75,
    dim: int = 3,
    shape: float = DEFAULT_SHAPE,
    scale: float = DEFAULT_SCALE,
    seed: int | None = None,
    radii: np.ndarray | None = None,
    spatial_sort: bool = True,
) -> Atoms:
    """A periodic foam of ``n`` bubbles at uniformly random positions (not relaxed).

    Parameters
    ----------
    n : int
        Number of bubbles (ignored when ``radii`` is given).
    phi : float
        Packing fraction, sum of bubble volumes (areas) over box volume (area).
    dim : int
        3 (cubic box, pbc all True) or 2 (square box in the xy plane, z = 0,
        nominal third cell vector of length 1, pbc = (True, True, False)).
    shape, scale : float
        Weibull shape k and scale lambda of the radii (SPEC section 6).
    seed : int or None
        Seeds the radii (unless given) and the positions.
    radii : array or None
        Use these radii instead of drawing them: the paper keeps the same
        radii for every xi of a study and varies only the positions.
    spatial_sort : bool
        Number the bubbles along a Z-order curve (ids follow the numbering).

    Returns
    -------
    ase.Atoms
        Radii in ``arrays['radii']``, persistent ids 0..n-1 in ``tags``,
        atoms of the dummy element X.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim={dim!r}: a foam is 2- or 3-dimensional")
    if not (0 < phi < 1e3 and np.isfinite(phi)):
        raise ValueError(f"phi={phi!r}: the packing fraction must be finite and > 0")
    rng = np.random.default_rng(seed)
    if radii is None:
        if int(n) < 1:
            raise ValueError(f"n={n!r}: a foam needs at least one bubble")
        radii = weibull_radii(n, shape, scale, seed=rng.integers(2**63))
    else:
        radii = np.array(radii, dtype=np.float64)
        check_radii(radii)
    n = len(radii)
    measure = float(np.sum(sphere_volume(radii, dim))) / phi
    side = measure ** (1.0 / dim)
    cell = np.diag([side, side, side if dim == 3 else 1.0])
    box = make_box(cell, dim)
    check_minimum_image(radii, box)
    frac = rng.random((n, 3))
    if dim == 2:
        frac[:, 2] = 0.0
    if spatial_sort:
        order = morton_order(frac, dim)
        frac = frac[order]
        radii = radii[order]
    pos = frac @ cell
    atoms = Atoms(
        symbols=["X"] * n,
        positions=pos,
        cell=cell,
        pbc=(True, True, dim == 3),
        tags=np.arange(n),
    )
    atoms.set_array(RADII, radii)
    return atoms


def foam_from_positions(
    positions: np.ndarray, radii: np.ndarray, cell: np.ndarray, dim: int = 3, ids: np.ndarray | None = None
) -> Atoms:
    """Wrap arrays from another code into a foam Atoms (validated)."""
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3):
        raise FoamInputError(f"positions must have shape (N, 2) or (N, 3), got {positions.shape}")
    if positions.shape[1] == 2:
        positions = np.column_stack([positions, np.zeros(len(positions))])
    if radii.shape != (len(positions),):
        raise FoamInputError(f"radii shape {radii.shape} does not match {len(positions)} positions")
    check_radii(radii)
    cell = np.asarray(cell, dtype=np.float64)
    if cell.shape == (dim,) or cell.shape == (3,):
        lengths = list(cell) + [1.0] * (3 - len(cell))
        cell = np.diag(lengths)
    make_box(cell, dim)
    atoms = Atoms(
        symbols=["X"] * len(radii),
        positions=positions,
        cell=cell,
        pbc=(True, True, dim == 3),
        tags=np.arange(len(radii)) if ids is None else np.asarray(ids),
    )
    atoms.set_array(RADII, radii)
    return atoms
