"""Throughput of a 16-run study on 1 versus 2 Dask workers, and the scheduling overhead per run.

    python benchmarks/study_throughput.py

Sixteen identical-cost ripening runs (N = 250, xi = 0.05, t = 20, different
seeds) go through ``Study.run`` on a LocalCluster of 1 and then 2 workers;
the overhead per run is the study's wall time minus the sum of the runs' own
durations, divided by the number of runs (1 worker).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, write_json  # noqa: E402


def main() -> None:
    from ase_foam.study import Study, expand

    out = {}
    for workers in (1, 2):
        folder = Path(f"/tmp/ase_foam_study_bench_{workers}")
        shutil.rmtree(folder, ignore_errors=True)
        specs = expand(
            {"protocol": "ripen", "xi": 0.05, "seed": list(range(16)), "t_end": 20.0},
            {"n": 250, "radii_seed": 1, "frame_dt": 1.0},
        )
        study = Study(specs, folder, name=f"bench{workers}")
        t0 = time.time()
        study.run(workers=workers, progress=False)
        wall = time.time() - t0
        durations = [json.loads((study.folder(s) / "summary.json").read_text())["duration_s"] for s in specs]
        out[workers] = {"wall_s": wall, "sum_run_s": sum(durations), "runs": len(specs)}
        print(workers, out[workers], flush=True)
    out["speedup_2_workers"] = out[1]["wall_s"] / out[2]["wall_s"]
    out["overhead_per_run_s"] = (out[1]["wall_s"] - out[1]["sum_run_s"]) / out[1]["runs"]
    payload = {
        "command": "python benchmarks/study_throughput.py",
        "machine": machine(),
        **{str(k): v for k, v in out.items()},
    }
    print("wrote", write_json("study_throughput.json", payload))


if __name__ == "__main__":
    main()
