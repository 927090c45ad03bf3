"""Analysis speed: strain + stress MSD + path analysis of a 1000-bubble, 10,000-frame trajectory.

    python benchmarks/analysis_speed.py               # N = 1000, 10,000 frames
    python benchmarks/analysis_speed.py --frames 2000

The trajectory is synthetic (random-walk positions and stresses, every bubble
a non-rattler) and held in memory as a FoamTrajectory, so what is timed is
the analysis; reading .traj frames is timed separately on a real file
(seconds per 1000 frames). Target: under a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import numpy as np  # noqa: E402
from common import machine, write_json  # noqa: E402


def synthetic(T: int, N: int):
    from ase_foam.analysis import FoamTrajectory

    rng = np.random.default_rng(0)
    pos = 10 + np.cumsum(1e-3 * rng.standard_normal((T, N, 3)), axis=0)
    stresses = np.cumsum(1e-4 * rng.standard_normal((T, N, 6)), axis=0)
    return FoamTrajectory(
        times=np.arange(T, dtype=float),
        ids=np.arange(N),
        alive=np.ones((T, N), dtype=bool),
        positions=pos,
        radii=np.full((T, N), 0.6),
        energy=np.ones(T),
        cells=np.tile(np.eye(3) * 20.0, (T, 1, 1)),
        dim=3,
        stresses=stresses,
        coordination=np.full((T, N), 6, dtype=np.int64),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--n", type=int, default=1000)
    args = parser.parse_args()
    from ase_foam.analysis import PathMSD, StrainMSD, StressMSD

    run = synthetic(args.frames, args.n)
    timings = {}
    t0 = time.perf_counter()
    StrainMSD(run, t_min=None).run()
    timings["strain_msd_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    StressMSD(run, t_min=None).run()
    timings["stress_msd_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = PathMSD(run, t_min=None).run()
    timings["path_msd_s"] = time.perf_counter() - t0
    timings["total_s"] = sum(timings.values())
    # reading real frames: 200 frames of a 1000-bubble foam
    from ase_foam import io as fio
    from ase_foam.analysis import FoamTrajectory
    from ase_foam.build import random_foam

    atoms = random_foam(args.n, seed=0)
    path = Path("/tmp/ase_foam_read_bench.traj")
    frames = []
    for k in range(200):
        a = atoms.copy()
        a.info["time"] = float(k)
        frames.append(a)
    fio.write(path, frames)
    t0 = time.perf_counter()
    FoamTrajectory.load(path)
    timings["load_s_per_1000_frames"] = (time.perf_counter() - t0) * 5
    payload = {
        "command": "python benchmarks/analysis_speed.py"
        + ("" if args.frames == 10_000 else f" --frames {args.frames}"),
        "machine": machine(),
        "n": args.n,
        "frames": args.frames,
        "timings": timings,
        "pairs": int(p.results.counts.sum()),
    }
    print(timings)
    print("wrote", write_json("analysis_speed.json", payload))


if __name__ == "__main__":
    main()
