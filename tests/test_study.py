"""Studies on a LocalCluster of 2 workers: completion, resume, failures, killed workers."""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from ase_foam import io as fio
from ase_foam.study import RunSpec, Study, execute_run, expand

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", env={"NUMBA_NUM_THREADS": "1"}
    )
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def _study(tmp_path, runs, retries=2):
    specs = []
    for entry in runs:
        specs.extend(expand(entry, {"n": 250, "radii_seed": 3, "frame_dt": 0.5}))
    return Study(specs, tmp_path / "study", name="t", retries=retries)


def test_expand_and_stable_ids():
    specs = expand({"protocol": "ripen", "xi": [1e-3, 1e-2], "seed": [0, 1]}, {"n": 100})
    assert len(specs) == 4
    again = expand({"protocol": "ripen", "xi": [1e-3, 1e-2], "seed": [0, 1]}, {"n": 100})
    assert [s.run_id for s in specs] == [s.run_id for s in again]
    assert len({s.run_id for s in specs}) == 4
    assert specs[0].run_id.startswith("ripen-xi0.001-seed0-")
    with pytest.raises(ValueError, match="protocol"):
        expand({"protocol": "anneal"}, {})


def test_study_completes_reruns_do_nothing_and_failures_are_reported(tmp_path, client):
    study = _study(
        tmp_path,
        [
            {"protocol": "ripen", "xi": 0.05, "seed": [0, 1], "t_end": 3},
            {"protocol": "ripen", "xi": -1.0, "seed": 0, "t_end": 3},  # fails deterministically
            {"protocol": "is", "source": "ripen", "xi": 0.05, "seed": 0, "every": 3},
        ],
    )
    study.run(client=client, progress=False)
    by = {s["id"]: s for s in study.summaries()}
    bad = [s for s in by.values() if s["params"].get("xi") == -1.0][0]
    assert bad["status"] == "failed" and "xi=" in bad["error"]
    good = [s for s in by.values() if s is not bad]
    assert all(s["status"] == "done" for s in good), [s.get("error") for s in good]
    assert (study.directory / "summary.csv").exists()
    quench = [s for s in good if s["protocol"] == "is"][0]
    folder = study.directory / "runs" / quench["id"]
    record = json.loads((folder / "is.json").read_text())
    sizes = [len(a) for a in fio.read(folder / "is.traj", ":")]
    before = np.mean(np.array(record["U"]) / sizes)  # per bubble, not the total U_IS
    assert 0 < quench["mean_energy_per_bubble"] <= before
    np.testing.assert_allclose(quench["mean_energy_per_bubble"], np.mean(np.array(record["U_IS"]) / sizes))
    attempts = {k: v.get("attempts") for k, v in by.items()}
    mtimes = {
        k: (study.directory / "runs" / k / "summary.json").stat().st_mtime for k in by if by[k]["status"] == "done"
    }
    study.run(client=client, progress=False)  # nothing left to do for the finished runs
    for k, t in mtimes.items():
        assert (study.directory / "runs" / k / "summary.json").stat().st_mtime == t
    assert {k: v.get("attempts") for k, v in {s["id"]: s for s in study.summaries()}.items()}.keys() == attempts.keys()


def test_killed_worker_run_resumes_and_matches_uninterrupted(tmp_path, client):
    entry = {"protocol": "ripen", "xi": 0.01, "seed": 4, "t_end": 40, "frame_dt": 1.0}
    study = _study(tmp_path, [entry])
    spec = study.runs[0]
    folder = study.folder(spec)
    thread = threading.Thread(target=study.run, kwargs=dict(client=client, progress=False))
    thread.start()
    traj = folder / "run.traj"
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until a few frames are on disk
        if traj.exists() and fio.count_frames(traj) >= 5:
            break
        time.sleep(0.2)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "running"
    os.kill(summary["pid"], signal.SIGKILL)  # the worker dies mid-run
    thread.join(timeout=300)
    assert not thread.is_alive()
    final = json.loads((folder / "summary.json").read_text())
    assert final["status"] == "done" and final["attempts"] >= 2
    # an uninterrupted run of the same spec, in-process
    ref_folder = tmp_path / "reference"
    execute_run({"protocol": spec.protocol, "params": spec.params}, str(ref_folder))
    a = fio.read(traj, ":")
    b = fio.read(ref_folder / "run.traj", ":")
    assert [f.info["time"] for f in a] == [f.info["time"] for f in b]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.positions, y.positions)


def test_study_from_toml_and_status(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(
        '[study]\nname = "x"\n[defaults]\nn = 250\n[[runs]]\nprotocol = "ripen"\nxi = [0.1]\nseed = [0, 1]\nt_end = 1\n'
    )
    study = Study.from_toml(toml)
    assert len(study.runs) == 2 and study.directory == tmp_path / "s"
    again = Study.open(study.directory)
    assert [r.run_id for r in again.runs] == [r.run_id for r in study.runs]
    assert "2 pending" in again.status_text()
    with pytest.raises(ValueError, match="identical parameters"):
        Study([RunSpec("ripen", {"xi": 1}), RunSpec("ripen", {"xi": 1})], tmp_path / "d")


def test_scramble_continues_with_the_source_runs_integrator(tmp_path):
    base = {"n": 250, "radii_seed": 3, "frame_dt": 0.5, "xi": 1e-4, "seed": 0, "integrator": "implicit"}
    source = tmp_path / "ripen"
    execute_run({"protocol": "ripen", "params": {**base, "t_end": 2.0}}, str(source))
    for ripening_after in (True, False):
        folder = tmp_path / f"scramble-{ripening_after}"
        params = {**base, "at": 1.0, "scramble_seed": 5, "ripening_after": ripening_after, "t_end_after": 3.0}
        out = execute_run({"protocol": "scramble", "params": params}, str(folder), str(source))
        assert out["status"] == "done", out
        frames = fio.read(folder / "run.traj", ":")
        dyn = frames[-1].info["dynamics"]
        assert dyn["type"] == "implicit-ripening"
        assert (dyn["alpha"] == 0.0) is (not ripening_after)
        vols = [f.info["volumes"].sum() for f in frames]
        np.testing.assert_allclose(vols, vols[0], rtol=1e-12)
        if not ripening_after:
            np.testing.assert_array_equal(frames[-1].get_array("radii"), frames[0].get_array("radii"))
