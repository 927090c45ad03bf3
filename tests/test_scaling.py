"""DynamicalScaling on synthetic runs with known answers."""

import numpy as np
import pytest
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator

from ase_foam.analysis import FoamTrajectory
from ase_foam.analysis.scaling import DynamicalScaling


def synthetic_run(seed: int, broaden: float = 0.0, k: float = 0.01, n: int = 200, t_end: float = 50.0):
    """<a>^2 = <a_0>^2 (1 + k t) with a fixed shape (broaden = 0), or a shape that widens with t."""
    rng = np.random.default_rng(seed)
    a0 = rng.weibull(1.75, n) * 0.73 + 0.05
    frames = []
    for t in np.arange(0.0, t_end, 1.0):
        x = a0 / a0.mean()
        x = 1 + (x - 1) * (1 + broaden * t)
        a = np.clip(x, 0.01, None) * a0.mean() * np.sqrt(1 + k * t)
        f = Atoms(f"X{n}", positions=rng.random((n, 3)) * 20, cell=[20, 20, 20], pbc=True)
        f.set_tags(np.arange(n))
        f.arrays["radii"] = a
        f.info["time"] = float(t)
        f.calc = SinglePointCalculator(f, energy=1e-3 * n)
        frames.append(f)
    return FoamTrajectory.from_frames(frames)


def test_a_self_similar_run_shows_no_drift():
    runs = [synthetic_run(s) for s in range(3)]
    d = DynamicalScaling(runs, t_min=10).run()
    r = d.results
    a0sq = np.mean([run.radii[0].mean() ** 2 for run in runs])
    assert r.a2_slope[0] == pytest.approx(0.01 * a0sq, rel=1e-2)
    assert r.a2_slope_halves[0][0] == pytest.approx(r.a2_slope_halves[1][0], rel=1e-2)
    for key in ("u_per_bubble", "polydispersity", "amax_ratio"):
        assert abs(r.drift[key][0]) < 1e-9
    assert r.ks < 0.01  # the scaled radii are the same at every time (up to round-off ties)
    assert r.window == (10.0, 49.0)
    summary = d.summary()
    assert summary["seeds"] == 3 and "t_at_a2_0.49" in summary


def test_a_widening_distribution_is_not_scaling():
    runs = [synthetic_run(s, broaden=0.02, n=1000) for s in range(3)]
    r = DynamicalScaling(runs, t_min=10).run().results
    assert r.drift["polydispersity"][0] > 0.005 and r.drift["amax_ratio"][0] > 0.002
    assert r.ks > 3 * r.ks_seeds  # start vs end well beyond the seed-to-seed noise


def test_first_passage_of_the_reference_size_and_bad_windows():
    runs = [synthetic_run(s, k=0.05) for s in range(2)]
    r = DynamicalScaling(runs, a2_reference=0.7).run().results
    t, a2 = r.a2_mean
    assert 0 < r.t_a2 < 49
    assert a2[t < r.t_a2].max() < 0.7 <= np.interp(r.t_a2, t, a2)
    with pytest.raises(ValueError, match="empty window"):
        DynamicalScaling(runs, t_min=100).run()
