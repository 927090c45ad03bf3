"""Static elastic moduli of a foam at an energy minimum, by linear response.

A homogeneous deformation ``F = I + gamma D`` maps every contact vector
(minimum image) affinely, ``r_ij -> F r_ij``; the bubbles then relax
non-affinely by ``u``. To second order in ``gamma``, at a minimum,

    U(gamma) = U_0 + gamma U' + (gamma^2 / 2) [ B_D - Xi_D^T H^+ Xi_D ],

with, summed over contacts c = (i, j), ``K_c = V'' n n^T + (V'/r)(I - n n^T)``
the contact stiffness (the blocks of the Hessian ``H``),

* the affine (Born) term ``B_D = sum_c (D r_ij)^T K_c (D r_ij)``,
* the affine force field ``Xi_D``: ``+K_c D r_ij`` on i and ``-K_c D r_ij``
  on j (``Xi = d^2 U / du dgamma = -dF/dgamma``),
* ``H^+`` the pseudo-inverse of the Hessian on the rigid backbone.

The pair potential ``V = (eps/2)(1 - r/s)^2`` (``s = a_i + a_j``) has
``V' = -eps (1 - r/s)/s`` and ``V'' = eps/s^2``; there is no term in
``d^2 r/dgamma^2`` because ``F`` is linear in ``gamma``.

Moduli returned by :func:`static_moduli`, both exact derivatives along the
relaxed (quasistatic) strain path, so that a finite-strain measurement with
relaxation converges to them (:func:`finite_strain_moduli`):

``G``
    Simple shear at fixed volume, flow along x, gradient along y
    (``D = e_x e_y^T``, the deformation of the Lees-Edwards cell of
    :mod:`ase_foam.shear`): ``G = d sigma_xy / d gamma = (1/V) d^2U/dgamma^2``,
    with ``sigma`` ASE's stress (``stress[5]``). It includes the pre-stress
    terms of a compressed foam, as a rheometer measures it.
``B``
    Isotropic strain ``D = I`` (in the foam's ``d`` dimensions):
    ``B = -V dP/dV`` with ``P = -tr(sigma)/d``, which works out to
    ``B = (1/(d^2 V)) d^2U/deps^2 + (d - 1) P / d``.

Rattlers and zero modes: bubbles with fewer than d + 1 contacts are removed
iteratively (each removal can make a neighbour a rattler), with all their
contacts. That is exact, not an approximation: a bubble held by at most d
contacts can follow any affine change of them at no cost, so its contacts
add nothing to the relaxed second derivative (at a minimum those contacts
carry no force). On the remaining backbone the Hessian still has the d
global translations as zero modes; ``Xi`` is orthogonal to them, so one
bubble is pinned and the remaining system solved directly (sparse LU), which
is ``Xi^T H^+ Xi`` exactly. A backbone with further floppy modes (an
unjammed or marginal packing) falls back to MINRES, which returns the
minimum-norm solution of the consistent singular system.

Volumes are areas in 2D (the nominal third cell vector plays no part), so
2D moduli are energy per area.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from ase import Atoms

from .calculator import BubbleCalculator
from .geometry import FoamInputError, box_of, get_radii

_VOIGT = {(0, 0): 0, (1, 1): 1, (2, 2): 2, (1, 2): 3, (0, 2): 4, (0, 1): 5}
_AXES = "xyz"


@dataclass
class ElasticModuli:
    """Moduli of one minimum (units eps / length^d).

    Attributes
    ----------
    G : float
        Simple-shear modulus, flow x, gradient y: d sigma_xy / d gamma.
    B : float
        Bulk modulus -V dP/dV.
    G_affine, B_affine : float
        The same without the non-affine relaxation (Born terms only).
    G_planes : dict
        Shear modulus of every shear (flow, gradient) pair of axes, e.g.
        ``"xy"`` (flow x, gradient y), ``"yx"``, ``"xz"`` ...: a small foam is
        anisotropic, so ``G_mean`` (their mean) is the better estimate of
        the isotropic modulus.
    G_mean : float
        Mean of ``G_planes``.
    pressure : float
        P = -tr(sigma)/d.
    n_backbone, n_rattlers, n_contacts : int
        Bubbles on the rigid backbone, rattlers removed, backbone contacts.
    solver : str
        "lu" (one bubble pinned, exact) or "minres" (floppy backbone).
    """

    G: float
    B: float
    G_affine: float
    B_affine: float
    G_mean: float
    pressure: float
    n_backbone: int
    n_rattlers: int
    n_contacts: int
    solver: str
    G_planes: dict = field(default_factory=dict)

    def asdict(self) -> dict:
        return asdict(self)


def _contacts(atoms: Atoms) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Contact pairs, their minimum-image vectors r_ij, and s = a_i + a_j; plus d and the box measure."""
    calc = atoms.calc if isinstance(atoms.calc, BubbleCalculator) else BubbleCalculator()
    pairs, dist = calc.get_contacts(atoms)
    box = box_of(atoms)
    a = get_radii(atoms)
    pos = np.asarray(atoms.positions, dtype=np.float64)
    i, j = pairs[:, 0], pairs[:, 1]
    d = pos[i] - pos[j]
    if box.dim == 2:
        d[:, 2] = 0.0
    frac = d @ box.Hinv
    frac -= np.rint(frac)
    rij = frac @ box.H
    return i, j, rij, a[i] + a[j], box.dim, box.measure


def backbone(n: int, i: np.ndarray, j: np.ndarray, dim: int) -> np.ndarray:
    """Mask of bubbles left after removing rattlers (< d + 1 contacts) iteratively."""
    alive = np.ones(n, dtype=bool)
    keep = np.ones(len(i), dtype=bool)
    while True:
        z = np.bincount(i[keep], minlength=n) + np.bincount(j[keep], minlength=n)
        rattler = alive & (z < dim + 1)
        if not rattler.any():
            return alive
        alive &= ~rattler
        keep &= alive[i] & alive[j]


def _stiffness(rij: np.ndarray, s: np.ndarray, eps: float, dim: int) -> np.ndarray:
    """Contact stiffness blocks K_c = V'' n n^T + (V'/r)(I - n n^T), shape (m, d, d)."""
    r = np.linalg.norm(rij, axis=1)
    n = rij[:, :dim] / r[:, None]
    d1 = -eps * (1.0 - r / s) / s
    d2 = eps / s**2
    t = d1 / r
    K = (d2 - t)[:, None, None] * n[:, :, None] * n[:, None, :]
    K += t[:, None, None] * np.eye(dim)[None]
    return K


def _hessian(K: np.ndarray, i: np.ndarray, j: np.ndarray, n: int, dim: int) -> sp.csr_matrix:
    m = len(i)
    a, b = np.meshgrid(np.arange(dim), np.arange(dim), indexing="ij")
    a, b = a.ravel(), b.ravel()
    rows = np.concatenate(
        [
            (dim * i[:, None] + a).ravel(),
            (dim * j[:, None] + a).ravel(),
            (dim * i[:, None] + a).ravel(),
            (dim * j[:, None] + a).ravel(),
        ]
    )
    cols = np.concatenate(
        [
            (dim * i[:, None] + b).ravel(),
            (dim * j[:, None] + b).ravel(),
            (dim * j[:, None] + b).ravel(),
            (dim * i[:, None] + b).ravel(),
        ]
    )
    k = K.reshape(m, dim * dim)
    vals = np.concatenate([k.ravel(), k.ravel(), -k.ravel(), -k.ravel()])
    return sp.coo_matrix((vals, (rows, cols)), shape=(dim * n, dim * n)).tocsr()


class _NonAffineSolver:
    """``Xi^T H^+ Xi`` for several right-hand sides with one factorisation."""

    def __init__(self, Hm: sp.csr_matrix, dim: int, z: np.ndarray):
        self.dim = dim
        self.size = Hm.shape[0]
        self.H = Hm
        # pin the best-connected bubble: removes the d translations exactly
        pin = int(np.argmax(z))
        self.free = np.setdiff1d(np.arange(self.size), np.arange(dim * pin, dim * pin + dim))
        self.solver = "lu"
        self.lu = None
        with warnings.catch_warnings():
            warnings.simplefilter("error", spla.MatrixRankWarning)
            try:
                self.lu = spla.splu(Hm[self.free][:, self.free].tocsc())
            except (RuntimeError, spla.MatrixRankWarning):
                self.solver = "minres"

    def __call__(self, xi: np.ndarray) -> float:
        if self.lu is not None:
            u = self.lu.solve(xi[self.free])
            res = self.H[self.free][:, self.free] @ u - xi[self.free]
            if np.all(np.isfinite(u)) and np.linalg.norm(res) <= 1e-8 * max(np.linalg.norm(xi), 1e-300):
                return float(xi[self.free] @ u)
            self.solver = "minres"  # a numerically singular pivot: floppy modes beyond translations
            self.lu = None
        # remove the translation components (Xi is orthogonal to them up to round-off)
        x = xi.reshape(-1, self.dim)
        x = (x - x.mean(axis=0)).ravel()
        u, info = spla.minres(self.H, x, rtol=1e-14, maxiter=20 * self.size)
        if info != 0:
            warnings.warn(f"MINRES did not converge (info={info}); the non-affine term is approximate", stacklevel=3)
        return float(x @ u)


def static_moduli(atoms: Atoms, shear_planes: bool = True, check_fmax: float | None = 1e-8) -> ElasticModuli:
    """Shear modulus G and bulk modulus B of a relaxed foam by linear response.

    Parameters
    ----------
    atoms : ase.Atoms
        A foam at an energy minimum (relax it first, e.g. with
        :func:`ase_foam.minimize.minimize` to fmax 1e-12; at a non-minimum
        the result is not a modulus). Its BubbleCalculator sets eps.
    shear_planes : bool
        Also compute the shear modulus of every (flow, gradient) pair of axes
        (``G_planes``, ``G_mean``); one extra solve each.
    check_fmax : float or None
        Refuse a state with max |F_i| above this (not a minimum); None skips
        the check.

    Returns
    -------
    ElasticModuli
        See the module docstring for the definitions. A foam without a rigid
        backbone (unjammed) has G = B = 0 from the non-affine part and only
        its (vanishing) affine terms.
    """
    calc = atoms.calc if isinstance(atoms.calc, BubbleCalculator) else None
    if calc is None:
        atoms.calc = calc = BubbleCalculator()
    eps = float(calc.parameters["epsilon"])
    if check_fmax is not None:
        check_relaxed(atoms, check_fmax)
    i, j, rij, s, dim, volume = _contacts(atoms)
    n = len(atoms)
    stress = atoms.get_stress(voigt=False)
    pressure = float(-np.trace(stress[:dim, :dim]) / dim)
    alive = backbone(n, i, j, dim)
    keep = alive[i] & alive[j]
    i, j, rij, s = i[keep], j[keep], rij[keep], s[keep]
    nb = int(alive.sum())
    empty = ElasticModuli(0.0, 0.0, 0.0, 0.0, 0.0, pressure, 0, n, 0, "none", {})
    if nb == 0 or len(i) == 0:
        return empty
    index = -np.ones(n, dtype=np.int64)
    index[alive] = np.arange(nb)
    bi, bj = index[i], index[j]
    K = _stiffness(rij, s, eps, dim)
    Hm = _hessian(K, bi, bj, nb, dim)
    z = np.bincount(bi, minlength=nb) + np.bincount(bj, minlength=nb)
    solve = _NonAffineSolver(Hm, dim, z)
    r = rij[:, :dim]

    def second_derivative(D: np.ndarray) -> tuple[float, float]:
        """Affine and relaxed d^2U/dgamma^2 along F = I + gamma D."""
        w = r @ D.T  # D r_ij for every contact
        kw = np.einsum("cab,cb->ca", K, w)
        born = float(np.einsum("ca,ca->", w, kw))
        xi = np.zeros((nb, dim))
        np.add.at(xi, bi, kw)
        np.add.at(xi, bj, -kw)
        return born, born - solve(xi.ravel())

    def shear(flow: int, grad: int) -> tuple[float, float]:
        D = np.zeros((dim, dim))
        D[flow, grad] = 1.0
        return second_derivative(D)

    born_g, relaxed_g = shear(0, 1)
    born_b, relaxed_b = second_derivative(np.eye(dim))
    planes = {}
    if shear_planes:
        for flow in range(dim):
            for grad in range(dim):
                if flow != grad:
                    planes[_AXES[flow] + _AXES[grad]] = (
                        relaxed_g / volume if (flow, grad) == (0, 1) else shear(flow, grad)[1] / volume
                    )
    pre = (dim - 1) * pressure / dim
    return ElasticModuli(
        G=relaxed_g / volume,
        B=relaxed_b / (dim * dim * volume) + pre,
        G_affine=born_g / volume,
        B_affine=born_b / (dim * dim * volume) + pre,
        G_mean=float(np.mean(list(planes.values()))) if planes else relaxed_g / volume,
        pressure=pressure,
        n_backbone=nb,
        n_rattlers=n - nb,
        n_contacts=len(i),
        solver=solve.solver,
        G_planes=planes,
    )


def dynamic_moduli(
    atoms: Atoms,
    omega: np.ndarray | float,
    xi: float,
    check_fmax: float | None = 1e-8,
    marginal_force: float = 1e-8,
) -> np.ndarray:
    """Linear-response G*(omega) = G' + i G'' of the overdamped foam under simple shear (flow x, gradient y).

    Linearising ``xi (du/dt) = -H u - Xi gamma(t)`` (the drag on the velocity
    relative to the affine flow, :mod:`ase_foam.shear`) about a minimum and
    taking ``sigma_xy = (1/V)(B gamma + Xi^T u)`` gives

        G*(omega) = (1/V) [ B - Xi^T (H + i omega xi)^-1 Xi ],

    elastic (G* -> G of :func:`static_moduli`) for omega xi << lambda_min and
    affine (G* -> G_affine) for omega xi >> lambda_max, each Hessian mode a
    Maxwell element in between. Every bubble takes part (a rattler's
    relaxation is not instantaneous at finite omega); ``H + i omega xi`` is
    invertible for omega > 0. This is what a small-amplitude oscillatory
    shear run of :class:`~ase_foam.dynamics.RipeningDynamics` without
    ripening must measure.

    A contact carrying less force than ``marginal_force`` is left out: at
    zero force it is one-sided (it pushes, it cannot pull), so the first half
    period that pulls opens it, and the dynamics follow the open contact.
    Minimisers can leave a rattler just touching a neighbour: seen after FIRE
    + CG to fmax = 1e-12, overlap 3e-13, whose stiffness had moved G'' 0.4%
    from what the oscillatory run measured (without it the two agree to
    0.06%).

    Parameters
    ----------
    omega : float or array
        Angular frequencies, > 0.
    xi : float
        Damping factor.
    check_fmax : float or None
        Refuse a state with max |F_i| above this (not a minimum); None skips
        the check.
    marginal_force : float
        Contacts carrying less force than this (units eps / length) count as
        open (default 1e-8, the force tolerance of the check; 0 keeps every
        contact).

    Returns
    -------
    complex ndarray of the shape of ``omega``.
    """
    om = np.atleast_1d(np.asarray(omega, dtype=np.float64))
    if not (np.all(np.isfinite(om)) and np.all(om > 0)):
        raise ValueError("omega must be finite and > 0 (for omega -> 0 use static_moduli)")
    if not (np.isfinite(xi) and xi > 0):
        raise ValueError(f"xi={xi!r}: must be finite and > 0")
    if not isinstance(atoms.calc, BubbleCalculator):
        atoms.calc = BubbleCalculator()
    if check_fmax is not None:
        check_relaxed(atoms, check_fmax)
    eps = float(atoms.calc.parameters["epsilon"])
    if not (np.isfinite(marginal_force) and marginal_force >= 0):
        raise ValueError(f"marginal_force={marginal_force!r}: must be finite and >= 0")
    i, j, rij, s, dim, volume = _contacts(atoms)
    pair_force = eps * (1.0 - np.linalg.norm(rij, axis=1) / s) / s  # |F_ij| = (eps / s)(1 - r / s)
    bearing = pair_force >= marginal_force
    i, j, rij, s = i[bearing], j[bearing], rij[bearing], s[bearing]
    n = len(atoms)
    out = np.zeros(om.shape, dtype=complex)
    if len(i) == 0:
        return out.reshape(np.shape(omega))
    K = _stiffness(rij, s, eps, dim)
    Hm = _hessian(K, i, j, n, dim).tocsc()
    D = np.zeros((dim, dim))
    D[0, 1] = 1.0
    w = rij[:, :dim] @ D.T
    kw = np.einsum("cab,cb->ca", K, w)
    born = float(np.einsum("ca,ca->", w, kw))
    x = np.zeros((n, dim))
    np.add.at(x, i, kw)
    np.add.at(x, j, -kw)
    x = x.ravel()
    eye = sp.identity(dim * n, format="csc")
    for k, wk in enumerate(om):
        u = spla.spsolve((Hm + 1j * wk * xi * eye).tocsc(), x.astype(complex))
        out[k] = (born - x @ u) / volume
    return out.reshape(np.shape(omega))


def deform(atoms: Atoms, D: np.ndarray, gamma: float) -> Atoms:
    """A copy of ``atoms`` deformed affinely by F = I + gamma D (cell and positions).

    Rows of the cell and of the positions are vectors, so both map as
    ``x -> x F^T``. ``D`` is 3 x 3 (or d x d, padded).
    """
    D3 = np.zeros((3, 3))
    D = np.asarray(D, dtype=np.float64)
    D3[: D.shape[0], : D.shape[1]] = D
    F = np.eye(3) + gamma * D3
    out = atoms.copy()
    out.set_cell(atoms.cell.array @ F.T, scale_atoms=False)
    out.positions = atoms.positions @ F.T
    return out


@dataclass
class FiniteStrainModuli:
    """Moduli from relaxed finite strains (central differences of the stress)."""

    G: float
    B: float
    strain: float
    minimizer_steps: int
    contact_changes: int = 0
    """Contacts made or broken between the unstrained and the four strained minima: where > 0 the
    finite difference is a secant across contact changes, not the derivative."""

    def asdict(self) -> dict:
        return asdict(self)


def finite_strain_moduli(
    atoms: Atoms, strain: float = 1e-6, fmax: float = 1e-12, minimizer: str = "fire+cg"
) -> FiniteStrainModuli:
    """G and B by straining ``atoms`` by +-``strain``, relaxing, and differencing the stress.

    The check of :func:`static_moduli`: ``G = [sigma_xy(+h) - sigma_xy(-h)] / 2h``
    under simple shear (flow x, gradient y) and ``B = -V_0 [P(+h) - P(-h)] /
    [V(+h) - V(-h)]`` under isotropic strain, each state relaxed to
    max |F_i| < ``fmax``. Central differences cancel the O(h) term; the
    O(h^2) remainder and the relaxation error (~fmax / lambda_min per bubble)
    set how close it gets. A contact whose overlap is smaller than the
    strain opens on one side only and makes the two methods differ (the
    linear response is then one-sided); relax to a small ``fmax`` and keep
    ``strain`` small.
    """
    from .minimize import minimize

    if not (np.isfinite(strain) and strain > 0):
        raise ValueError(f"strain={strain!r}: must be finite and > 0")
    dim = box_of(atoms).dim
    eps = float(atoms.calc.parameters["epsilon"]) if isinstance(atoms.calc, BubbleCalculator) else 1.0
    steps = 0
    changes = 0

    def contact_set(a):
        pairs, _ = BubbleCalculator(epsilon=eps).get_contacts(a)
        return {(min(p), max(p)) for p in map(tuple, pairs.tolist())}

    base = contact_set(atoms)

    def relaxed(D, h):
        nonlocal steps, changes
        b = deform(atoms, D, h)
        b.calc = BubbleCalculator(epsilon=eps)
        res = minimize(b, fmax=fmax, minimizer=minimizer)
        if not res.converged:
            raise RuntimeError(f"relaxation at strain {h:g} ended '{res.reason}'")
        steps += res.steps
        changes += len(contact_set(b) ^ base)
        return b, b.get_stress(voigt=False)

    Dg = np.zeros((3, 3))
    Dg[0, 1] = 1.0
    sp_, sp_stress = relaxed(Dg, strain)
    sm_, sm_stress = relaxed(Dg, -strain)
    G = (sp_stress[0, 1] - sm_stress[0, 1]) / (2 * strain)
    Di = np.diag([1.0] * dim + [0.0] * (3 - dim))
    bp, bp_stress = relaxed(Di, strain)
    bm, bm_stress = relaxed(Di, -strain)
    vol0 = box_of(atoms).measure
    vp, vm = box_of(bp).measure, box_of(bm).measure
    pp = -np.trace(bp_stress[:dim, :dim]) / dim
    pm = -np.trace(bm_stress[:dim, :dim]) / dim
    B = -vol0 * (pp - pm) / (vp - vm)
    return FiniteStrainModuli(
        G=float(G), B=float(B), strain=float(strain), minimizer_steps=int(steps), contact_changes=int(changes)
    )


def check_relaxed(atoms: Atoms, fmax: float = 1e-8) -> None:
    """Raise :class:`FoamInputError` unless ``atoms`` is at a minimum (max |F_i| < fmax)."""
    f = np.linalg.norm(atoms.get_forces(), axis=1).max() if len(atoms) else 0.0
    if f > fmax:
        raise FoamInputError(
            f"max |F_i| = {f:.3g} > {fmax:g}: linear-response moduli need an energy minimum; "
            "relax first with ase_foam.minimize.minimize(atoms, fmax=1e-12)"
        )


__all__ = [
    "ElasticModuli",
    "FiniteStrainModuli",
    "backbone",
    "check_relaxed",
    "deform",
    "dynamic_moduli",
    "finite_strain_moduli",
    "static_moduli",
]
