"""Trajectory analysis as MDAnalysis analyses: each an ``AnalysisBase``, ``.run()`` then ``.results``.

Every class takes a foam .traj / extended XYZ path, a list of Atoms, a
:class:`FoamTrajectory`, an MDAnalysis Universe or AtomGroup, or a list of
these (one per seed), and ``run(start, stop, step, frames=..., verbose=...)``
selects frames as :class:`MDAnalysis.analysis.base.AnalysisBase` does.

- :class:`FoamTrajectory`: a foam .traj as arrays aligned by bubble id (+ MDAnalysis Universe)
- :class:`StrainMSD`, :class:`StressMSD`, :class:`BubbleMSD`: MSDs of the reduced ensemble
- :class:`PathMSD`: Delta R^2 versus contour length Delta s, fractal dimension
- :func:`fit_power_law`, :func:`mason_modulus`: power laws and microrheology
- :class:`EnergyDrops`: intermittency of the energy
- :class:`Coordination`: coordination, rattlers and radius statistics per frame
"""

from .base import DYNAMICAL_SCALING_T, FoamAnalysisBase, resolve_t_min
from .intermittency import EnergyDrops, log_histogram, mean_energy_at, relative_changes
from .landscape import energy_and_inherent_structures, minima_statistics
from .msd import BubbleMSD, StrainMSD, StressMSD, statistics_cut
from .path import PathMSD, contour
from .rheology import (
    PowerLawFit,
    compliance,
    fit_power_law,
    local_slopes,
    mason_modulus,
    mason_transform,
    rheology_exponent,
    slope_at,
)
from .scaling import DynamicalScaling
from .structure import Coordination, autocorrelation, frame_coordination, radius_distribution
from .universe import FoamTrajectory, as_runs

__all__ = [
    "BubbleMSD",
    "Coordination",
    "DYNAMICAL_SCALING_T",
    "DynamicalScaling",
    "EnergyDrops",
    "FoamAnalysisBase",
    "FoamTrajectory",
    "PathMSD",
    "PowerLawFit",
    "StrainMSD",
    "StressMSD",
    "as_runs",
    "autocorrelation",
    "compliance",
    "contour",
    "energy_and_inherent_structures",
    "fit_power_law",
    "frame_coordination",
    "local_slopes",
    "log_histogram",
    "mason_modulus",
    "mason_transform",
    "mean_energy_at",
    "minima_statistics",
    "radius_distribution",
    "relative_changes",
    "resolve_t_min",
    "rheology_exponent",
    "slope_at",
    "statistics_cut",
]
