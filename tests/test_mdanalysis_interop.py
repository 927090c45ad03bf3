"""The analyses behave as MDAnalysis analyses: AnalysisBase, run(start, stop, step, frames=), Universes in and out."""

import warnings

import MDAnalysis as mda
import numpy as np
import pytest
from MDAnalysis.analysis.base import AnalysisBase, Results
from MDAnalysis.coordinates.memory import MemoryReader
from synthetic import frames_from_arrays

from ase_foam.analysis import (
    BubbleMSD,
    Coordination,
    EnergyDrops,
    FoamTrajectory,
    PathMSD,
    StrainMSD,
    StressMSD,
    resolve_t_min,
)

RNG = np.random.default_rng(7)
T, N = 301, 24


@pytest.fixture(scope="module")
def frames():
    pos = 25 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0)
    stresses = np.zeros((T, N, 6))
    stresses[..., 3:] = np.cumsum(0.01 * RNG.standard_normal((T, N, 3)), axis=0)
    energy = 10 + np.cumsum(0.01 * RNG.standard_normal(T))
    radii = 0.4 + 0.3 * RNG.random(N)
    return frames_from_arrays(pos, radii=radii, stresses=stresses, energy=energy, times=np.arange(T) * 0.5)


@pytest.mark.parametrize("cls", [StrainMSD, StressMSD, PathMSD, EnergyDrops, Coordination, BubbleMSD])
def test_every_analysis_is_an_analysisbase_with_its_frame_selection(cls, frames):
    kw = {} if cls in (EnergyDrops, Coordination) else {"t_min": None}
    a = cls(frames, **kw)
    assert isinstance(a, AnalysisBase)
    assert a.run(verbose=False) is a and isinstance(a.results, Results)
    assert a.n_frames == T and np.array_equal(a.frames, np.arange(T))
    # start/stop/step and frames= select the same frames, as in MDAnalysis
    sliced = cls(frames, **kw).run(start=10, stop=250, step=2)
    picked = cls(frames, **kw).run(frames=np.arange(10, 250, 2))
    assert np.array_equal(sliced.frames, picked.frames) and sliced.n_frames == 120
    assert np.allclose(sliced.times, np.arange(10, 250, 2) * 0.5)
    for key in sliced.results:
        x, y = sliced.results[key], picked.results[key]
        if isinstance(x, np.ndarray) and x.dtype.kind == "f":
            assert np.allclose(x, y, equal_nan=True), key
    with pytest.raises(ValueError, match="start/stop/step cannot be combined with frames"):
        cls(frames, **kw).run(start=1, frames=[1, 2, 3])


def test_sliced_runs_analyse_only_the_selected_frames(frames):
    full = StrainMSD(frames, t_min=None).run()
    late = StrainMSD(frames, t_min=None).run(start=150)
    direct = StrainMSD(frames[150:], t_min=None).run()
    assert np.allclose(late.results.msd, direct.results.msd) and not np.allclose(
        late.results.msd, full.results.msd[: len(late.results.msd)]
    )
    # a time window on top of the frame selection
    both = StrainMSD(frames, t_min=100.0).run(step=2)
    assert both.results.t_min == 100.0 and both.results.n_window_frames == [len(range(200, T, 2))]


def test_universe_round_trip_radii_ids_angles(frames):
    foam = FoamTrajectory.from_frames(frames)
    u = foam.universe()
    assert np.allclose(u.atoms.radii, frames[0].arrays["radii"])
    assert np.array_equal(u.atoms.ids, frames[0].get_tags())
    # a sheared box keeps its angles
    tilted = [f.copy() for f in frames[:5]]
    for f in tilted:
        cell = f.cell.array.copy()
        cell[1, 0] = 10.0
        f.set_cell(cell)
    ut = FoamTrajectory.from_frames(tilted).universe()
    assert ut.dimensions[5] == pytest.approx(np.degrees(np.arccos(10 / np.hypot(10, 50))), rel=1e-5)
    # the analyses take the Universe and its AtomGroups, mapped back to the exact data
    ref = StrainMSD(frames, t_min=None).run()
    assert np.allclose(StrainMSD(u, t_min=None).run().results.msd, ref.results.msd, rtol=1e-12)
    assert np.allclose(StressMSD(u, t_min=None).run().results.msd, StressMSD(frames, t_min=None).run().results.msd)
    sub = StrainMSD(u.atoms[:8], t_min=None).run()
    assert sub.results.n_reduced == [8]
    assert np.array_equal(sub.results.ids[0], frames[0].get_tags()[:8])


def test_a_foreign_universe_needs_radii_and_then_works(frames):
    pos = np.array([f.positions for f in frames])
    u = mda.Universe.empty(N, trajectory=True)
    dims = np.tile([50.0, 50, 50, 90, 90, 90], (T, 1))
    u.load_new(pos, format=MemoryReader, order="fac", dimensions=dims, dt=0.5)
    with pytest.raises(ValueError, match=r"add_TopologyAttr\('radii'"):
        StrainMSD(u, t_min=None).run()
    u.add_TopologyAttr("radii", frames[0].arrays["radii"])
    m = StrainMSD(u, t_min=None, rattlers="keep").run()
    ref = StrainMSD(frames, t_min=None, rattlers="keep").run()
    assert np.allclose(m.results.msd, ref.results.msd, rtol=1e-5)  # MDAnalysis keeps float32 coordinates
    with pytest.raises(ValueError, match="per-bubble stresses"):
        StressMSD(u, t_min=None).run()
    with pytest.raises(ValueError, match="no energies"):
        EnergyDrops(u).run()


def test_bubble_msd_runs_and_matches_the_wrapped_form(frames):
    b = BubbleMSD(frames, t_min=None).run()
    old = BubbleMSD(StrainMSD(frames, t_min=None).run(), StressMSD(frames, t_min=None).run())
    assert np.allclose(b.results.lagtimes, old.results.lagtimes)
    for g in range(3):
        assert np.allclose(b.results.tertiles["strain"]["msd"][g], old.by_tertile()["strain"]["msd"][g])
        assert np.allclose(b.results.tertiles["stress"]["msd"][g], old.by_tertile()["stress"]["msd"][g])
    a, y = b.msd_times_radius(b.results.lagtimes[-1])
    assert len(a) == len(y) == N


def test_default_window_adapts_to_short_runs_and_says_so(frames):
    runs = [FoamTrajectory.from_frames(frames)]  # ends at t = 150 < 360
    with pytest.warns(UserWarning, match="second half, t >= 75"):
        assert resolve_t_min("auto", runs) == 75.0
    with pytest.warns(UserWarning, match="second half"):
        m = StrainMSD(frames).run()
    assert m.results.t_min == 75.0
    long = [FoamTrajectory.from_frames(frames_from_arrays(np.zeros((3, 4, 3)), times=[0.0, 200.0, 400.0]))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_t_min("auto", long) == 180.0


def test_a_fit_without_enough_lags_says_why_and_what_to_change():
    few = frames_from_arrays(10 + np.cumsum(0.05 * RNG.standard_normal((40, 10, 3)), axis=0))
    m = StrainMSD(few, t_min=None).run()
    with pytest.raises(ValueError, match=r"statistics cut keeps 1 lag.*run longer.*frame_dt.*t_min"):
        m.fit()
