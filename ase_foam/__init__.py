"""ase_foam: ripening wet foams and jammed soft spheres, as an ASE plugin.

The pipeline, one concept a module:

- :mod:`ase_foam.geometry`   boxes, dimension, minimum image, volumes <-> radii
- :mod:`ase_foam.neighbors`  polydisperse cell list + Verlet buffer (numba)
- :mod:`ase_foam.kernels`    numba pair loops: energy, forces, virials, fluxes, Hessian
- :mod:`ase_foam.calculator` the ASE Calculator, a thin adapter to the kernels
- :mod:`ase_foam.build`      Weibull radii, random foams
- :mod:`ase_foam.stability`  lambda_max and explicit step limits
- :mod:`ase_foam.shear`      Lees-Edwards shear of the dynamics, quasistatic shear, lock-in G', G''
- :mod:`ase_foam.elasticity` static G, B and G*(omega) by linear response (Hessian)
"""

from ._cache import guard_numba_cache

guard_numba_cache()  # before any jitted module loads its cache

from .build import foam_from_positions, random_foam, weibull_radii  # noqa: E402
from .calculator import BubbleCalculator  # noqa: E402
from .geometry import RADII, FoamInputError, MinimumImageError, packing_fraction  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "RADII",
    "BubbleCalculator",
    "FoamInputError",
    "MinimumImageError",
    "__version__",
    "foam_from_positions",
    "packing_fraction",
    "random_foam",
    "weibull_radii",
]
