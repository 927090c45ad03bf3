"""The command line's clock, resume overrides, early validation and on-screen messages."""

import json
import time

import numpy as np
import pytest

from ase_foam import io as fio
from ase_foam.cli import main
from ase_foam.workflows import paper_comparison


@pytest.fixture
def old_run(tmp_path, monkeypatch):
    """A 2D foam ripened from t = 0 to 3, frames every 0.5 (seconds to build)."""
    monkeypatch.chdir(tmp_path)
    assert main(["build", "-n", "60", "--dim", "2", "--phi", "0.9", "--seed", "3", "-o", "foam.traj"]) == 0
    args = ["ripen", "foam.traj", "--xi", "0.05", "--t-end", "3", "--frame-dt", "0.5", "-o", "old.traj"]
    assert main([*args, "--no-progress"]) == 0
    return tmp_path / "old.traj"


def test_branching_from_a_saved_frame_keeps_the_clock(old_run, capsys):
    capsys.readouterr()
    # --t-end is absolute: an end before the frame's time is an error, and nothing is written
    assert main(["ripen", "old.traj", "--xi", "0.01", "--t-end", "2", "-o", "new.traj"]) == 2
    err = capsys.readouterr().err
    assert "before it starts" in err and "t = 3" in err and "--duration" in err
    assert not (old_run.parent / "new.traj").exists()
    # with the progress bar on (it crashed here), from an earlier frame, for a duration
    argv = ["ripen", "old.traj", "--frame", "2", "--xi", "0.05", "--duration", "1", "--frame-dt", "0.5"]
    assert main([*argv, "-o", "new.traj"]) == 0
    assert [f.info["time"] for f in fio.read("new.traj", ":")] == [1.0, 1.5, 2.0]
    assert "t=2.0/2.0" in capsys.readouterr().err  # the bar runs from the frame's time to the end
    assert main(["ripen", "old.traj", "--t-end", "5", "--duration", "1", "-o", "x.traj", "--no-progress"]) == 2
    assert "not both" in capsys.readouterr().err


def test_resume_honours_overrides_and_records_them(old_run, capsys):
    argv = ["ripen", "--resume", "old.traj", "--xi", "0.5", "--integrator", "rk4", "--duration", "1"]
    assert main([*argv, "--no-progress", "--log", "run.log"]) == 0
    assert "xi 0.05 -> 0.5" in capsys.readouterr().out
    frames = fio.read(old_run, ":")
    times = [f.info["time"] for f in frames]
    assert times == [0.5 * k for k in range(9)]  # evenly spaced across the change
    params = [f.info["dynamics"] for f in frames]
    assert {p["xi"] for p in params[:7]} == {0.05} and {p["integrator"] for p in params[:7]} == {"euler"}
    assert {p["xi"] for p in params[7:]} == {0.5} and {p["integrator"] for p in params[7:]} == {"rk4"}
    # to another family of integrator, and a plain resume keeps the last settings
    assert (
        main(["ripen", "--resume", "old.traj", "--integrator", "implicit", "--duration", "0.5", "--no-progress"]) == 0
    )
    assert fio.read(old_run).info["dynamics"]["type"] == "implicit-ripening"
    assert main(["ripen", "--resume", "old.traj", "--duration", "0.5", "--no-progress"]) == 0
    last = fio.read(old_run)
    assert last.info["time"] == pytest.approx(5.0) and last.info["dynamics"]["xi"] == 0.5
    # options that would build another foam are refused, not ignored
    assert main(["ripen", "--resume", "old.traj", "-n", "30", "--duration", "1"]) == 2
    assert "--resume continues the foam" in capsys.readouterr().err


def test_arguments_are_checked_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for bad, word in (
        (["--xi", "-1"], "xi="),
        (["--xi", "0"], "quasistatic"),
        (["--frame-dt", "0"], "frame_dt"),
        (["--properties", "energies,radii"], "unknown"),
        (["--duration", "-2"], "duration"),
        (["--phi", "1.5"], "phi"),
    ):
        start = time.perf_counter()
        assert main(["ripen", "-n", "300", "--no-progress", *bad]) == 2, bad
        out = capsys.readouterr()
        assert word in out.err and "relaxed" not in out.out, bad
        assert time.perf_counter() - start < 5.0  # no 300-bubble relaxation first
    assert not list(tmp_path.glob("*.traj"))
    # a 2D foam at the 3D default phi is unjammed: said before and after building it
    assert main(["build", "-n", "40", "--dim", "2", "--seed", "1", "-o", "f2.traj"]) == 0
    err = capsys.readouterr().err
    assert "jam near phi = 0.84" in err and "unjammed" in err


def test_analyse_prints_why_numbers_are_missing(old_run, capsys):
    assert main(["analyse", "old.traj", "-o", "out"]) == 0
    captured = capsys.readouterr()
    res = json.loads((old_run.parent / "out" / "results.json").read_text())
    assert res["warnings"] and all(w in captured.err for w in res["warnings"])
    assert "statistics cut" in captured.err and "second half" in captured.err
    assert res["t_min"] == 1.5


def test_inherent_structures_progress_bar_has_a_total(old_run, capsys):
    capsys.readouterr()
    assert main(["is", "old.traj", "--every", "3", "-o", "is.json"]) == 0
    assert "3/3" in capsys.readouterr().err


def test_the_demo_compares_with_the_paper_only_at_matching_xi():
    assert "paper, low xi" in paper_comparison("a", 1.4, 1e-4)
    high = paper_comparison("a", 1.964, 0.01)
    assert "no paper value applies" in high and "(paper" not in high and "1.36 holds for xi <= 0.001" in high


def test_dynamics_log_of_the_cli_ends_with_the_stop_reason(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["build", "-n", "30", "--dim", "2", "--phi", "0.9", "--seed", "1", "-o", "f.traj"]) == 0
    argv = ["ripen", "f.traj", "--xi", "0.05", "--t-end", "400", "--frame-dt", "5", "-o", "r.traj"]
    assert main([*argv, "--no-progress", "--log", "r.log"]) == 0
    last = (tmp_path / "r.log").read_text().splitlines()[-1]
    assert last.startswith("# stopped at t") and "multiple_contacts" in last
    t_stop = float(last.split("t = ")[1].split()[0])
    assert t_stop < 400 and np.isfinite(t_stop)
