import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
# the thread tests compare 1 and 2 threads: numba's pool must hold 2 (read at numba's import)
if int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)) < 2:
    os.environ["NUMBA_NUM_THREADS"] = "2"

from ase_foam import random_foam  # noqa: E402


def dense_foam(n: int, dim: int, phi: float = 0.9, seed: int = 0, tilt: float = 0.0):
    """A small random foam (unrelaxed, so with many overlaps); optionally a tilted cell."""
    atoms = random_foam(n, phi=phi, dim=dim, seed=seed)
    if tilt:
        cell = atoms.cell.array.copy()
        cell[1, 0] = tilt * cell[0, 0]
        if dim == 3:
            cell[2, 1] = 0.5 * tilt * cell[1, 1]
        atoms.set_cell(cell, scale_atoms=True)
    return atoms


@pytest.fixture
def foam3d():
    return dense_foam(250, 3, seed=1)


@pytest.fixture
def foam2d():
    return dense_foam(80, 2, seed=2)


def rel_err(a, b):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    scale = max(np.max(np.abs(b)), 1e-300)
    return float(np.max(np.abs(a - b)) / scale)
