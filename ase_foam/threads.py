"""How many threads the numba force loops use; results never depend on it.

The force kernels (:func:`ase_foam.kernels.energy_forces`,
:func:`ase_foam.kernels.forces_flux`) split the rows of the neighbour list
into blocks whose number depends on N alone (:func:`ase_foam.kernels.n_blocks`),
so energies, forces and trajectories are bit-identical for any thread count.
The calculator, FIRE and the dynamics take ``threads=``: None (the default)
uses what numba is given (``NUMBA_NUM_THREADS``, all cores unless set; or
``numba.set_num_threads``). Ensembles of independent runs (the Dask studies)
run one thread per worker process instead.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numba


def check_threads(threads: int | None) -> int | None:
    """``threads`` validated: None, or an int from 1 to numba's thread pool size."""
    if threads is None:
        return None
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads={threads!r}: must be None (numba's setting) or an integer >= 1")
    limit = numba.config.NUMBA_NUM_THREADS
    if threads > limit:
        raise ValueError(
            f"threads={threads}: numba's pool has {limit} threads (set NUMBA_NUM_THREADS before importing numba)"
        )
    return threads


@contextmanager
def using_threads(threads: int | None) -> Iterator[None]:
    """Run the enclosed numba calls on ``threads`` threads (None: leave numba's setting)."""
    if threads is None:
        yield
        return
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        yield
    finally:
        numba.set_num_threads(before)
