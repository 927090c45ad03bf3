"""Boxes, dimension, minimum image and bubble volumes.

A foam lives in a periodic box. ``ase_foam`` reads everything it needs from an
:class:`ase.Atoms`:

* the dimension ``d`` from ``pbc``: ``(True, True, True)`` is a 3D foam,
  ``(True, True, False)`` a 2D foam whose bubbles lie in the xy plane (all z
  equal; the third cell vector is nominal and only makes ASE happy);
* the box from ``cell``. Orthorhombic boxes take a fast path; a general
  (triclinic) cell is accepted by the Calculator, so that ASE's strain-based
  tools (``calculate_numerical_stress``, cell filters) work, as long as it is
  not so skewed that the minimum-image convention breaks;
* the radii ``a_i`` from ``atoms.arrays['radii']``.

The "measure" of the box is its volume in 3D and its area ``|a x b|`` in 2D;
every per-volume quantity of a 2D foam (stress, packing fraction) is per area.

Positions are never wrapped here: minimum-image differences make unwrapped
coordinates as good as wrapped ones for forces and much better for
displacements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ase import Atoms

RADII = "radii"
"""The one name of the per-bubble radius array, in ``atoms.arrays``."""


class FoamInputError(ValueError):
    """A foam (atoms, radii or cell) the package cannot simulate correctly."""


class MinimumImageError(FoamInputError):
    """Two bubbles are large enough to touch through two periodic images."""


@dataclass(frozen=True)
class Box:
    """A periodic simulation box in the form the kernels use.

    Attributes
    ----------
    H : (3, 3) float array
        Cell matrix, rows are the cell vectors (as ``atoms.cell``).
    Hinv : (3, 3) float array
        Its inverse, so that fractional coordinates are ``r @ Hinv``.
    dim : int
        2 or 3.
    ortho : bool
        True when ``H`` is diagonal (the fast path).
    heights : (3,) float array
        Perpendicular distances between opposite faces; in 2D the third is
        ``inf``. Minimum image holds for pairs closer than ``min(heights)/2``.
    measure : float
        Box volume (3D) or area (2D).
    """

    H: np.ndarray
    Hinv: np.ndarray
    dim: int
    ortho: bool
    heights: np.ndarray
    measure: float

    @property
    def lengths(self) -> np.ndarray:
        """Lengths of the cell vectors."""
        return np.linalg.norm(self.H, axis=1)

    @property
    def min_height(self) -> float:
        return float(np.min(self.heights[: self.dim]))


def dimension_of(atoms: Atoms) -> int:
    """Foam dimension from ``atoms.pbc``: 3 for (T, T, T), 2 for (T, T, F)."""
    pbc = tuple(bool(p) for p in atoms.pbc)
    if pbc == (True, True, True):
        return 3
    if pbc == (True, True, False):
        return 2
    raise FoamInputError(
        f"pbc={pbc} is not a foam box: use pbc=(True, True, True) for a 3D foam "
        "or pbc=(True, True, False) for a 2D foam in the xy plane"
    )


def make_box(cell: np.ndarray, dim: int) -> Box:
    """Validate a cell for a ``dim``-dimensional periodic foam and build a :class:`Box`."""
    H = np.array(cell, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(H)):
        raise FoamInputError(f"cell has non-finite entries: {H.tolist()}")
    if dim == 2:
        # The z parts of a 2D cell do not matter; tiny ones (ASE's strain
        # derivatives) are projected out, real ones are refused.
        scale = float(np.abs(H[:2, :2]).max())
        if np.any(np.abs(H[:2, 2]) > 1e-3 * scale) or np.any(np.abs(H[2, :2]) > 1e-3 * scale):
            raise FoamInputError(
                "a 2D foam needs its first two cell vectors in the xy plane and the "
                f"third along z; got cell={H.tolist()}. With an ASE cell filter, keep z out of the strain: "
                "FrechetCellFilter(atoms, mask=[1, 1, 0, 0, 0, 1]) (xx, yy, zz, yz, xz, xy)"
            )
        H[:2, 2] = 0.0
        H[2, :2] = 0.0
        if H[2, 2] <= 0.0:
            raise FoamInputError(
                "a 2D foam still needs a nominal third cell vector (0, 0, Lz) with "
                f"Lz > 0 (ase_foam uses Lz = 1); got {H[2].tolist()}"
            )
    det = float(np.linalg.det(H))
    if not det > 0.0:
        raise FoamInputError(
            f"cell has volume {det:g}: a foam box needs three independent, right-handed cell vectors of positive volume"
        )
    Hinv = np.linalg.inv(H)
    # Perpendicular height along k is 1/|column k of Hinv|.
    heights = 1.0 / np.linalg.norm(Hinv, axis=0)
    if dim == 2:
        heights = heights.copy()
        heights[2] = np.inf
        measure = float(abs(np.cross(H[0], H[1])[2]))
    else:
        measure = det
    offdiag = H - np.diag(np.diag(H))
    ortho = bool(np.all(offdiag == 0.0))
    if not ortho:
        # Fractional rounding finds the nearest image only for mildly skewed
        # cells; beyond ~30 degrees of shear it silently misses contacts.
        cos = []
        for i, j in ((0, 1), (0, 2), (1, 2))[: 1 if dim == 2 else 3]:
            cos.append(abs(H[i] @ H[j]) / (np.linalg.norm(H[i]) * np.linalg.norm(H[j])))
        if max(cos) > 0.5:
            raise FoamInputError(
                f"cell is too skewed (|cos angle| = {max(cos):.3f} > 0.5) for the "
                "minimum-image convention; reduce it first with "
                "ase.geometry.minkowski_reduce or use an orthorhombic box"
            )
    return Box(H=H, Hinv=Hinv, dim=dim, ortho=ortho, heights=heights, measure=measure)


def box_of(atoms: Atoms, orthorhombic: bool = False) -> Box:
    """The :class:`Box` of ``atoms``; ``orthorhombic=True`` refuses tilted cells."""
    box = make_box(atoms.cell.array, dimension_of(atoms))
    if orthorhombic and not box.ortho:
        raise FoamInputError(
            f"this operation needs an orthorhombic cell (a diagonal cell matrix); got {box.H.tolist()}"
        )
    return box


def sphere_volume(radii: np.ndarray | float, dim: int) -> np.ndarray | float:
    """Bubble volume: 4/3 pi a^3 in 3D, pi a^2 (area) in 2D."""
    a = np.asarray(radii, dtype=np.float64)
    return (4.0 / 3.0) * np.pi * a**3 if dim == 3 else np.pi * a**2


def radius_from_volume(volumes: np.ndarray | float, dim: int) -> np.ndarray | float:
    """Inverse of :func:`sphere_volume` (negative volumes give radius 0)."""
    v = np.maximum(np.asarray(volumes, dtype=np.float64), 0.0)
    return np.cbrt(v * (3.0 / (4.0 * np.pi))) if dim == 3 else np.sqrt(v / np.pi)


def packing_fraction(atoms: Atoms) -> float:
    """phi = sum of bubble volumes (areas in 2D) / box volume (area)."""
    box = box_of(atoms)
    return float(np.sum(sphere_volume(get_radii(atoms), box.dim)) / box.measure)


# Where radii can arrive from outside ase_foam: ``info['radii']`` is where ase_foam's
# .traj frames keep them (ASE's Trajectory drops custom per-atom arrays), so plain
# ``ase.io.read`` / ``ase gui`` put them there; ``arrays['radius']`` is the extended-XYZ
# column that ase_foam and OVITO write.
RADIUS_COLUMN = "radius"

NO_RADII_ADVICE = (
    "read foam files with ase_foam.io.read / ase_foam.io.iread (they restore arrays['radii'] and the ids), "
    "or set atoms.set_array('radii', a) (shape (N,), all > 0), or build with ase_foam.random_foam. "
    "Files written by ASE's own writers (ase.md / ase.optimize with trajectory='x.traj') hold no radii: "
    "pass trajectory=ase_foam.io.Trajectory('x.traj', 'w'), or read them with ase_foam.io.read(path, radii=a)"
)


def adopt_radii(atoms: Atoms) -> bool:
    """Move radii found in ``info['radii']`` or ``arrays['radius']`` into ``arrays['radii']``.

    ``ase.io.read`` of an ase_foam .traj leaves the radii in ``info``, where
    ASE does not keep them aligned with the atoms (slicing, deleting or
    sorting atoms leaves ``info`` untouched); ``arrays`` is where ASE does.
    Moving them (not copying) leaves one authoritative place. Returns True
    when ``arrays['radii']`` is present afterwards.

    Raises
    ------
    FoamInputError
        When ``info['radii']`` does not hold one radius per atom (the atoms
        were sliced or deleted after a plain ``ase.io.read``).
    """
    if RADII in atoms.arrays:
        return True
    info_radii = atoms.info.get(RADII)
    if info_radii is not None:
        a = np.asarray(info_radii, dtype=np.float64)
        if a.shape != (len(atoms),):
            raise FoamInputError(
                f"atoms.info['radii'] holds {a.size} radii but the atoms has {len(atoms)} bubbles: the atoms were "
                "sliced or deleted after a plain ase.io.read, which leaves info behind. Read with "
                "ase_foam.io.read (radii in arrays['radii'], which ASE keeps aligned), then slice"
            )
        atoms.set_array(RADII, a.copy())
        del atoms.info[RADII]
        atoms.info.pop("ase_foam_format", None)
        return True
    if RADIUS_COLUMN in atoms.arrays:
        a = np.asarray(atoms.arrays[RADIUS_COLUMN], dtype=np.float64).reshape(len(atoms))
        atoms.set_array(RADII, a.copy())
        del atoms.arrays[RADIUS_COLUMN]
        return True
    return False


def get_radii(atoms: Atoms) -> np.ndarray:
    """Validated radii of ``atoms`` (float64 view of ``atoms.arrays['radii']``).

    Radii left by a plain ``ase.io.read`` in ``info['radii']``, or in an
    extended-XYZ ``radius`` column, are adopted first (:func:`adopt_radii`).
    """
    if not adopt_radii(atoms):
        raise FoamInputError("atoms has no bubble radii: " + NO_RADII_ADVICE)
    a = atoms.arrays[RADII]
    if a.shape != (len(atoms),):
        raise FoamInputError(
            f"atoms.arrays['radii'] has shape {a.shape}; it must be ({len(atoms)},), one radius per bubble"
        )
    if not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
        raise FoamInputError(f"radii must be real numbers, got dtype {a.dtype}")
    check_radii(a)
    return np.ascontiguousarray(a, dtype=np.float64)


def check_radii(a: np.ndarray) -> None:
    """Raise :class:`FoamInputError` naming the first bad radius."""
    if a.size == 0:
        return
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FoamInputError(f"radius of bubble {i} is {a[i]}: radii must be finite and > 0")
    bad = a <= 0
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FoamInputError(f"radius of bubble {i} is {a[i]:g}: radii must be > 0")


def check_positions(pos: np.ndarray, dim: int, radii: np.ndarray | None = None) -> None:
    """Raise :class:`FoamInputError` for non-finite positions or 2D foams off-plane.

    A 2D foam ignores z; offsets in z up to 1e-3 of the mean radius (round-off,
    ASE's finite-difference displacements) are tolerated, larger ones mean the
    atoms are not a 2D foam and are refused.
    """
    if not np.isfinite(pos).all():  # one pass; the culprit is looked for only when there is one
        i = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
        raise FoamInputError(f"position of bubble {i} is {pos[i].tolist()}: must be finite")
    if dim == 2 and len(pos):
        spread = float(np.ptp(pos[:, 2]))
        tol = 1e-3 * (float(np.mean(radii)) if radii is not None and len(radii) else 1.0)
        if spread > tol:
            i = int(np.argmax(np.abs(pos[:, 2] - pos[0, 2])))
            raise FoamInputError(
                f"2D foam (pbc=(T, T, F)) has bubbles off the plane: z[0] = {pos[0, 2]:g}, "
                f"z[{i}] = {pos[i, 2]:g} (spread {spread:.3g} > {tol:.3g}); put all bubbles "
                "at the same z, or use pbc=True for a 3D foam"
            )


def refuse_constraints(atoms, who: str) -> None:
    """A clear error instead of silently ignoring ASE constraints in a loop that cannot apply them."""
    if atoms.constraints:
        names = ", ".join(type(c).__name__ for c in atoms.constraints)
        raise FoamInputError(
            f"{who} cannot apply ASE constraints ({names}): it would move constrained bubbles. Remove them with "
            "atoms.set_constraint(), or relax constrained foams with ase_foam.optimize.FIRE, which honours them"
        )


# How a run ends as bubbles grow (SPEC 3): "contacts", the paper's rule, when a pair
# overlaps through two periodic images at once; "radii", the strict earlier rule,
# as soon as the two largest radii reach half the box height.
STOP_RULES = ("contacts", "radii")
STOP_REASON = {"contacts": "multiple_contacts", "radii": "spanning"}


# Why a run stopped, in words for the log and the screen (keys: the dynamics' stop_reason).
STOP_MEANING = {
    "multiple_contacts": "two bubbles overlap through two periodic images at once, where the paper ends its runs; "
    "a larger foam (more bubbles) runs longer",
    "spanning": "the two largest bubbles reached half the box height (stop_rule='radii'); "
    "a larger foam runs longer, stop_rule='contacts' (the paper's rule) somewhat longer",
    "too_few": "fewer bubbles are left than min_bubbles",
    "diverged": "the integration diverged: use a smaller dt or an implicit integrator",
    "solver": "an implicit solve failed: use a smaller step",
    "dt_underflow": "the adaptive step size underflowed: loosen rtol or check the foam for extreme overlaps",
}


def stop_line(reason: str, time: float, n_bubbles: int) -> str:
    """The one log line that says why a run stopped (starts with '#', so log parsers skip it)."""
    return f"# stopped at t = {time:.6g} with N = {n_bubbles}: {reason} ({STOP_MEANING.get(reason, 'see the error')})\n"


class StopReason:
    """``stop_reason``: why a run stopped (None while it runs); the first reason set writes :func:`stop_line`.

    Mixed into the dynamics classes; each says where its log goes by
    ``_write_stop_line(text)`` and what its time and size are by
    ``_stop_time()`` and ``_stop_size()``.
    """

    @property
    def stop_reason(self) -> str | None:
        return getattr(self, "_stop_reason", None)

    @stop_reason.setter
    def stop_reason(self, reason: str | None) -> None:
        first = reason is not None and getattr(self, "_stop_reason", None) is None
        self._stop_reason = reason
        if first:
            self._write_stop_line(stop_line(reason, self._stop_time(), self._stop_size()))

    def _write_stop_line(self, text: str) -> None:  # pragma: no cover - every user overrides it
        raise NotImplementedError


def check_stop_rule(rule: str) -> str:
    if rule not in STOP_RULES:
        raise ValueError(f"stop_rule={rule!r}: choose one of {STOP_RULES}")
    return rule


def check_minimum_image(
    radii: np.ndarray, box: Box, flat_hint: bool = False, positions: np.ndarray | None = None
) -> None:
    """Refuse foams that the minimum-image convention cannot represent.

    A pair can overlap through two periodic images only if a_i + a_j >= half
    the smallest box height. Without ``positions`` such radii are refused
    outright (the strict, position-free rule). With ``positions`` the actual
    contacts are counted: a foam is refused only when some pair overlaps
    through two images at once (or a bubble overlaps itself), which is where
    the paper ends its runs; until then every contact is the minimum image and
    the kernels are exact.
    """
    if len(radii) < 2:
        if len(radii) == 1 and 2 * radii[0] >= box.min_height / 2:
            raise MinimumImageError(
                f"a single bubble of radius {radii[0]:g} overlaps its own periodic image "
                f"(box height {box.min_height:g})"
            )
        return
    top2 = np.partition(radii, len(radii) - 2)[-2:]
    pair = float(top2.sum())
    limit = box.min_height / 2
    if pair >= limit and flat_hint:
        raise MinimumImageError(
            f"the box is only {box.min_height:.4g} high but bubbles have a_i + a_j up to {pair:.4g}, and every "
            "bubble has the same z: is this a 2D foam? Use pbc=(True, True, False) for a foam in the xy plane"
        )
    if pair < limit:
        return
    n = len(radii)
    need = int(np.ceil(n * (pair / limit) ** box.dim * 1.05))
    advice = f"Use a larger box: about N >= {need} bubbles at this size distribution"
    if positions is not None:
        from .neighbors import max_image_contacts

        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if max_image_contacts(pos, radii, box.H, box.Hinv, box.ortho, box.dim, limit, float(top2.max())) < 2:
            return
        raise MinimumImageError(
            "two bubbles overlap through two periodic images at once (multiple contacts, where the paper "
            f"ends its runs; a_i + a_j up to {pair:.4g} against half the box height {limit:.4g}). " + advice
        )
    i, j = np.argsort(radii)[-2:]
    raise MinimumImageError(
        f"bubbles {j} and {i} have a_i + a_j = {pair:.4g} >= half the box height "
        f"({limit:.4g}); they can touch through two periodic images, which the "
        f"minimum-image convention cannot handle. {advice}"
    )
