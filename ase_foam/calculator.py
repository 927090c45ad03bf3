"""ASE Calculator for the polydisperse harmonic bubble model.

A thin adapter: it validates the Atoms, keeps a buffered neighbour list alive
between calls and hands plain arrays to the numba loops of
:mod:`ase_foam.kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from statistics import median
from time import perf_counter

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.calculators.calculator import Calculator, PropertyNotImplementedError, all_changes

from . import kernels
from .build import morton_order
from .geometry import (
    RADII,
    Box,
    FoamInputError,
    adopt_radii,
    check_minimum_image,
    check_positions,
    dimension_of,
    get_radii,
    make_box,
)
from .neighbors import _MOVED_FIELDS, VerletList, n_blocks, put_rows, rows_are_copy, same_array, take_rows
from .threads import check_threads, using_threads


class CoincidentBubblesError(FoamInputError):
    """Two overlapping bubbles sit at exactly the same position (no force direction)."""


@dataclass
class FoamState:
    """Validated arrays of one configuration, as the kernels take them."""

    positions: np.ndarray
    radii: np.ndarray
    box: Box

    @property
    def n(self) -> int:
        return len(self.radii)


def l2_cache_bytes(default: int = 1 << 20, cache_dir: str | Path = "/sys/devices/system/cpu/cpu0/cache") -> int:
    """One core's L2 cache in bytes, read from Linux's sysfs (``default`` where it cannot be read)."""
    units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    try:
        for index in sorted(Path(cache_dir).glob("index*")):
            if (index / "level").read_text().strip() == "2" and (index / "type").read_text().strip() != "Instruction":
                size = (index / "size").read_text().strip()
                return int(size[:-1]) * units[size[-1]] if size[-1] in units else int(size)
    except (OSError, ValueError):
        pass
    return default


# Input order: a foam whose consecutive bubbles are far apart (a file from another code,
# positions drawn by the user) scatters the pair loop's memory accesses. Where the pair loop's
# state (~80 B per bubble: positions, radii, forces, the list) outgrows one core's L2, such
# input is computed in Z-order. Measured: with a 512 KB L2 (AMD EPYC), at N = 1e4 scattered
# input cost get_forces 1.26-1.28x, sorted 1.06x; with the larger L2 of an Intel Xeon it cost
# 1.06x at N = 1e4, less than the permutation then did (docs/benchmarks.md).
STATE_BYTES_PER_BUBBLE = 80
SORT_MIN_BUBBLES = max(4096, l2_cache_bytes() // STATE_BYTES_PER_BUBBLE)
SORT_SPREAD = 8.0  # median distance of consecutive bubbles, in mean radii, beyond which to sort
# A run that owns its foam (the ripening dynamics, quasistatic and implicit ripening) sorts it once, at no
# cost per step, and its loop's state is larger: positions, steps, forces and the list's reference (4 x 24 B),
# radii, volumes, 1/a, fluxes, radii before the step and at the reference (6 x 8 B), the list (~26 B), ~170 B.
# Measured on the Zen 5 (1 MB L2), Euler steps on a shuffled foam against the same foam in Z-order: 1.06x
# kept, 1.01-1.02x sorted at N = 5e3-1e4, below the calculator's threshold of 13,107 there (1.02x and 0.99x at 2e3).
OWNED_STATE_BYTES_PER_BUBBLE = 170
OWNED_SORT_MIN_BUBBLES = max(2048, l2_cache_bytes() // OWNED_STATE_BYTES_PER_BUBBLE)


def scattered_order(st: FoamState, min_bubbles: int | None = None) -> bool:
    """Whether the bubbles' order is spatially scattered: the median distance between consecutive ones > SORT_SPREAD <a>.

    Foams of fewer than ``min_bubbles`` (default :data:`SORT_MIN_BUBBLES`) count as ordered.
    """
    if st.n < (SORT_MIN_BUBBLES if min_bubbles is None else min_bubbles):
        return False
    d = np.diff(st.positions, axis=0) @ st.box.Hinv
    d -= np.rint(d)
    gap = np.linalg.norm(d @ st.box.H, axis=1)
    return bool(np.median(gap) > SORT_SPREAD * float(st.radii.mean()))


def z_order_in_place(atoms: Atoms) -> bool:
    """Put a foam in scattered order (:func:`scattered_order`, from :data:`OWNED_SORT_MIN_BUBBLES` bubbles on)
    in Z-order, in place; True if it was.

    For a run that owns its foam (the ripening dynamics, which also drops
    vanished bubbles from it): its pair loops then read and write memory
    locally, 1.3-2x faster than on scattered input at N = 1e4-1e5
    (docs/benchmarks.md). A foam without ids gets them first, in its own
    order (``tags = 0, 1, ...``), and every per-bubble array, ids included,
    goes with its bubble; ``info['volumes']`` too.
    """
    st = foam_state(atoms)
    if not scattered_order(st, OWNED_SORT_MIN_BUBBLES):
        return False
    order = morton_order(st.positions @ st.box.Hinv, st.box.dim)
    tags = atoms.get_tags()
    if np.all(tags == tags[0]):
        atoms.set_tags(np.arange(len(atoms)))
    for name in list(atoms.arrays):
        atoms.arrays[name] = atoms.arrays[name][order]
    volumes = atoms.info.get("volumes")
    if volumes is not None and len(volumes) == len(order):
        atoms.info["volumes"] = np.asarray(volumes)[order]
    return True


_BOX_CACHE: dict[tuple[bytes, int], Box] = {}


def cached_box(cell: np.ndarray, dim: int) -> Box:
    """:func:`make_box` memoised on the exact cell (validation and inverses once per cell)."""
    key = (np.ascontiguousarray(cell, dtype=np.float64).tobytes(), dim)
    box = _BOX_CACHE.get(key)
    if box is None:
        box = make_box(cell, dim)
        if len(_BOX_CACHE) > 64:
            _BOX_CACHE.clear()
        _BOX_CACHE[key] = box
    return box


def foam_state(atoms: Atoms) -> FoamState:
    """Validate ``atoms`` as a foam and return its arrays (no copies where avoidable)."""
    dim = dimension_of(atoms)
    box = cached_box(atoms.cell.array, dim)
    radii = get_radii(atoms)
    pos = np.ascontiguousarray(atoms.positions, dtype=np.float64)
    check_positions(pos, dim, radii)
    if dim == 2:
        pos = pos.copy()
        pos[:, 2] = 0.0  # a 2D foam has no z: distances are in-plane
    flat = dim == 3 and len(pos) > 1 and float(np.ptp(pos[:, 2])) == 0.0
    check_minimum_image(radii, box, flat_hint=flat, positions=pos)
    return FoamState(pos, radii, box)


def _unsorted(order: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Per-bubble values computed in ``order`` (internal -> user index), in the user's order."""
    if len(values) == 0:
        return values
    out = np.empty_like(values)
    put_rows(values.reshape(len(values), -1), order, out.reshape(len(values), -1))
    return out


@dataclass
class _PositionsCall:
    """What a call in which only positions moved needs, left by the last full calculation.

    ``radii``, ``nl`` and ``work`` are in the kernels' row order, ``order``
    maps a row to the user's index (empty: the same order), ``work`` holds the
    kernels' positions (empty: they read the calculator's copy ``snap``).
    """

    snap: Atoms
    box: Box
    radii: np.ndarray
    nl: VerletList
    order: np.ndarray
    work: np.ndarray
    z_tol: float
    row_forces: np.ndarray  # the kernel's forces in row order, when that is not the user's
    epsilon: float
    threads: int | None
    excursion: float = np.inf  # the list's excursion at snap, or a bound on it (inf: unknown)
    step_bound: float = np.inf  # the last call's bound on twice its largest step (inf: unknown)

    def __post_init__(self) -> None:
        self.rows_are_copy = rows_are_copy(self.order, self.box.dim)  # the pass's own rule
        # what each call compares with, read once from the copy (which only a full calculation refills, and
        # that makes a new _PositionsCall): a few hundred ns of a call at N = 1e3, where the budget is ~6 us
        self.positions_shape = self.snap.arrays["positions"].shape
        self.radii_shape = self.radii.shape
        self.numbers_dtype = self.snap.arrays["numbers"].dtype
        self.cell_bytes = self.snap.cell.array.tobytes()
        self.pbc_bytes = self.snap.pbc.tobytes()
        # the only calls in which the speculative loop differs from the pass then the loop
        self.blocks = n_blocks(len(self.radii))
        self.speculates = self.blocks > 1 and len(self.work) == 0


class _Race:
    """Picks the faster of two ways to the same result, bit for bit, by timing them on alternate calls.

    The force loop that makes the positions pass as it goes (``speculate`` in
    :func:`ase_foam.kernels.moved_energy_forces`) took ``get_forces`` at N =
    1e5 from 1.33x to 1.15x the loop alone on an Intel Xeon, and cost 5-20%
    on an AMD Zen 5, the pass first then the loop being faster there (both in
    ASE's FIRE, measured): which wins depends on the caches and on what the
    caller does between calls, so it is timed where it runs. Only calls whose
    result stood are timed (a rebuild is no one's cost).
    """

    def __init__(self, rounds: int = 5):
        self.rounds = rounds
        self.times: dict[bool, list[float]] = {True: [], False: []}
        self.choice: bool | None = None

    def next_way(self) -> bool:
        """The way to time next: each in turn, the speculative one first."""
        return len(self.times[True]) <= len(self.times[False])

    def record(self, way: bool, seconds: float) -> None:
        self.times[way].append(seconds)
        if min(len(t) for t in self.times.values()) >= self.rounds:
            self.choice = median(self.times[True]) < median(self.times[False])


# the properties of one energy + forces pass, which a call that moved positions only computes directly
_PASS_PROPERTIES = frozenset(("energy", "free_energy", "forces"))
_FLOAT64 = np.dtype(np.float64)


def raise_if_coincident(status: np.ndarray, positions: np.ndarray) -> None:
    if status[0] >= 0:
        i, j = int(status[0]), int(status[1])
        raise CoincidentBubblesError(
            f"bubbles {i} and {j} overlap with coincident centres at {positions[i].tolist()}: "
            "the contact force has no direction. Displace one of them (e.g. atoms.rattle)"
        )


class BubbleCalculator(Calculator):
    """Polydisperse harmonic bubble model (Durian's bubble model).

    Pair energy ``V = (epsilon/2) (1 - r/(a_i + a_j))^2`` for overlapping
    bubbles, zero otherwise. Radii come from ``atoms.arrays['radii']``; a
    change of radii alone triggers a recomputation. Frames opened with plain
    ``ase.io.read`` (radii in ``info['radii']``) or from an extended-XYZ
    ``radius`` column work too: their radii are moved into
    ``arrays['radii']`` when the calculator is attached.

    Properties (ASE conventions):

    ``energy``, ``free_energy``
        Total energy U (units of epsilon); ``free_energy`` equals ``energy``.
    ``energies``
        Per-bubble energy, half of each pair energy to each partner.
    ``forces``
        (N, 3); zero along z for a 2D foam.
    ``stress``
        ASE's ``(1/V) dU/d(strain)`` in Voigt order (xx, yy, zz, yz, xz, xy),
        ``= -(1/V) sum_pairs r_ij (x) F_ij``; compression is negative. ``V`` is
        the box volume in 3D and its area in 2D (the nominal third cell vector
        plays no part, so 2D stress is energy per area).
    ``stresses``
        (N, 6) per-bubble share with ``stresses.sum(axis=0) == stress``. The
        paper's bubble stress ``sigma_i = -1/2 sum_j r_ij (x) F_ij`` (units of
        energy) is ``V * stresses[i]``.

    Only what is asked for is computed: energy and forces share one pass;
    per-bubble energies, the global virial and per-bubble virials are added
    only when their property is requested.

    Parameters
    ----------
    epsilon : float
        Interaction energy scale eps (default 1). All energies and stresses
        scale linearly with it.
    skin : float
        Verlet buffer r_buffer as a fraction of the mean radius (default 0.3).
        Affects speed only, never results.
    cell_size : float or None
        Cell side l_c of the cell list (length units); None uses 5 mean radii
        (see :class:`ase_foam.neighbors.VerletList`). Affects speed only:
        results are bit-identical for any cell size.
    threads : int or None
        Threads of the force loops (default None: what numba is given). Affects
        speed only: results are bit-identical for any count (:mod:`ase_foam.threads`).
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces", "stress", "stresses"]
    default_parameters = {"epsilon": 1.0, "skin": 0.3, "cell_size": None, "threads": None}
    nolabel = True

    def __init__(
        self,
        epsilon: float = 1.0,
        skin: float = 0.3,
        cell_size: float | None = None,
        threads: int | None = None,
        **kwargs,
    ):
        Calculator.__init__(self, epsilon=epsilon, skin=skin, cell_size=cell_size, threads=threads, **kwargs)
        self._check_parameters()
        self.nl = VerletList(self.parameters["skin"], self.parameters["cell_size"])
        self._zorder: np.ndarray | None = None  # internal -> user index while scattered input is sorted
        self._nl_z = VerletList(self.parameters["skin"], self.parameters["cell_size"])  # its list, in Z-order
        self._scattered = False
        self._moved: _PositionsCall | None = None  # set by a full calculation that a positions-only call can follow
        self._moved_res = np.empty(_MOVED_FIELDS)
        self._moved_status = np.empty(2, dtype=np.int64)
        self.n_kernel_calls = 0
        self._speculation: dict[int, _Race] = {}  # per number of row blocks: the machine's choice, kept

    def _check_parameters(self) -> None:
        eps = self.parameters["epsilon"]
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"epsilon={eps!r}: the interaction energy scale must be finite and > 0")
        check_threads(self.parameters.get("threads"))

    def set(self, **kwargs):
        changed = Calculator.set(self, **kwargs)
        self._check_parameters()
        if "skin" in changed or "cell_size" in changed:
            self.nl = VerletList(self.parameters["skin"], self.parameters["cell_size"])
            self._nl_z = VerletList(self.parameters["skin"], self.parameters["cell_size"])
            self._zorder = None
        return changed

    def set_atoms(self, atoms: Atoms) -> None:
        """Called by ASE on ``atoms.calc = calc``: adopt radii a plain ``ase.io.read`` left in ``info``.

        Done at attach time, before the user can slice or sort the atoms, so
        the radii move with them from then on (see :func:`ase_foam.geometry.adopt_radii`).
        """
        adopt_radii(atoms)

    # ASE compares positions, numbers, cell, pbc, charges and magmoms (with
    # np.allclose, a large part of a small system's call time) but not the
    # radii. Exact comparison is both faster and never misses a change.
    def check_state(self, atoms: Atoms, tol: float = 1e-15) -> list[str]:
        old = self.atoms
        if old is None:
            return ["positions", "numbers", "cell", "pbc", "radii"]
        changes = []
        if not same_array(old.positions, atoms.positions):
            changes.append("positions")
        if not same_array(old.numbers, atoms.numbers):
            changes.append("numbers")
        if not same_array(old.cell.array, atoms.cell.array):
            changes.append("cell")
        if not same_array(old.pbc, atoms.pbc):
            changes.append("pbc")
        a_old = old.arrays.get(RADII)
        a_new = atoms.arrays.get(RADII)
        if a_old is None or a_new is None or not same_array(a_old, a_new):
            changes.append("radii")
        return changes

    # ------------------------------------------------------------------ core
    def state(self, atoms: Atoms | None = None) -> FoamState:
        """Validated arrays of ``atoms`` with the neighbour list brought up to date."""
        atoms = self._atoms_or_last(atoms)
        st = foam_state(atoms)
        self.nl.update(st.positions, st.radii, st.box)
        return st

    def _atoms_or_last(self, atoms: Atoms | None) -> Atoms:
        if atoms is None:
            atoms = self.atoms
        if atoms is None:
            raise ValueError("no atoms: pass atoms or attach this calculator and compute first")
        return atoms

    def _snapshot(self, atoms: Atoms, system_changes=all_changes) -> Atoms:
        """The calculator's copy of ``atoms`` (ASE's contract), refilled in place when it can be.

        ``Calculator.calculate`` makes a new ``atoms.copy()`` on every call, and
        building an Atoms object costs more than the pair loop at N = 1000. When
        the previous copy has the same arrays (names, shapes, dtypes) and no
        constraints, its arrays, cell and pbc are overwritten instead: the same
        values, without the object. (A reference to ``calc.atoms`` taken earlier
        therefore follows the calculator's copy, as it would not in ASE; after
        positions-only calls on a sorted 3D foam, from the next read of
        ``calc.atoms`` on, see :attr:`atoms`.)
        """
        snap = self.atoms if self.atoms is not None else getattr(self, "_spare", None)
        if (
            snap is None
            or snap is atoms
            or atoms.constraints
            or snap.arrays.keys() != atoms.arrays.keys()
            or any(snap.arrays[k].shape != v.shape or snap.arrays[k].dtype != v.dtype for k, v in atoms.arrays.items())
        ):
            return atoms.copy()
        if set(system_changes) <= {"positions"}:
            # only the positions moved (check_state compared numbers, radii, cell and pbc): the
            # arrays the model reads are current; this is the common call of an optimiser or a dynamics
            np.copyto(snap.positions, atoms.positions)
            snap.info = dict(atoms.info)
            return snap
        for k, v in atoms.arrays.items():
            np.copyto(snap.arrays[k], v)
        snap.cell.array[:] = atoms.cell.array
        snap.pbc[:] = atoms.pbc
        snap.info = dict(atoms.info)
        return snap

    def _state_for(self, system_changes) -> FoamState:
        """The validated state of ``self.atoms``; after a move of positions only, only positions are checked.

        ASE's ``get_property`` names what changed since the last call
        (:meth:`check_state`). Radii, cell and pbc unchanged since a full
        validation need not be validated again; positions are (finite, in the
        plane of a 2D foam, and the two-image rule where the two largest
        bubbles allow it).
        """
        atoms = self.atoms
        cached = getattr(self, "_validated", None)
        radii = atoms.arrays.get(RADII)
        # what was validated is compared with what is here, not taken from system_changes alone: a
        # dynamics may hand the calculator its own up-to-date copy (new cell, new radii) as unchanged
        if (
            cached is None
            or set(system_changes) - {"positions"}
            or cached[0] != len(atoms)
            or not same_array(cached[3], atoms.cell.array)
            or radii is None
            or not same_array(cached[4], radii)
            or not same_array(cached[5], atoms.pbc)
        ):
            st = foam_state(atoms)
            self._scattered = scattered_order(st)
            a = st.radii
            top = float(np.sum(np.partition(a, len(a) - 2)[-2:])) if len(a) > 1 else 0.0
            # the two-image check is needed only once a_1 + a_2 reaches half the smallest box height
            two_images = top >= st.box.min_height / 2
            self._validated = (len(atoms), st.box, two_images, atoms.cell.array.copy(), a.copy(), atoms.pbc.copy())
            self._zorder = None  # new radii, cell or size: a fresh order and list
            return st
        box, two_images = cached[1], cached[2]
        pos = np.ascontiguousarray(atoms.positions, dtype=np.float64)
        check_positions(pos, box.dim, radii)
        if box.dim == 2:
            pos = pos.copy()
            pos[:, 2] = 0.0
        if two_images:
            check_minimum_image(radii, box, positions=pos)
        return FoamState(pos, np.ascontiguousarray(radii, dtype=np.float64), box)

    @property
    def atoms(self) -> Atoms | None:
        """The calculator's copy of the atoms of the last calculation (ASE's ``Calculator.atoms``).

        After a call in which only the positions of a sorted 3D foam moved,
        the positions are held in the kernels' row order alone, and this copy
        is refilled from them when it is read: the call then gathers the
        user's rows once, instead of copying them and gathering them too
        (1.21 -> 1.1x the time of the same foam in Z-order at N = 1e5).
        """
        stale = self.__dict__.get("_stale")
        if stale is not None:
            self._stale = None
            put_rows(stale.work, stale.order, stale.snap.arrays["positions"])
        return self.__dict__.get("_atoms_copy")

    @atoms.setter
    def atoms(self, value: Atoms | None) -> None:
        self._stale = None
        self._atoms_copy = value

    def reset(self):
        self._spare = self.atoms  # kept for reuse by _snapshot
        self._moved = None
        Calculator.reset(self)

    def get_property(self, name, atoms=None, allow_calculation=True):
        """ASE's ``Calculator.get_property`` (3.23-3.30), with the calculator's copy refilled in place.

        Identical in behaviour; the one difference is ``_snapshot`` instead of
        a new ``atoms.copy()`` per recalculation (the largest part of a small
        foam's call, measured in docs/benchmarks.md).
        """
        if name not in self.implemented_properties:
            raise PropertyNotImplementedError(f"{name} property not implemented")
        if atoms is not None and allow_calculation and name in _PASS_PROPERTIES and self._moved is not None:
            result = self._positions_call(name, atoms)
            if result is not None:
                return result
        if atoms is None:
            atoms = self.atoms
            system_changes = []
        else:
            system_changes = self.check_state(atoms)
            if system_changes:
                self._spare = self.atoms if self.atoms is not None else getattr(self, "_spare", None)
                self.atoms = None
                self.results = {}
        if name not in self.results:
            if not allow_calculation:
                return None
            if self.use_cache:
                self.atoms = self._snapshot(atoms, system_changes)
            self._calculate_snapped(atoms, name, system_changes)
        if name not in self.results:
            raise PropertyNotImplementedError(f"{name} not present in this calculation")
        result = self.results[name]
        if isinstance(result, np.ndarray):
            result = result.copy()
        return result

    def _positions_call(self, name: str, atoms: Atoms):
        """``get_property`` when at most the positions moved since the last calculation, in one pass.

        The general path compares positions, numbers, radii, cell and pbc with
        the calculator's copy, refills the copy, checks the positions and the
        Verlet buffer: five passes over the arrays and a dozen Python calls,
        more than the pair loop at N = 1e3. Here one numba pass
        (:func:`ase_foam.neighbors.moved_positions`) does all of them, and
        the kernel follows (in row blocks, where the last step makes a rebuild
        unlikely, the kernel makes the pass as it goes:
        :func:`ase_foam.kernels.moved_energy_forces`). Returns None, having changed nothing, where the
        call is not of this kind (other arrays, cell or pbc changed, ...); any
        doubt after the pass (a non-finite or off-plane position, a rebuild of
        a sorted list) goes down the general path with the copy refilled.
        The results are the general path's, bit for bit.
        """
        fast = self._moved
        snap = self._atoms_copy  # as it stands: the pass compares with the rows that hold it
        arrays = atoms.arrays
        new = arrays["positions"]
        r_new = arrays.get(RADII)
        if (  # dtypes by identity: numpy's float64 is one object; any other goes down the general path
            snap is not fast.snap
            or atoms is snap
            or atoms.constraints
            or arrays.keys() != snap.arrays.keys()
            or new.shape != fast.positions_shape
            or new.dtype is not _FLOAT64
            or not new.flags.c_contiguous
            or r_new is None
            or r_new.dtype is not _FLOAT64
            or r_new.shape != fast.radii_shape
            or arrays["numbers"].dtype is not fast.numbers_dtype
            or atoms.cell.array.tobytes() != fast.cell_bytes
            or atoms.pbc.tobytes() != fast.pbc_bytes
        ):
            return None
        if fast.threads is None:
            result = self._moved_pass(name, atoms, fast, snap, new, r_new)
        else:
            with using_threads(fast.threads):
                result = self._moved_pass(name, atoms, fast, snap, new, r_new)
        if result is None:
            return None
        return result.copy() if isinstance(result, np.ndarray) else result

    def _moved_pass(self, name, atoms, fast, snap, new, r_new):
        """The pass and the kernel of :meth:`_positions_call`; None where radii or numbers changed."""
        res = self._moved_res
        nl = fast.nl
        box = fast.box
        permuted = len(fast.order) > 0
        # sorted rows go to the calculator's own buffer, never handed out; the kernel sets every row
        forces = fast.row_forces if permuted else np.empty(fast.positions_shape)
        status = self._moved_status
        # the kernel before the pass's verdict, where a step like the last keeps the list valid (else it runs twice)
        speculate = fast.excursion + 2.0 * fast.step_bound < nl.r_buffer
        race = None
        if speculate and fast.speculates:
            race = self._speculation.setdefault(fast.blocks, _Race())
            speculate = race.choice
            if speculate is None:
                speculate = race.next_way()
                t0 = perf_counter()
            else:
                race = None
        energy, ran = kernels.moved_energy_forces(
            new, snap.arrays["positions"], fast.work, fast.order, fast.radii, nl.ref_positions, nl.ref_radii,
            box.dim, r_new, snap.arrays[RADII], atoms.arrays["numbers"], snap.arrays["numbers"], fast.excursion,
            nl.r_buffer, fast.z_tol, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, fast.epsilon, forces,
            status, res, speculate,
        )  # fmt: skip
        if race is not None and ran:
            race.record(speculate, perf_counter() - t0)
        changed, not_finite, z_lo, z_hi, excursion, exact, others, step_bound = res.tolist()  # floats: cheaper to test
        if fast.rows_are_copy:
            self._stale = fast  # the copy's positions are in fast.work now
        if others:  # radii or numbers changed: the general path (its check_state sees them)
            return None
        snap.info = dict(atoms.info)
        if not changed and name in self.results:
            return self.results[name]
        self.results = {}
        rebuild = bool(exact) and excursion > nl.r_buffer  # a bound (exact = 0) is below r_buffer
        fast.excursion = 0.0 if rebuild else excursion
        fast.step_bound = step_bound
        if not_finite or (box.dim == 2 and z_hi - z_lo > fast.z_tol) or (rebuild and permuted):
            # the general path with the copy as refilled: its checks name the problem, its sort is made afresh
            self._moved = None
            self._calculate_snapped(atoms, name, ["positions"])
            return self.results[name]
        if not ran:  # a rebuild first (or nothing moved, and the results were not kept)
            pos = fast.work if len(fast.work) else snap.positions
            if rebuild:
                nl.build(pos, fast.radii, box)
            status[0] = status[1] = -1
            energy = kernels.energy_forces(
                pos, fast.radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, fast.epsilon, forces, status
            )
        self.n_kernel_calls += 1
        coincident = status[0] >= 0
        if permuted:
            if coincident:
                status[:] = fast.order[status]
            forces = _unsorted(fast.order, forces)
        if coincident:
            self._moved = None
            raise_if_coincident(status, new)
        self.results = {"energy": energy, "free_energy": energy, "forces": forces}
        return self.results[name]

    def _calculate_snapped(self, atoms, name, system_changes) -> None:
        """``calculate`` for ``name``, with the calculator's copy already refilled (it is not made again)."""
        self._snapped = True
        try:
            self.calculate(atoms, [name], system_changes)
        finally:
            self._snapped = False

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        with using_threads(self.parameters.get("threads")):
            self._calculate(atoms, properties, system_changes)

    def _calculate(self, atoms, properties, system_changes) -> None:
        self._moved = None
        if atoms is not None and not (getattr(self, "_snapped", False) and self.atoms is not None):
            self.atoms = self._snapshot(atoms)
        st = self._state_for(system_changes)
        order = None
        if self._scattered:
            st, order, nl = self._in_zorder(st)
        else:
            self.nl.update(st.positions, st.radii, st.box)
            nl = self.nl
        n = st.n
        want_energies = "energies" in properties
        want_virial = "stress" in properties
        want_bubble = "stresses" in properties
        forces = np.zeros((n, 3))
        energies = np.zeros(n if want_energies else 0)
        virial = np.zeros(6)
        bubble = np.zeros((n if want_bubble else 0, 6))
        status = np.full(2, -1, dtype=np.int64)
        eps = float(self.parameters["epsilon"])
        if want_energies or want_virial or want_bubble:
            energy = kernels.pair_properties(
                st.positions,
                st.radii,
                st.box.H,
                st.box.Hinv,
                st.box.ortho,
                nl.offsets,
                nl.partners,
                eps,
                forces,
                energies,
                virial,
                bubble,
                want_energies,
                want_virial,
                want_bubble,
                status,
            )
        else:
            energy = kernels.energy_forces(
                st.positions,
                st.radii,
                st.box.H,
                st.box.Hinv,
                st.box.ortho,
                nl.offsets,
                nl.partners,
                eps,
                forces,
                status,
            )
        self.n_kernel_calls += 1
        if order is not None:  # back to the user's order
            if status[0] >= 0:
                status[:] = order[status]
            forces = _unsorted(order, forces)
            energies = _unsorted(order, energies)
            bubble = _unsorted(order, bubble)
        raise_if_coincident(status, self.atoms.positions)
        self.results["energy"] = energy
        self.results["free_energy"] = energy
        self.results["forces"] = forces
        if want_energies:
            self.results["energies"] = energies
        if want_virial:
            self.results["stress"] = -virial / st.box.measure
        if want_bubble:
            self.results["stresses"] = -bubble / st.box.measure
        self._moved = self._positions_call_state(st, order, nl)

    def _positions_call_state(self, st: FoamState, order, nl: VerletList) -> _PositionsCall | None:
        """What :meth:`_positions_call` needs to follow this calculation, or None where it cannot."""
        snap = self.atoms
        two_images = self._validated[2]
        if snap is None or two_images or st.n == 0 or snap.constraints:
            return None
        if snap.positions.dtype != np.float64 or not snap.positions.flags.c_contiguous:
            return None
        if order is None:
            order = np.empty(0, dtype=np.int64)
            work = np.empty((st.n, 3)) if st.box.dim == 2 else np.empty((0, 3))
            row_forces = np.empty((0, 3))
        else:  # in 3D the rows are the copy the next call compares with
            work = st.positions.copy() if rows_are_copy(order, st.box.dim) else np.empty((st.n, 3))
            row_forces = np.empty((st.n, 3))
        z_tol = 1e-3 * float(np.mean(snap.arrays[RADII]))
        eps = float(self.parameters["epsilon"])
        threads = self.parameters.get("threads")  # set() resets the calculator, and with it this state
        return _PositionsCall(snap, st.box, st.radii, nl, order, work, z_tol, row_forces, eps, threads)

    def _in_zorder(self, st: FoamState) -> tuple[FoamState, np.ndarray, VerletList]:
        """``st`` in the Z-order of the last list build, its list, and the order (refreshed at each rebuild)."""
        order = self._zorder
        if order is not None:
            pos = np.empty_like(st.positions)
            take_rows(st.positions, order, pos)
            zst = FoamState(pos, self._radii_z, st.box)  # radii are unchanged since the order was made
            if not self._nl_z.needs_rebuild(zst.positions, zst.radii, st.box):
                return zst, order, self._nl_z
        order = morton_order(st.positions @ st.box.Hinv, st.box.dim)
        zst = FoamState(np.ascontiguousarray(st.positions[order]), np.ascontiguousarray(st.radii[order]), st.box)
        self._nl_z.build(zst.positions, zst.radii, st.box)
        self._zorder = order
        self._radii_z = zst.radii
        return zst, order, self._nl_z

    # ------------------------------------------------------- contacts, z
    def get_contacts(self, atoms: Atoms | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Contacting pairs ``(M, 2)`` (each once) and their centre distances ``(M,)``."""
        st = self.state(atoms)
        nl = self.nl
        z = np.zeros(st.n, dtype=np.int64)
        m = kernels.count_contacts(
            st.positions, st.radii, st.box.H, st.box.Hinv, st.box.ortho, nl.offsets, nl.partners, z
        )
        ci = np.empty(m, dtype=np.int64)
        cj = np.empty(m, dtype=np.int64)
        dist = np.empty(m)
        kernels.contact_pairs(
            st.positions, st.radii, st.box.H, st.box.Hinv, st.box.ortho, nl.offsets, nl.partners, m, ci, cj, dist
        )
        return np.stack([ci, cj], axis=1), dist

    def get_coordination(self, atoms: Atoms | None = None, min_force: float = 0.0) -> np.ndarray:
        """Coordination numbers z_i (number of overlapping partners).

        ``min_force > 0`` counts only contacts whose force exceeds it: at a
        minimum found to max |F_i| < fmax, contacts with smaller forces are not
        resolved (FIRE leaves ~0.2 such marginal overlaps per bubble at
        fmax = 1e-10, CG almost none), so ``min_force = 10 * fmax`` gives a
        coordination that does not depend on the minimiser.
        """
        if min_force > 0.0:
            atoms = self._atoms_or_last(atoms)
            pairs, dist = self.get_contacts(atoms)
            a = get_radii(atoms)
            s = a[pairs[:, 0]] + a[pairs[:, 1]]
            keep = float(self.parameters["epsilon"]) * (1.0 - dist / s) / s > min_force
            n = len(a)
            return np.bincount(pairs[keep, 0], minlength=n) + np.bincount(pairs[keep, 1], minlength=n)
        st = self.state(atoms)
        nl = self.nl
        z = np.zeros(st.n, dtype=np.int64)
        kernels.count_contacts(st.positions, st.radii, st.box.H, st.box.Hinv, st.box.ortho, nl.offsets, nl.partners, z)
        return z

    def get_rattlers(self, atoms: Atoms | None = None) -> np.ndarray:
        """Boolean mask of rattlers, bubbles with z_i < d + 1 (fewer than 4 contacts in 3D)."""
        atoms = self._atoms_or_last(atoms)
        return self.get_coordination(atoms) < dimension_of(atoms) + 1

    # ---------------------------------------------------------- Hessian
    def get_hessian(self, atoms: Atoms | None = None) -> sp.csr_matrix:
        """Analytic Hessian d^2U/dr dr at fixed radii, sparse (dN x dN), symmetric.

        Degrees of freedom are ordered bubble-major: (x_0, y_0[, z_0], x_1, ...).
        """
        st = self.state(atoms)
        nl = self.nl
        dim = st.box.dim
        status = np.full(2, -1, dtype=np.int64)
        rows, cols, vals = kernels.hessian_coo(
            st.positions,
            st.radii,
            st.box.H,
            st.box.Hinv,
            st.box.ortho,
            dim,
            nl.offsets,
            nl.partners,
            float(self.parameters["epsilon"]),
            status,
        )
        raise_if_coincident(status, st.positions)
        size = dim * st.n
        return sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()

    def hessian_vector_product(self, v: np.ndarray, atoms: Atoms | None = None) -> np.ndarray:
        """``H @ v`` without forming H; ``v`` of shape (N, 3) or flat (dN,)."""
        st = self.state(atoms)
        dim = st.box.dim
        v = np.asarray(v, dtype=np.float64)
        flat = v.ndim == 1
        if flat:
            if v.size != dim * st.n:
                raise ValueError(f"v has {v.size} entries; expected dim * N = {dim * st.n}")
            v3 = np.zeros((st.n, 3))
            v3[:, :dim] = v.reshape(st.n, dim)
        else:
            if v.shape != (st.n, 3):
                raise ValueError(f"v has shape {v.shape}; expected ({st.n}, 3)")
            v3 = np.ascontiguousarray(v)
        out = np.zeros((st.n, 3))
        nl = self.nl
        kernels.hessian_matvec(
            st.positions,
            st.radii,
            st.box.H,
            st.box.Hinv,
            st.box.ortho,
            dim,
            nl.offsets,
            nl.partners,
            float(self.parameters["epsilon"]),
            v3,
            out,
        )
        return out[:, :dim].ravel() if flat else out

    def get_lambda_max(self, atoms: Atoms | None = None, tol: float = 1e-8) -> float:
        """Largest Hessian eigenvalue lambda_max (Lanczos on the matrix-free product).

        Sets the explicit Euler stability limit dt < 2 xi / lambda_max.
        """
        from .stability import lambda_max

        atoms = self._atoms_or_last(atoms)
        return lambda_max(self, atoms, tol=tol)
