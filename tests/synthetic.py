"""Synthetic foam trajectories with known statistics, for testing the analyses."""

from __future__ import annotations

import numpy as np
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator


def frames_from_arrays(positions, radii=None, stresses=None, energy=None, times=None, ids=None, box=50.0, z=6):
    """Foam frames (3D) from (T, N, 3) positions and optional per-frame data.

    ``stresses`` are the paper's sigma_i (energy units); they are stored as
    ASE per-volume stresses. ``ids`` may be a list of per-frame id arrays
    (bubbles vanishing); then positions etc. are lists too.
    """
    T = len(positions)
    times = np.arange(T, dtype=float) if times is None else times
    frames = []
    volume = box**3
    for t in range(T):
        pos = np.asarray(positions[t], dtype=float)
        n = len(pos)
        a = Atoms(symbols=["X"] * n, positions=pos, cell=[box] * 3, pbc=True)
        a.set_tags(np.arange(n) if ids is None else ids[t])
        a.set_array(
            "radii", np.full(n, 0.5) if radii is None else np.asarray(radii[t] if np.ndim(radii) > 1 else radii)
        )
        a.info["time"] = float(times[t])
        a.info["coordination"] = np.full(n, z)
        res = {"energy": float(energy[t]) if energy is not None else 1.0}
        if stresses is not None:
            res["stresses"] = np.asarray(stresses[t]) / volume
        a.calc = SinglePointCalculator(a, **res)
        frames.append(a)
    return frames


def fbm(n_steps: int, hurst: float, n_series: int, rng) -> np.ndarray:
    """Fractional Brownian motion (n_steps + 1, n_series) by the exact Davies-Harte method."""
    n = n_steps
    k = np.arange(n + 1)
    gamma = 0.5 * (np.abs(k - 1) ** (2 * hurst) - 2 * np.abs(k) ** (2 * hurst) + np.abs(k + 1) ** (2 * hurst))
    row = np.concatenate([gamma, gamma[-2:0:-1]])
    lam = np.fft.fft(row).real
    lam = np.clip(lam, 0, None)
    m = len(row)
    w = rng.standard_normal((m, n_series)) + 1j * rng.standard_normal((m, n_series))
    incr = np.fft.fft(np.sqrt(lam / m)[:, None] * w, axis=0)[:n].real
    return np.vstack([np.zeros((1, n_series)), np.cumsum(incr, axis=0)])
