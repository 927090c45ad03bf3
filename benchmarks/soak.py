"""Long-run soak: 1e6 Euler steps at N = 1000 with memory measured and the file read while it grows.

    python benchmarks/soak.py            # 1e6 steps (about 4 minutes on the reference machine)
    python benchmarks/soak.py --steps 100000

Checks that resident memory does not grow between the first and the last
part of the run, and that the trajectory can be read by another process at
every moment (a reader polls it while the run writes).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, single_thread, write_json  # noqa: E402

single_thread()


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


READER = """
import sys, time, warnings
from ase_foam import io as fio
path, stop = sys.argv[1], sys.argv[2]
import os
reads = fails = 0
while not os.path.exists(stop):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            n = fio.count_frames(path) if os.path.exists(path) else 0
            if n:
                fio.read(path, n - 1)
        reads += 1
    except Exception as exc:
        fails += 1
        print("read failed:", exc, file=sys.stderr)
    time.sleep(0.2)
print(reads, fails)
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--n", type=int, default=1000)
    args = parser.parse_args()
    from ase_foam.dynamics import RipeningDynamics
    from ase_foam.protocols import relaxed_foam

    out = Path("/tmp/ase_foam_soak")
    out.mkdir(exist_ok=True)
    traj, stop = out / "soak.traj", out / "stop"
    for p in (traj, stop):
        p.unlink(missing_ok=True)
    atoms, _ = relaxed_foam(args.n, seed=3)
    dyn = RipeningDynamics(atoms, xi=1e-3, trajectory=traj, loginterval=10_000)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(traj), str(stop)], stdout=subprocess.PIPE, text=True)
    samples = []
    t0 = time.time()
    chunk = args.steps // 20
    for _ in range(20):
        if not dyn.run(chunk):
            break
        samples.append({"step": dyn.nsteps, "rss_mb": rss_mb(), "wall_s": time.time() - t0, "n": len(atoms)})
        print(samples[-1], flush=True)
    dyn.close()
    stop.touch()
    reads, fails = map(int, reader.communicate(timeout=60)[0].split())
    growth = samples[-1]["rss_mb"] - samples[1]["rss_mb"] if len(samples) > 2 else float("nan")
    payload = {
        "command": "python benchmarks/soak.py" + ("" if args.steps == 1_000_000 else f" --steps {args.steps}"),
        "machine": machine(),
        "steps": dyn.nsteps,
        "n_start": args.n,
        "n_end": len(atoms),
        "samples": samples,
        "rss_growth_mb_after_warmup": growth,
        "reader_reads": reads,
        "reader_failures": fails,
        "stop_reason": dyn.stop_reason,
    }
    print(f"RSS growth after warm-up: {growth:.1f} MB; reader: {reads} reads, {fails} failures")
    print("wrote", write_json("soak.json", payload))


if __name__ == "__main__":
    main()
