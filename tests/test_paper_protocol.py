"""The paper's protocol choices: seed-to-seed fit error bars, auto integrator by size, the BDF2 method name."""

import numpy as np
import pytest
from synthetic import fbm, frames_from_arrays

from ase_foam import BubbleCalculator
from ase_foam.analysis import StrainMSD
from ase_foam.autoselect import choose_integrator
from ase_foam.dynamics import make_ripening
from ase_foam.protocols import relaxed_foam
from ase_foam.quasistatic import ImplicitRipening


def test_fit_runs_gives_each_seed_its_exponent_over_the_common_window():
    rng = np.random.default_rng(5)
    T, N = 400, 30
    runs = [frames_from_arrays(20 + 0.1 * fbm(T - 1, h, 3 * N, rng).reshape(T, N, 3)) for h in (0.6, 0.7, 0.8)]
    m = StrainMSD(runs, t_min=None).run()
    fit = m.fit()
    per_seed = m.fit_runs()
    assert len(per_seed) == 3
    assert np.all(np.diff(per_seed) > 0.1)  # the Hurst exponents order the seeds: 2H = 1.2, 1.4, 1.6
    assert per_seed == pytest.approx([1.2, 1.4, 1.6], abs=0.15)
    assert per_seed.mean() == pytest.approx(fit.exponent, abs=0.15)


def test_auto_compares_records_of_several_sizes_by_cost_per_bubble():
    def rules(implicit_wall):
        return {
            "n": 250,
            "rules": [
                dict(xi=1e-3, method="euler", dt_over_paper=1.0, rtol=None, wall_per_time=1.0, short_horizon=1e-7,
                     statistics_error=1e-7, within_error_bars=True, stable=True),
                dict(xi=1e-3, method="euler", dt_over_paper=2.0, rtol=None, wall_per_time=0.5, short_horizon=1e-6,
                     statistics_error=1e-6, within_error_bars=True, stable=True),
                dict(xi=1e-3, n=1000, method="euler", dt_over_paper=1.0, rtol=None, wall_per_time=4.0,
                     short_horizon=1e-7, statistics_error=None, within_error_bars=True, stable=True),
                dict(xi=1e-3, n=1000, method="implicit", dt_over_paper=None, rtol=3e-4, wall_per_time=implicit_wall,
                     short_horizon=1e-4, statistics_error=None, within_error_bars=True, stable=True),
            ],
        }  # fmt: skip

    cheap = choose_integrator(1e-3, 300, 1e-3, rules=rules(1.0))  # 1e-3 per bubble against Euler@2x's 2e-3
    assert cheap.method == "implicit" and cheap.rtol == 3e-4
    assert "N = 1000" in cheap.reason and "4.0x cheaper" in cheap.reason  # against the paper's Euler at its own N
    dear = choose_integrator(1e-3, 3000, 1e-3, rules=rules(3.0))  # 3e-3 per bubble: Euler at 2x wins
    assert (dear.method, dear.dt) == ("euler", pytest.approx(2e-4))
    assert "N = 250" in dear.reason and "2.0x cheaper" in dear.reason


def test_make_ripening_knows_bdf2():
    atoms, _ = relaxed_foam(200, seed=8)
    atoms.calc = BubbleCalculator()
    dyn = make_ripening(atoms, xi=1e-3, integrator="bdf2", atol=1e-3)
    assert isinstance(dyn, ImplicitRipening) and dyn.order == 2 and dyn.atol == 1e-3
    dyn.run_until(0.2)
    assert dyn.todict()["order"] == 2


def test_cli_ripens_with_bdf2_and_resumes_it(tmp_path, monkeypatch):
    from ase_foam import io as fio
    from ase_foam.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["build", "-n", "60", "--dim", "2", "--phi", "0.9", "--seed", "3", "-o", "foam.traj"]) == 0
    argv = ["ripen", "foam.traj", "--xi", "0.01", "--integrator", "bdf2", "--frame-dt", "0.5", "-o", "run.traj"]
    assert main([*argv, "--t-end", "1", "--no-progress"]) == 0
    assert fio.read("run.traj", -1).info["dynamics"]["order"] == 2
    assert main(["ripen", "--resume", "run.traj", "--t-end", "2", "--no-progress"]) == 0
    last = fio.read("run.traj", -1)
    assert last.info["time"] == 2.0 and last.info["dynamics"]["order"] == 2
    # switching back to backward Euler on resume is an override, recorded
    assert main(["ripen", "--resume", "run.traj", "--integrator", "implicit", "--t-end", "3", "--no-progress"]) == 0
    assert fio.read("run.traj", -1).info["dynamics"]["order"] == 1


def test_gallery_gets_a_scales_column_once():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent.parent / "examples"))
    from gallery_add_scale import add_column

    page = "\n".join(
        [
            "## Fig. MSDs",
            "![Fig. MSDs](img/fig_msds.png)",
            "",
            "| quantity | ours (laptop) | paper |",
            "|---|---|---|",
            "| a, xi=0.001 | 1.7 | 1.36 |",
            "| b, xi=0.001 | 1.59 | 0.88 |",
            "",
            "Command: `...`",
        ]
    )
    numbers = {"fig_msds": {"a, xi=0.001": {"ours": 1.66, "paper": 1.36}, "a, QR": {"ours": 1.32, "paper": 1.36}}}
    once = add_column(page, "paper", numbers)
    assert "| quantity | ours (laptop) | ours (paper) | paper |" in once
    assert "| a, xi=0.001 | 1.7 | 1.66 | 1.36 |" in once and "| b, xi=0.001 | 1.59 | - | 0.88 |" in once
    assert "| a, QR | - | 1.32 | 1.36 |" in once
    numbers["fig_msds"]["a, xi=0.001"]["ours"] = 1.65
    twice = add_column(once, "paper", numbers)
    assert twice.count("ours (paper)") == 1 and "| a, xi=0.001 | 1.7 | 1.65 | 1.36 |" in twice
    assert twice.count("| a, QR |") == 1
