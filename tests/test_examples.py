"""Every figure script runs at the quick scale, so the examples cannot rot."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("fig_*.py"))


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_quick(script, tmp_path):
    out = subprocess.run(
        [sys.executable, str(script), "--scale", "quick", "--workers", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=900,
        env={**__import__("os").environ, "MPLBACKEND": "Agg"},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.stat().st_size > 10_000 for p in pngs)
    assert "ours" in out.stdout


def test_there_is_a_script_for_every_figure_of_the_paper():
    names = {p.stem for p in EXAMPLES}
    paper = {
        "avalanches",
        "msds",
        "stress_msds",
        "sqrheology",
        "qsreset",
        "reset",
        "rheology",
        "dr2a",
        "uis",
        "a2t",
        "dsdt",
        "msdsai",
    }
    assert {f"fig_{n}" for n in paper} <= names


def _fit_window_module():
    import importlib.util

    path = Path(__file__).parent.parent / "examples" / "fit_window.py"
    spec = importlib.util.spec_from_file_location("fit_window", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fit_window_reads_a_power_laws_slope_everywhere_and_a_crossovers_falling():
    import numpy as np

    fw = _fit_window_module()
    lag = np.arange(1, 400) * 0.5
    slopes = [s for *_, s in fw.local_slopes(lag, 3.0 * lag**1.37)]
    assert len(slopes) == len(fw.STARTS) and np.allclose(slopes, 1.37, atol=1e-12)
    assert fw.fit_over(lag, 3.0 * lag**0.88, 20.0, 63.0) == pytest.approx(0.88, abs=1e-12)
    crossover = [s for *_, s in fw.local_slopes(lag, lag**2 / (1 + lag / 10) ** 1.2)]  # 2 -> 0.8
    assert np.all(np.diff(crossover) < 0) and crossover[0] > 1.7 and crossover[-1] < 1.1


def test_fit_window_runs_on_trajectories(tmp_path):
    import json

    from ase_foam import BubbleCalculator
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.protocols import relaxed_foam

    paths = []
    for seed in (1, 2):
        atoms, _ = relaxed_foam(200, seed=seed)
        atoms.calc = BubbleCalculator()
        path = tmp_path / f"run{seed}.traj"
        RipeningDynamics(atoms, xi=0.05, frame_dt=0.2, trajectory=path).run_until(30.0)
        paths.append(str(path))
    out = tmp_path / "fw"
    done = subprocess.run(
        [sys.executable, str(Path(__file__).parent.parent / "examples" / "fit_window.py"), "--group", "xi = 0.05",
         *paths, "--t-min", "5", "--out", str(out)],
        capture_output=True, text=True, timeout=600, env={**__import__("os").environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.with_suffix(".json").read_text())["groups"]["xi = 0.05"]
    for name in ("StrainMSD", "StressMSD"):
        assert result[name]["local"] and len(result[name]["local_runs"]) == 2
        assert result[name]["si_fit"]["r2"] > 0.9  # three lags below tau_max = 0.03 x 25
    assert out.with_suffix(".png").stat().st_size > 10_000
