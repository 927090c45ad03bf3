"""Analyses against analytic and synthetic truth."""

import numpy as np
import pytest
from synthetic import fbm, frames_from_arrays

from ase_foam.analysis import (
    BubbleMSD,
    Coordination,
    EnergyDrops,
    FoamTrajectory,
    PathMSD,
    StrainMSD,
    StressMSD,
    fit_power_law,
    mason_modulus,
    rheology_exponent,
    slope_at,
    statistics_cut,
)

RNG = np.random.default_rng(2024)


def test_statistics_cut_follows_the_paper():
    # 1001 frames span 1000 intervals: 3 * floor(1000 / lag) >= 100  ->  lag <= 29 (30 gives 99)
    assert statistics_cut(1001) == 29
    assert statistics_cut(1001, min_samples=300) == 10
    assert statistics_cut(2) == 0


def test_ballistic_and_diffusive_slopes():
    T, N = 1001, 40
    t = np.arange(T)[:, None, None]
    v = RNG.standard_normal((1, N, 3))
    ballistic = frames_from_arrays(10 + 0.01 * v * t)
    walk = frames_from_arrays(10 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0))
    for frames, slope in ((ballistic, 2.0), (walk, 1.0)):
        m = StrainMSD(frames, t_min=None).run()
        assert m.results.tau_max == 29
        assert m.results.lagtimes[0] == 1 and m.results.lagtimes[-1] == 29
        assert m.fit(decades=1.0).exponent == pytest.approx(slope, abs=0.06)
    # ballistic MSD is exactly |v|^2 tau^2 * 1e-4
    m = StrainMSD(ballistic, t_min=None).run()
    assert np.allclose(m.results.msd, 1e-4 * np.mean(np.sum(v**2, axis=-1)) * m.results.lagtimes**2)


@pytest.mark.parametrize("hurst", [0.3, 0.7])
def test_fractional_brownian_motion_gives_2h(hurst):
    T, N = 2001, 60
    x = fbm(T - 1, hurst, 3 * N, RNG).reshape(T, N, 3)
    m = StrainMSD(frames_from_arrays(20 + 0.1 * x), t_min=None).run()
    fit = m.fit(decades=1.0)
    assert fit.exponent == pytest.approx(2 * hurst, abs=0.08)
    assert fit.r2 > 0.99


def test_strain_msd_agrees_with_direct_computation_and_uses_reduced_ensemble():
    T, N = 301, 30
    pos = 10 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0)
    frames = frames_from_arrays(pos)
    # two rattlers: excluded from the reduced ensemble
    for f in frames:
        f.info["coordination"][[3, 7]] = 2
    m = StrainMSD(frames, t_min=None).run()
    keep = np.setdiff1d(np.arange(N), [3, 7])
    lag = 5
    direct = np.mean(np.sum((pos[lag:, keep] - pos[:-lag, keep]) ** 2, axis=-1))
    k = int(np.flatnonzero(m.results.lagtimes == lag)[0])
    assert m.results.msd[k] == pytest.approx(direct, rel=1e-10)
    assert m.results.n_reduced == [28]
    assert 3 not in m.results.ids[0] and 7 not in m.results.ids[0]


def test_removals_mid_trajectory_do_not_corrupt_the_reduced_ensemble():
    T, N = 201, 20
    pos = 10 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0)
    ids_all = np.arange(100, 100 + N)
    positions, ids = [], []
    for t in range(T):
        alive = np.ones(N, dtype=bool)
        if t >= 50:
            alive[4] = False  # bubble 104 vanishes at t = 50
        if t >= 120:
            alive[11] = False
        positions.append(pos[t, alive])
        ids.append(ids_all[alive])
    frames = frames_from_arrays(positions, radii=None, ids=ids)
    foam = FoamTrajectory.from_frames(frames)
    assert foam.alive.shape == (T, N)
    assert foam.alive[:, 4].sum() == 50
    m = StrainMSD(frames, t_min=None).run()
    survivors = np.setdiff1d(np.arange(N), [4, 11])
    assert sorted(m.results.ids[0]) == sorted(ids_all[survivors])
    direct = np.mean(np.sum((pos[3:, survivors] - pos[:-3, survivors]) ** 2, axis=-1))
    assert m.results.msd[2] == pytest.approx(direct, rel=1e-10)
    # a window after the first removal keeps more bubbles alive throughout
    late = StrainMSD(frames, t_min=60, t_max=110).run()
    assert late.results.n_reduced == [N - 1]


def test_stress_msd_pools_off_diagonal_components():
    T, N = 501, 25
    sig = np.zeros((T, N, 6))
    D = 0.01
    sig[:, :, 3:] = np.cumsum(np.sqrt(2 * D) * RNG.standard_normal((T, N, 3)), axis=0)
    sig[:, :, :3] = 5.0 * RNG.standard_normal((T, N, 3))  # diagonal noise: must not enter
    frames = frames_from_arrays(10 + np.zeros((T, N, 3)), stresses=sig)
    m = StressMSD(frames, t_min=None).run()
    # per component: <(d sigma)^2> = 2 D tau
    assert np.allclose(m.results.msd, 2 * D * m.results.lagtimes, rtol=0.15)
    assert m.fit().exponent == pytest.approx(1.0, abs=0.1)


def test_path_msd_straight_line_and_random_walk():
    T, N = 400, 10
    direction = RNG.standard_normal((N, 3))
    straight = 10 + np.arange(T)[:, None, None] * 0.01 * direction[None]
    p = PathMSD(frames_from_arrays(straight), t_min=None, stress=False).run()
    # per pair Delta R^2 = Delta s^2 exactly; bin averages differ from it by the bin width only
    assert p.results.fractal_dimension == pytest.approx(1.0, abs=2e-3)
    assert np.allclose(p.results.dR2, p.results.ds**2, rtol=0.03)
    walks = [frames_from_arrays(10 + np.cumsum(0.02 * RNG.standard_normal((T, N, 3)), axis=0)) for _ in range(4)]
    p = PathMSD(walks, t_min=None, stress=False).run()
    # away from the longest separations, where a run holds few independent pairs
    s_total = p.results.ds.max()
    fit = p.fit(xmin=s_total / 100, xmax=s_total / 5)
    assert 2.0 / fit.exponent == pytest.approx(2.0, abs=0.1)
    # Delta s grows linearly with the lag for a stationary walk (SI Fig. dsdt)
    assert fit_power_law(p.results.lag_times, p.results.ds_vs_tau, decades=2).exponent == pytest.approx(1.0, abs=0.02)


def test_path_msd_is_binned_in_blocks_without_an_m_by_m_matrix():
    T, N = 300, 5
    walk = 10 + np.cumsum(0.02 * RNG.standard_normal((T, N, 3)), axis=0)
    frames = frames_from_arrays(walk)
    a = PathMSD(frames, t_min=None, stress=False, block=7).run()
    b = PathMSD(frames, t_min=None, stress=False, block=1000).run()
    assert np.allclose(a.results.dR2, b.results.dR2, rtol=1e-9)
    assert a.results.counts.sum() <= T * (T - 1) // 2


def test_path_msd_occupancy_rule_over_seeds():
    T, N = 200, 5
    runs = [frames_from_arrays(10 + np.cumsum(0.02 * RNG.standard_normal((T, N, 3)), axis=0)) for _ in range(3)]
    p = PathMSD(runs, t_min=None, stress=False, min_count=4).run()
    assert np.all(p.results.counts >= 4)
    assert p.results.dR2_runs.shape[0] == 3


def test_mason_modulus_is_exact_for_pure_power_laws():
    tau = np.logspace(-1, 3, 60)
    a, b = 1.36, 0.88
    omega, G = mason_modulus(tau, 0.1 * tau**a, 3.0 * tau**b)
    fit = fit_power_law(omega, G, decades=None)
    assert fit.exponent == pytest.approx(rheology_exponent(a, b), abs=1e-9)
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)
    assert slope_at(omega, G, 0.02) == pytest.approx(0.24, abs=1e-9)


def test_mason_crossover_from_elastic_plateau():
    tau = np.logspace(-2, 3, 80)
    # both MSDs ballistic (tau^2) at short times: elastic plateau at high frequency
    strain = tau**2 / (1 + tau)
    stress = tau**2 / (1 + tau**1.5)
    omega, G = mason_modulus(tau, strain, stress)
    hi = omega > 30
    assert abs(fit_power_law(omega[hi], G[hi], decades=None).exponent) < 0.1


def test_energy_drops_gaussian_versus_heavy_tailed():
    n = 20000
    u = 10.0 * (1 + 1e-3 * RNG.standard_normal(n))
    gauss = EnergyDrops(u).run()
    assert gauss.results.classification == "gaussian"
    assert abs(gauss.results.excess_kurtosis) < 0.5
    # avalanches: rare large releases (Pareto sizes) on a slowly loading energy
    e = [10.0]
    for _ in range(n):
        if RNG.random() < 0.02:
            e.append(e[-1] * (1 - min(0.2, 1e-3 * RNG.pareto(1.5))))
        else:
            e.append(e[-1] * (1 + 1e-5))
    heavy = EnergyDrops(np.array(e)).run()
    assert heavy.results.classification == "heavy"
    assert heavy.results.excess_kurtosis > 10
    assert heavy.results.max_drop > 0.01
    assert np.all(heavy.results.drops > 0)


def test_bubble_msd_tertiles_and_radius_scaling():
    T, N = 201, 30
    radii = np.linspace(0.3, 1.5, N)
    # tracer-like motion: diffusivity ~ 1/a, so MSD * a is flat
    steps = RNG.standard_normal((T, N, 3)) * np.sqrt(0.01 / radii)[None, :, None]
    frames = frames_from_arrays(10 + np.cumsum(steps, axis=0), radii=radii)
    strain = StrainMSD(frames, t_min=None).run()
    bm = BubbleMSD(strain)
    a, msd_a = bm.msd_times_radius(1.0)
    assert np.allclose(a, radii)
    assert abs(fit_power_law(a, msd_a, decades=None).exponent) < 0.3
    t = bm.by_tertile()["strain"]
    assert t["msd"][0][-1] > t["msd"][1][-1] > t["msd"][2][-1]  # small bubbles move most


def test_coordination_and_radius_series_on_a_real_run(tmp_path):
    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.protocols import relaxed_foam

    atoms, _ = relaxed_foam(250, seed=31)
    atoms.calc = BubbleCalculator()
    path = tmp_path / "run.traj"
    dyn = RipeningDynamics(atoms, xi=0.01, trajectory=path, loginterval=100)
    dyn.run(1000)
    dyn.close()
    c = Coordination(path).run()
    r = c.results
    assert len(r.time[0]) == 11
    assert np.all(r.mean_z[0] > 4) and np.all(r.z_minus_zc[0] == r.mean_z[0] - 6)
    assert np.all((r.rattler_fraction[0] >= 0) & (r.rattler_fraction[0] < 0.5))
    assert r.z_autocorrelation[0][0] == pytest.approx(1.0)
    assert np.allclose(r.a2[0], r.mean_radius[0] ** 2)
    # coordination computed from the frames agrees with the calculator
    foam = FoamTrajectory.load(path)
    z = foam.coordination_numbers()
    last = foam.alive[-1]
    assert np.array_equal(z[-1, last], atoms.calc.get_coordination(atoms))


def test_mean_energy_at_matched_radius_and_radius_distribution():
    from ase_foam.analysis import mean_energy_at, radius_distribution

    T, N = 50, 40
    spread = 1 + 0.3 * np.linspace(-1, 1, N)  # the same shape of P(a/<a>) in every frame
    radii = np.linspace(0.5, 0.9, T)[:, None] * spread[None, :]  # <a> grows from 0.5 to 0.9
    energy = np.linspace(1.0, 2.0, T) * N
    frames = frames_from_arrays(10 + np.zeros((T, N, 3)), radii=radii, energy=energy)
    u, _ = mean_energy_at([frames], a2_target=0.49, tolerance=0.02)
    k = np.abs(radii.mean(axis=1) ** 2 - 0.49) <= 0.02 * 0.49
    assert k.any() and u == pytest.approx(np.linspace(1.0, 2.0, T)[k].mean())
    with pytest.raises(ValueError, match="no frame"):
        mean_energy_at([frames], a2_target=5.0)
    x, p = radius_distribution(FoamTrajectory.from_frames(frames), bins=6)
    width = x[1] - x[0]
    assert np.sum(p) * width == pytest.approx(1.0)
    assert x.min() > 0.6 and x.max() < 1.4  # a/<a> spans 0.7 .. 1.3 in every frame


def test_fits_use_the_si_windows_and_its_r2_acceptance():
    T, N = 1001, 30
    sig = np.zeros((T, N, 6))
    sig[:, :, 3:] = np.cumsum(0.1 * RNG.standard_normal((T, N, 3)), axis=0)
    frames = frames_from_arrays(10 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0), stresses=sig)
    strain = StrainMSD(frames, t_min=None).run()
    stress = StressMSD(frames, t_min=None).run()
    tau_max = strain.results.tau_max
    # SI: strain over the last decade; stress over the half decade with the same lower limit
    lo, hi = strain.fit().xrange
    assert lo == pytest.approx(tau_max / 10, rel=0.15) and hi == tau_max
    lo_s, hi_s = stress.fit().xrange
    assert lo_s == pytest.approx(lo) and hi_s <= tau_max / 10**0.5 + 1e-9
    assert stress.fit(window="last").xrange[1] == tau_max  # our former choice, kept as an option
    assert strain.fit().accepted
    # a curve with a kink is not a power law: the fit says so instead of passing silently
    x = np.arange(1, 30, dtype=float)
    kinked = np.where(x < 8, x**0.2, (8**0.2) * (x / 8) ** 3)
    fake = StrainMSD(frames, t_min=None)
    fake.results.lagtimes, fake.results.msd = x, kinked
    with pytest.warns(UserWarning, match="R\\^2"):
        fit = fake.fit()
    assert not fit.accepted


def test_msd_times_radius_refuses_a_lag_beyond_the_cut():
    T, N = 101, 20
    frames = frames_from_arrays(10 + np.cumsum(0.05 * RNG.standard_normal((T, N, 3)), axis=0))
    bm = BubbleMSD(StrainMSD(frames, t_min=None).run())
    with pytest.raises(ValueError, match="tau_max"):
        bm.msd_times_radius(50.0)
