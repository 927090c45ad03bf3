"""Stability of explicit time stepping: lambda_max and step-size limits.

Near a configuration the overdamped equation ``xi dr/dt = F(r)`` linearises to
``xi de/dt = -H e`` (SI, "Integration and stability"), with H the Hessian.
An explicit one-step method with stability function ``R(z)`` is stable when
``|R(-dt lambda / xi)| <= 1`` for every eigenvalue ``lambda`` of H, i.e.

    dt <= c * xi / lambda_max,

where ``c`` is the extent of the method's stability region along the negative
real axis: 2 for explicit Euler and Heun (RK2), 2.7853 for classical RK4,
2.5127 for the Bogacki-Shampine 3rd-order method. Implicit (L-stable) methods
have no such limit for ``lambda > 0``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla
from ase import Atoms

from .kernels import count_contacts

# Extent of the real-axis stability interval [-c, 0] of each explicit method.
REAL_STABILITY_EXTENT = {
    "euler": 2.0,
    "heun": 2.0,
    "rk4": 2.785293563405282,
    "bs23": 2.5127453266183286,
}


def lambda_max(calc, atoms: Atoms, tol: float = 1e-8) -> float:
    """Largest eigenvalue of the Hessian of ``calc`` (a BubbleCalculator) at ``atoms``.

    Uses Lanczos (``scipy.sparse.linalg.eigsh``) on the matrix-free
    Hessian-vector product; a dense solver for tiny systems. Returns 0 for a
    foam without contacts.
    """
    st = calc.state(atoms)
    dim = st.box.dim
    size = dim * st.n
    if size == 0:
        return 0.0
    nl = calc.nl
    z = np.zeros(st.n, dtype=np.int64)
    if count_contacts(st.positions, st.radii, st.box.H, st.box.Hinv, st.box.ortho, nl.offsets, nl.partners, z) == 0:
        return 0.0
    if size <= 12:
        H = calc.get_hessian(atoms).toarray()
        return float(max(np.linalg.eigvalsh(H).max(), 0.0))

    def matvec(v):
        return calc.hessian_vector_product(np.asarray(v).ravel(), atoms)

    op = spla.LinearOperator((size, size), matvec=matvec, dtype=np.float64)
    # A deterministic start vector keeps results reproducible run to run.
    v0 = np.random.default_rng(12345).standard_normal(size)
    vals = spla.eigsh(op, k=1, which="LA", tol=tol, v0=v0, return_eigenvectors=False)
    return float(max(vals[0], 0.0))


def critical_dt(xi: float, lam_max: float, method: str = "euler") -> float:
    """Largest stable fixed step of an explicit ``method`` for damping ``xi``."""
    if lam_max <= 0:
        return np.inf
    return REAL_STABILITY_EXTENT[method] * xi / lam_max
