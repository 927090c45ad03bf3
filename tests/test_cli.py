"""The ase-foam command line, end to end on a tiny system."""

import json
import math

import numpy as np
import pytest

from ase_foam import io as fio
from ase_foam.cli import main


def _png_ok(path):
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_build_ripen_analyse_show(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    assert main(["build", "-n", "120", "--dim", "2", "--phi", "0.9", "--seed", "3", "-o", "foam.traj"]) == 0
    foam = fio.read("foam.traj")
    assert len(foam) == 120 and "radii" in foam.arrays
    assert (
        main(
            [
                "ripen",
                "foam.traj",
                "--xi",
                "0.05",
                "--t-end",
                "40",
                "--frame-dt",
                "0.25",
                "-o",
                "run.traj",
                "--no-progress",
            ]
        )
        == 0
    )
    frames = fio.read("run.traj", ":")
    assert len(frames) == 161 and frames[-1].info["time"] == pytest.approx(40.0)
    assert main(["analyse", "run.traj", "--t-min", "10", "-o", "out"]) == 0
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert math.isfinite(res["strain_exponent"]["a"]) and math.isfinite(res["fractal_dimension"])
    assert all(math.isfinite(x) for x in res["strain_msd"]["msd"])
    assert _png_ok(tmp_path / "out" / "analysis.png")
    assert main(["show", "run.traj", "--color-by", "pressure", "-o", "snap.png"]) == 0
    assert _png_ok(tmp_path / "snap.png")
    assert main(["show", "run.traj", "--extxyz", "run.xyz"]) == 0
    text = (tmp_path / "run.xyz").read_text().splitlines()
    assert "radius:R:1" in text[1]


def test_resume_after_interruption_and_config_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "study.toml").write_text("[build]\nn = 100\ndim = 2\nseed = 5\n[ripen]\nxi = 0.05\nt_end = 10\n")
    assert main(["build", "--config", "study.toml", "-o", "foam.traj"]) == 0
    assert len(fio.read("foam.traj")) == 100
    assert main(["ripen", "foam.traj", "--config", "study.toml", "-o", "run.traj", "--no-progress"]) == 0
    assert fio.read("run.traj").info["time"] == pytest.approx(10.0)
    # command-line flags beat the file
    assert main(["ripen", "--resume", "run.traj", "--t-end", "15", "--no-progress"]) == 0
    frames = fio.read("run.traj", ":")
    assert frames[-1].info["time"] == pytest.approx(15.0)
    times = [f.info["time"] for f in frames]
    assert times == sorted(times) and len(set(times)) == len(times)


def test_bad_input_exits_with_a_message(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["ripen", "--xi", "-1", "-n", "100", "--dim", "2", "--no-progress"]) == 2
    assert "xi=" in capsys.readouterr().err
    (tmp_path / "junk.traj").write_bytes(b"not a trajectory")
    assert main(["analyse", "junk.traj"]) == 2
    assert "not a readable" in capsys.readouterr().err


def test_quench_and_inherent_structures(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["build", "-n", "100", "--dim", "2", "--seed", "1", "-o", "foam.traj"]) == 0
    assert main(["quench", "foam.traj", "--seed", "2", "-o", "min.traj"]) == 0
    m = fio.read("min.traj")
    assert np.array_equal(m.arrays["radii"], fio.read("foam.traj").arrays["radii"])
    assert main(["ripen", "foam.traj", "--xi", "0.05", "--t-end", "3", "-o", "run.traj", "--no-progress"]) == 0
    assert main(["is", "run.traj", "--every", "2", "-o", "is.json", "--no-progress"]) == 0
    data = json.loads((tmp_path / "is.json").read_text())
    assert len(data["U_IS"]) == 2 and all(u_is <= u + 1e-15 for u, u_is in zip(data["U"], data["U_IS"], strict=True))
    assert main(["is", "run.traj", "--every", "2", "-o", "is_cg.json", "--no-progress", "--minimizer", "fire+cg"]) == 0
    cg = json.loads((tmp_path / "is_cg.json").read_text())
    assert np.allclose(cg["U_IS"], data["U_IS"], rtol=1e-6, atol=1e-12)  # the same minima
    assert sum(cg["steps"]) <= sum(data["steps"])


def test_ctrl_c_stops_cleanly_and_the_run_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "MPLBACKEND": "Agg"}
    cmd = [
        sys.executable,
        "-m",
        "ase_foam.cli",
        "ripen",
        "-n",
        "250",
        "--seed",
        "2",
        "--xi",
        "0.001",
        "--t-end",
        "50",
        "--frame-dt",
        "0.5",
        "-o",
        "run.traj",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    traj = tmp_path / "run.traj"
    deadline = time.time() + 120
    while time.time() < deadline and not (traj.exists() and fio.count_frames(traj) >= 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "--resume" in out
    n = fio.count_frames(traj)
    assert n >= 3
    t_stop = fio.read(traj).info["time"]
    assert main(["ripen", "--resume", str(traj), "--duration", "1", "--no-progress"]) == 0
    frames = fio.read(traj, ":")
    assert frames[-1].info["time"] == pytest.approx(t_stop + 1.0)
