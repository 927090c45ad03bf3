"""The energy landscape under a run: U(t) beside U_IS(t), and ensembles of minima.

* :func:`energy_and_inherent_structures` pairs the energy of a run with the
  inherent-structure energies of its frames (from
  :func:`ase_foam.protocols.inherent_structures`), the paper's Fig.
  avalanches d-f and SI Fig. UIS.
* :func:`minima_statistics` summarises an ensemble of minima (an RQ
  ensemble, or the frames of a quasistatic run): distributions of U/N and of
  <z> - z_c (Fig. sqrheology b, c).
* Random-quench paths go to :class:`ase_foam.analysis.PathMSD` with
  ``t_min=None, drop_above=10`` (the paper drops U/U_IS > 10).
"""

from __future__ import annotations

import numpy as np

from .universe import as_runs


def energy_and_inherent_structures(trajectory, every: int = 1, **quench_kwargs) -> dict[str, np.ndarray]:
    """U(t)/N of a run and U_IS(t)/N of every ``every``-th frame (quenched copies; the run is untouched)."""
    from ..protocols import inherent_structures

    out = inherent_structures(trajectory, every=every, **quench_kwargs)
    run = as_runs(trajectory)[0]
    n = run.n_bubbles[out["frame"]]
    return {
        "time": out["time"],
        "U_per_bubble": out["U"] / n,
        "U_IS_per_bubble": out["U_IS"] / n,
        "z_IS": out["z_IS"],
        "unjammed": out["unjammed"],
        "gap": (out["U"] - out["U_IS"]) / n,
    }


def minima_statistics(minima, dim: int | None = None) -> dict[str, np.ndarray]:
    """U/N and <z> - z_c (z_c = 2d) for an ensemble of minima (Atoms list or foam .traj)."""
    from ..calculator import BubbleCalculator
    from ..geometry import dimension_of

    if isinstance(minima, (str, bytes)) or hasattr(minima, "__fspath__"):
        from ..io import read

        minima = read(minima, ":")
    u, dz, zr = [], [], []
    for atoms in minima:
        d = dim or dimension_of(atoms)
        calc = BubbleCalculator()
        a = atoms.copy()
        a.calc = calc
        n = len(a)
        u.append(a.get_potential_energy() / n)
        z = calc.get_coordination(a)
        nr = z >= d + 1
        dz.append((z[nr].mean() if nr.any() else 0.0) - 2 * d)
        zr.append(z.mean() - 2 * d)
    return {"U_per_bubble": np.array(u), "z_minus_zc": np.array(dz), "z_minus_zc_all": np.array(zr)}
