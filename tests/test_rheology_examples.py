"""The rheology example scripts run at their quick scale, so they cannot rot (outputs go to tmp_path)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.mark.parametrize("name", ["rheology_moduli", "rheology_oscillatory", "rheology_flow"])
def test_rheology_example_quick(name, tmp_path):
    results = tmp_path / f"{name}.json"
    cmd = [sys.executable, str(EXAMPLES / f"{name}.py"), "--scale", "quick"]
    if name == "rheology_moduli":
        cmd += ["--out", str(results)]
    else:
        cmd += ["--out", str(tmp_path), "--results", str(results)]
    if name == "rheology_oscillatory":
        cmd += ["--workdir", str(tmp_path / "runs")]
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env={**__import__("os").environ, "MPLBACKEND": "Agg"}
    )
    assert out.returncode == 0, out.stderr[-3000:]
    data = json.loads(results.read_text())
    assert data["scale"] == "quick"
    if name == "rheology_moduli":
        assert all(abs(r["G_rel_diff"]) < 1e-6 for r in data["rows"])
    else:
        assert list(tmp_path.glob("*.png"))
