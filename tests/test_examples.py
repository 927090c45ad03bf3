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
