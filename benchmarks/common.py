"""Shared helpers for the benchmark scripts (timing, machine info, JSON output)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
DOCS_IMG = Path(__file__).parent.parent / "docs" / "img"


def short_n(n: int) -> str:
    """A size as the page writes it: 10000 -> '1e4'."""
    return f"{n:.0e}".replace("e+0", "e").replace("e+", "e")


def time_call(fn, min_time: float = 0.5, min_reps: int = 3) -> float:
    """Median seconds per call of ``fn()`` (after one warm-up call)."""
    fn()
    times = []
    total = 0.0
    while total < min_time or len(times) < min_reps:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        times.append(dt)
        total += dt
    return float(np.median(times))


def cpu_details(cpuinfo: str = "/proc/cpuinfo", cache_dir: str = "/sys/devices/system/cpu/cpu0/cache") -> dict:
    """What tells two machines of the same model name apart: (vendor's) family and model, the widest vector
    extension, and the L2 per core in KB. A 2-core virtual machine named "AMD EPYC" was a Zen 3 (AVX2, 512 KB
    L2) in one session and a Zen 5 (AVX-512, 1 MB L2) in another: the model name alone hides a 1.6x."""
    info: dict = {}
    try:
        with open(cpuinfo) as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "cpu family":
                    info["family"] = int(value)
                elif key == "model" and "model" not in info:
                    info["model"] = int(value)
                elif key == "flags":
                    flags = value.split()
                    info["vector"] = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "SSE"
                    break
    except (OSError, ValueError):
        pass
    from ase_foam.calculator import l2_cache_bytes

    l2 = l2_cache_bytes(default=0, cache_dir=cache_dir)
    if l2:
        info["l2_kb"] = l2 // 1024
    return info


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    return {
        "cpu": cpu,
        **cpu_details(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "commit": commit,
    }


def machine_label(m: dict) -> str:
    """'AMD EPYC (family 26, AVX-512, 1024 KB L2)' from :func:`machine`'s record (the model name where older
    records lack the details)."""
    details = [f"family {m['family']}" if "family" in m else None, m.get("vector")]
    details.append(f"{m['l2_kb']} KB L2" if "l2_kb" in m else None)
    details = [x for x in details if x]
    return f"{m['cpu']} ({', '.join(details)})" if details else m["cpu"]


def same_machine(a: dict, b: dict) -> bool:
    """Whether two :func:`machine` records are of one kind of machine (name and details; records without
    details match by name only where neither has them)."""
    keys = ("cpu", "family", "model", "vector", "l2_kb")
    return all(a.get(k) == b.get(k) for k in keys)


def write_json(name: str, payload) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    path.write_text(json.dumps(payload, indent=1, default=float))
    return path


def single_thread(numba_pool: int = 1) -> None:
    """Pin numba, BLAS and XLA to one thread before they are imported.

    ``numba_pool`` > 1 sizes numba's pool for a thread-scaling run, which then
    picks its threads with ``numba.set_num_threads`` (one for every other row).
    """
    os.environ.setdefault("NUMBA_NUM_THREADS", str(numba_pool))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")


def cost_chart(rows, key: str, styles: dict, path: Path, ylabel: str, title: str, decorate=None) -> None:
    """Cost per bubble against N, log-log, one line per ``styles`` entry: {value of row[key]: (label, color, style)}.

    ``decorate(ax)`` adds what a chart has of its own (a target line, say) before the legend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for value, (label, color, style) in styles.items():
        sel = sorted((r for r in rows if r[key] == value), key=lambda r: r["n"])
        if sel:
            ax.plot([r["n"] for r in sel], [r["ns_per_bubble"] for r in sel], style, color=color, label=label)
    if decorate is not None:
        decorate(ax)
    ax.set(xscale="log", yscale="log", xlabel="bubbles N", ylabel=ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(True, which="both", alpha=0.2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
