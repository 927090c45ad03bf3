"""ase-foam moduli and ase-foam shear, end to end on a tiny 2D foam."""

import json

import numpy as np
import pytest

from ase_foam import io as fio
from ase_foam.cli import main


@pytest.fixture(scope="module")
def foam_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("rheology") / "foam.traj"
    assert main(["build", "-n", "100", "--dim", "2", "--phi", "0.88", "--seed", "3", "-o", str(path)]) == 0
    return path


def test_moduli_command_checks_against_finite_strains(foam_path, tmp_path, capsys):
    out = tmp_path / "moduli.json"
    assert main(["moduli", str(foam_path), "--check", "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["G"] > 0 and data["B"] > data["G"]
    assert abs(data["finite_strain"]["G_rel_diff"]) < 1e-6
    assert abs(data["finite_strain"]["B_rel_diff"]) < 1e-6


def test_shear_command_oscillatory_steady_quasistatic_and_resume(foam_path, tmp_path, capsys):
    osc = tmp_path / "osc.traj"
    args = ["shear", str(foam_path), "--xi", "0.1", "--gamma0", "1e-5", "--omega", "3", "--periods", "4"]
    assert main(args + ["--no-ripening", "--integrator", "heun", "--dt", "0.002", "-o", str(osc)]) == 0
    text = capsys.readouterr().out
    summary = json.loads(text[text.index("{") :])
    assert summary["G_storage"] > 0 and 0 < summary["phase_deg"] < 90
    steady = tmp_path / "steady.traj"
    assert main(["shear", str(foam_path), "--rate", "0.01", "--t-end", "5", "--dt", "0.01", "-o", str(steady)]) == 0
    assert main(["shear", "--resume", str(steady), "--t-end", "10"]) == 0
    last = fio.read(steady, -1)
    assert last.info["shear_strain"] == pytest.approx(0.1) and last.info["time"] == pytest.approx(10)
    qs = tmp_path / "qs.traj"
    assert main(["shear", str(foam_path), "--quasistatic", "--rate", "1e-3", "--t-end", "3", "-o", str(qs)]) == 0
    frames = fio.read(qs, ":")
    assert [f.info["shear_strain"] for f in frames] == pytest.approx([0, 1e-3, 2e-3, 3e-3])
    assert np.all(np.isfinite([f.get_stress()[5] for f in frames]))


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--rate", "nan", "--t-end", "1"], "finite"),
        (["--t-end", "1"], "needs --rate"),
        (["--rate", "1e-3", "--gamma0", "1e-3", "--omega", "1", "--t-end", "1"], "not both"),
        (["--rate", "1e-3", "--t-end", "1", "--integrator", "rk4", "--dt", "0.01"], None),
    ],
)
def test_shear_command_bad_input(foam_path, tmp_path, capsys, extra, match):
    rc = main(["shear", str(foam_path), "-o", str(tmp_path / "x.traj")] + extra)
    if match is None:
        assert rc == 0
    else:
        assert rc == 2 and match in capsys.readouterr().err
