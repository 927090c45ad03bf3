"""Studies: declarative ensembles of runs executed on Dask, resumable and fault tolerant.

A study is a list of run specifications, from Python or from a TOML file::

    [study]
    name = "quick"
    retries = 2                 # a worker lost mid-run is retried this often

    [defaults]                  # shared by every run
    n = 200
    t_end = 20

    [[runs]]
    protocol = "ripen"          # ripen | qr | rq | is | scramble
    xi = [1e-3, 1e-2]           # lists expand into one run per value ...
    seed = [0, 1]               # ... as a product
    analyse = true

    [[runs]]
    protocol = "is"             # inherent structures of the matching ripen runs
    source = "ripen"
    xi = 1e-3
    seed = [0, 1]
    every = 5

Each run gets a stable id from its parameters (``ripen-xi0.001-seed0-1a2b3c4d``)
and a folder ``<study>/runs/<id>/`` holding its trajectory and
``summary.json``. Execution uses dask.distributed: a LocalCluster with one
single-threaded worker per core by default, or any scheduler address, so the
same study runs on a laptop and on a cluster (on SLURM/PBS start workers
with ``dask-jobqueue`` and pass the scheduler address).

Resume: re-running a study skips finished runs and continues interrupted
ones from their last good frame (torn frames dropped; frames are restart
points, so a resumed run equals an uninterrupted one). Faults: a worker
killed mid-run loses at most the frames since the last flush, and the
scheduler re-runs the task (``retries`` times), which resumes from the last
good frame; a run that raises is recorded as failed with its error while the
rest of the study completes.

Results: ``<study>/summary.csv``, one row per run (parameters, status,
duration, final N, mean energy, coordination, exponents when analysed), and
``<study>/ensembles.json`` combining the seeds of runs with equal parameters
(the seed-averaged MSD exponents and D_f the paper reports). CSV because it
needs no extra dependency, diffs in version control and opens anywhere; the
table has tens to thousands of rows, far from where Parquet pays.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import os
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path

PROTOCOLS = ("ripen", "qr", "rq", "is", "scramble")
BUILD_KEYS = ("n", "phi", "dim", "seed", "radii_seed")
SUMMARY_FIELDS = (
    "id",
    "protocol",
    "status",
    "attempts",
    "duration_s",
    "t_end_reached",
    "final_n",
    "mean_energy_per_bubble",
    "mean_z",
    "strain_exponent",
    "stress_exponent",
    "fractal_dimension",
    "error",
    "params",
)


@dataclass
class RunSpec:
    """One run of a study: a protocol and its parameters."""

    protocol: str
    params: dict = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        canon = json.dumps({"protocol": self.protocol, **self.params}, sort_keys=True, default=str)
        digest = hashlib.sha1(canon.encode()).hexdigest()[:8]
        tags = [
            f"{k}{self.params[k]:g}" if isinstance(self.params[k], float) else f"{k}{self.params[k]}"
            for k in ("xi", "seed")
            if k in self.params
        ]
        return "-".join([self.protocol, *tags, digest])

    def find_source(self, runs: list[RunSpec]) -> RunSpec | None:
        """The run this one reads from (``source = "ripen"``): the one of that protocol agreeing on shared keys."""
        src = self.params.get("source")
        if not src:
            return None
        own = {k: v for k, v in self.params.items() if k not in PER_PROTOCOL_KEYS}
        matches = [
            r for r in runs if r.protocol == src and all(r.params.get(k) == v for k, v in own.items() if k in r.params)
        ]
        if len(matches) != 1:
            raise ValueError(
                f"run {self.run_id}: {len(matches)} '{src}' runs match its parameters {own}; "
                "give the source run's distinguishing parameters (e.g. xi and seed)"
            )
        return matches[0]


# keys that belong to one protocol and do not identify a source run
PER_PROTOCOL_KEYS = (
    "source",
    "every",
    "at",
    "t_end",
    "t_end_after",
    "n_quench",
    "analyse",
    "scramble_seed",
    "ripening_after",
    "fmax",
    "dt",
    "integrator",
    "frame_dt",
)


def expand(entry: dict, defaults: dict) -> list[RunSpec]:
    """One [[runs]] table to RunSpecs: list-valued parameters expand as a product."""
    entry = {**defaults, **entry}
    protocol = entry.pop("protocol", None)
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol={protocol!r}: choose one of {PROTOCOLS}")
    keys = sorted(entry)
    values = [entry[k] if isinstance(entry[k], list) else [entry[k]] for k in keys]
    return [RunSpec(protocol, dict(zip(keys, combo, strict=True))) for combo in itertools.product(*values)]


# ----------------------------------------------------------------- workers
def _foam(params: dict):
    from .build import random_foam, weibull_radii
    from .protocols import relax

    n = int(params.get("n", 1000))
    radii = None
    if "radii_seed" in params:
        radii = weibull_radii(n, seed=int(params["radii_seed"]))
    atoms = random_foam(
        n,
        phi=float(params.get("phi", 0.75)),
        dim=int(params.get("dim", 3)),
        seed=int(params.get("seed", 0)),
        radii=radii,
    )
    relax(atoms, fmax=float(params.get("fmax", 1e-10)))
    atoms.info["time"] = 0.0
    return atoms


def _ripen(params: dict, folder: Path) -> dict:
    from .dynamics import make_ripening, resume_ripening
    from .io import count_frames

    traj = folder / "run.traj"
    t_end = float(params.get("t_end", 100.0))
    if traj.exists() and count_frames(traj) > 0:
        dyn = resume_ripening(traj)
    else:
        options = {"atol": params["atol"]} if "atol" in params else {}
        if "order" in params:
            options["order"] = int(params["order"])
        dyn = make_ripening(
            _foam(params),
            xi=float(params["xi"]),
            integrator=params.get("integrator", "euler"),
            alpha=float(params.get("alpha", 0.05)),
            b_mf=float(params.get("b_mf", 0.04)),
            dt=params.get("dt"),
            ripening=bool(params.get("ripening", True)),
            frame_dt=float(params.get("frame_dt", 1.0)),
            trajectory=traj,
            **options,
        )
    try:
        dyn.run_until(t_end)
    finally:
        dyn.close()
    return {"t_end_reached": dyn.get_time(), "final_n": len(dyn.atoms), "stop": dyn.stop_reason}


def _qr(params: dict, folder: Path) -> dict:
    from .io import count_frames
    from .quasistatic import QuasistaticRipening

    traj = folder / "run.traj"
    if traj.exists() and count_frames(traj) > 0:
        qr = QuasistaticRipening.resume(traj)
    else:
        qr = QuasistaticRipening(
            _foam(params),
            dt=float(params.get("dt", 0.1)),
            minimizer=str(params.get("minimizer", "fire+cg")),
            trajectory=traj,
        )
    try:
        qr.run_until(float(params.get("t_end", 100.0)))
    finally:
        qr.close()
    return {"t_end_reached": qr.get_time(), "final_n": len(qr.atoms), "stop": qr.stop_reason}


def _rq(params: dict, folder: Path, source: Path | None) -> dict:
    from .io import read
    from .protocols import rq_ensemble, snapshots_near_a2

    if source is None:
        snaps = [_foam(params)]
    elif "a2" in params:  # the paper's ensemble: QR frames at a matched <a>^2
        snaps = snapshots_near_a2(
            read(source / "run.traj", ":"),
            a2=float(params["a2"]),
            n=int(params.get("n_snapshots", 12)),
            spacing=float(params.get("spacing", 1.0)),
        )
    else:
        snaps = [read(source / "run.traj", -1)]
    records = rq_ensemble(
        snaps,
        folder / "minima.traj",
        n_per_snapshot=int(params.get("n_quench", 20)),
        seed=int(params.get("seed", 0)),
        fmax=float(params.get("fmax", 1e-10)),
        minimizer=str(params.get("minimizer", "fire")),
    )
    u = [r["energy_per_bubble"] for r in records]
    return {
        "final_n": len(snaps[-1]),
        "snapshots": [float(s.info.get("time", 0.0)) for s in snaps],
        "mean_energy_per_bubble": sum(u) / len(u),
        "quenches": len(records),
    }


def _is(params: dict, folder: Path, source: Path) -> dict:
    from .protocols import inherent_structures

    out = inherent_structures(
        source / "run.traj",
        every=int(params.get("every", 10)),
        output=folder / "is.traj",
        minimizer=str(params.get("minimizer", "fire")),
    )
    (folder / "is.json").write_text(json.dumps({k: v.tolist() for k, v in out.items()}))
    return {"frames": len(out["time"]), "mean_energy_per_bubble": _is_energy_per_bubble(folder)}


def _is_energy_per_bubble(folder: Path) -> float | None:
    """Mean U_IS / N over the quenched frames (U_IS in is.json is the total energy of each minimum)."""
    from .io import read

    frames = read(folder / "is.traj", ":")
    if not frames:
        return None
    return float(sum(a.get_potential_energy() / len(a) for a in frames) / len(frames))


def _scramble(params: dict, folder: Path, source: Path) -> dict:
    import numpy as np

    from .calculator import BubbleCalculator
    from .dynamics import make_ripening, resume_ripening
    from .io import count_frames, read

    traj = folder / "run.traj"
    t_end = float(params.get("t_end_after", params.get("t_end", 100.0)))
    if traj.exists() and count_frames(traj) > 0:
        dyn = resume_ripening(traj)
    else:
        frames = read(source / "run.traj", ":")
        times = np.array([f.info["time"] for f in frames])
        atoms = frames[int(np.argmin(np.abs(times - float(params.get("at", times[-1])))))]
        atoms.calc = BubbleCalculator()
        # the source run's integrator: at xi <= 1e-3 explicit Euler would take ~1e6 steps to t_end
        dyn = make_ripening(
            atoms,
            xi=float(params["xi"]),
            integrator=params.get("integrator", "euler"),
            ripening=bool(params.get("ripening_after", True)),
            frame_dt=float(params.get("frame_dt", 1.0)),
            trajectory=traj,
            stability="ignore",
        )
        dyn.scramble(int(params.get("scramble_seed", 0)))
    try:
        dyn.run_until(t_end)
    finally:
        dyn.close()
    return {"t_end_reached": dyn.get_time(), "final_n": len(dyn.atoms), "stop": dyn.stop_reason}


def _analyse(folder: Path, params: dict) -> dict:
    from .analysis import Coordination, FoamTrajectory, PathMSD, StrainMSD, StressMSD

    run = FoamTrajectory.load(folder / "run.traj")
    t_min = params.get("t_min", min(180.0, 0.5 * run.times[-1]))
    out = {"mean_energy_per_bubble": float((run.energy / run.n_bubbles).mean())}
    out["mean_z"] = float(Coordination(run).run().results.mean_z[0].mean())
    try:
        out["strain_exponent"] = StrainMSD(run, t_min=t_min).run().fit().exponent
        out["stress_exponent"] = StressMSD(run, t_min=t_min).run().fit().exponent
        out["fractal_dimension"] = PathMSD(run, t_min=t_min).run().results.fractal_dimension
    except ValueError as exc:  # too short for the statistics cut
        out["analysis_note"] = str(exc)
    return out


def execute_run(spec_dict: dict, folder: str, source: str | None = None) -> dict:
    """Run (or resume) one study run in ``folder``; never raises: failures are recorded."""
    spec = RunSpec(spec_dict["protocol"], spec_dict["params"])
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    summary_path = folder / "summary.json"
    previous = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if previous.get("status") == "done":
        return previous
    attempts = int(previous.get("attempts", 0)) + 1
    summary = {
        "id": spec.run_id,
        "protocol": spec.protocol,
        "params": spec.params,
        "status": "running",
        "attempts": attempts,
        "pid": os.getpid(),
    }
    summary_path.write_text(json.dumps(summary, default=str))
    t0 = time.time()
    try:
        src = Path(source) if source else None
        if spec.protocol == "ripen":
            info = _ripen(spec.params, folder)
        elif spec.protocol == "qr":
            info = _qr(spec.params, folder)
        elif spec.protocol == "rq":
            info = _rq(spec.params, folder, src)
        elif spec.protocol == "is":
            info = _is(spec.params, folder, src)
        else:
            info = _scramble(spec.params, folder, src)
        if spec.params.get("analyse") and (folder / "run.traj").exists():
            info.update(_analyse(folder, spec.params))
        summary.update(info, status="done")
    except Exception as exc:  # a deterministic failure is a result of the study
        summary.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    summary["duration_s"] = previous.get("duration_s", 0.0) + time.time() - t0
    summary_path.write_text(json.dumps(summary, default=str))
    return summary


# ------------------------------------------------------------------ study
class Study:
    """A declarative list of runs and the folder that holds their outputs."""

    def __init__(self, runs: list[RunSpec], directory: str | os.PathLike, name: str = "study", retries: int = 2):
        self.runs = runs
        self.directory = Path(directory)
        self.name = name
        self.retries = int(retries)
        ids = [r.run_id for r in runs]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"runs with identical parameters: {sorted(dup)}")

    @classmethod
    def from_toml(cls, path: str | os.PathLike, directory: str | os.PathLike | None = None) -> Study:
        path = Path(path)
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        meta = data.get("study", {})
        defaults = data.get("defaults", {})
        runs: list[RunSpec] = []
        for entry in data.get("runs", []):
            runs.extend(expand(dict(entry), defaults))
        if not runs:
            raise ValueError(f"{path}: no [[runs]] tables")
        folder = directory or meta.get("directory") or path.with_suffix("")
        if not Path(folder).is_absolute() and directory is None:
            folder = path.parent / folder
        study = cls(runs, folder, name=meta.get("name", path.stem), retries=meta.get("retries", 2))
        study.directory.mkdir(parents=True, exist_ok=True)
        (study.directory / "study.json").write_text(
            json.dumps(
                {
                    "name": study.name,
                    "retries": study.retries,
                    "runs": [{"protocol": r.protocol, "params": r.params} for r in runs],
                },
                indent=1,
                default=str,
            )
        )
        return study

    @classmethod
    def open(cls, directory: str | os.PathLike) -> Study:
        directory = Path(directory)
        meta = json.loads((directory / "study.json").read_text())
        runs = [RunSpec(r["protocol"], r["params"]) for r in meta["runs"]]
        return cls(runs, directory, name=meta["name"], retries=meta.get("retries", 2))

    def folder(self, spec: RunSpec) -> Path:
        return self.directory / "runs" / spec.run_id

    def summaries(self) -> list[dict]:
        out = []
        for spec in self.runs:
            p = self.folder(spec) / "summary.json"
            s = (
                json.loads(p.read_text())
                if p.exists()
                else {"id": spec.run_id, "protocol": spec.protocol, "status": "pending"}
            )
            s.setdefault("params", spec.params)
            out.append(s)
        return out

    def failed(self) -> list[dict]:
        return [s for s in self.summaries() if s.get("status") == "failed"]

    def status_text(self) -> str:
        rows = self.summaries()
        counts: dict[str, int] = {}
        for s in rows:
            counts[s["status"]] = counts.get(s["status"], 0) + 1
        lines = [f"study {self.name} in {self.directory}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))]
        for s in rows:
            extra = f"  {s.get('error', '')}" if s.get("status") == "failed" else ""
            t = s.get("t_end_reached")
            lines.append(f"  {s['status']:>8}  {s['id']}" + (f"  t={t:.4g}" if isinstance(t, float) else "") + extra)
        return "\n".join(lines)

    # -------------------------------------------------------- execution
    def run(
        self, scheduler: str | None = None, workers: int | None = None, client=None, progress: bool = True
    ) -> list[dict]:
        """Execute every unfinished run on Dask; returns the summaries."""
        from dask import config
        from distributed import Client, LocalCluster, as_completed

        own_cluster = None
        if client is None:
            with config.set({"distributed.scheduler.allowed-failures": self.retries}):
                if scheduler:
                    client = Client(scheduler)
                else:
                    own_cluster = LocalCluster(
                        n_workers=workers or os.cpu_count() or 1,
                        threads_per_worker=1,
                        processes=True,
                        env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
                    )
                    client = Client(own_cluster)
        try:
            if progress:
                print(f"study {self.name}: Dask dashboard at {client.dashboard_link}", flush=True)
            futures = {}
            pending = [s for s in self.runs if self._status(s) != "done"]
            submitted: dict[str, object] = {}

            def submit(spec: RunSpec):
                if spec.run_id in submitted:
                    return submitted[spec.run_id]
                src = spec.find_source(self.runs)
                deps = []
                src_folder = None
                if src is not None:
                    src_folder = str(self.folder(src))
                    if self._status(src) != "done":
                        deps.append(submit(src))
                fut = client.submit(
                    _execute_after,
                    {"protocol": spec.protocol, "params": spec.params},
                    str(self.folder(spec)),
                    src_folder,
                    deps,
                    key=f"{spec.run_id}-{time.time_ns()}",
                    retries=self.retries,
                    pure=False,
                )
                submitted[spec.run_id] = fut
                futures[fut] = spec
                return fut

            for spec in pending:
                submit(spec)
            done = len(self.runs) - len(pending)
            failed = 0
            from tqdm.auto import tqdm

            bar = tqdm(total=len(self.runs), initial=done, desc=f"study {self.name}", unit="run", disable=not progress)
            for fut in as_completed(list(futures)):
                spec = futures[fut]
                try:
                    summary = fut.result()
                except Exception as exc:  # the worker died more often than allowed
                    summary = {
                        "id": spec.run_id,
                        "protocol": spec.protocol,
                        "params": spec.params,
                        "status": "failed",
                        "error": f"{type(exc).__name__}: {exc}",
                    }
                    p = self.folder(spec) / "summary.json"
                    p.parent.mkdir(parents=True, exist_ok=True)
                    p.write_text(json.dumps(summary, default=str))
                if summary.get("status") == "failed":
                    failed += 1
                bar.update(1)
                bar.set_postfix_str(f"failed={failed}")
            bar.close()
        finally:
            if own_cluster is not None:
                client.close()
                own_cluster.close()
        self.write_tables()
        return self.summaries()

    def _status(self, spec: RunSpec) -> str:
        p = self.folder(spec) / "summary.json"
        return json.loads(p.read_text()).get("status", "pending") if p.exists() else "pending"

    # ---------------------------------------------------------- results
    def write_tables(self) -> None:
        rows = self.summaries()
        with open(self.directory / "summary.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=SUMMARY_FIELDS, extrasaction="ignore")
            w.writeheader()
            for s in rows:
                w.writerow({**s, "params": json.dumps(s.get("params", {}), sort_keys=True, default=str)})
        (self.directory / "ensembles.json").write_text(json.dumps(self.ensembles(), indent=1, default=str))

    def ensembles(self) -> list[dict]:
        """Seed-combined analysis of analysed ripen runs with equal parameters (the paper's ensemble averages)."""
        groups: dict[str, list[RunSpec]] = {}
        for spec in self.runs:
            if spec.protocol != "ripen" or not spec.params.get("analyse") or self._status(spec) != "done":
                continue
            key = json.dumps({k: v for k, v in spec.params.items() if k != "seed"}, sort_keys=True, default=str)
            groups.setdefault(key, []).append(spec)
        out = []
        for key, specs in groups.items():
            if len(specs) < 2:
                continue
            from .analysis import PathMSD, StrainMSD, StressMSD

            paths = [self.folder(s) / "run.traj" for s in specs]
            params = json.loads(key)
            entry = {"params": params, "seeds": [s.params.get("seed") for s in specs]}
            try:
                from .analysis import FoamTrajectory

                runs = [FoamTrajectory.load(p) for p in paths]
                t_min = params.get("t_min", min(180.0, 0.5 * min(r.times[-1] for r in runs)))
                entry["strain_exponent"] = StrainMSD(runs, t_min=t_min).run().fit().exponent
                entry["stress_exponent"] = StressMSD(runs, t_min=t_min).run().fit().exponent
                entry["fractal_dimension"] = PathMSD(runs, t_min=t_min).run().results.fractal_dimension
            except ValueError as exc:
                entry["note"] = str(exc)
            out.append(entry)
        return out


def _execute_after(spec_dict: dict, folder: str, source: str | None, deps: list) -> dict:
    """Dask task: wait for the source run (``deps`` are its results), then run."""
    for d in deps:
        if isinstance(d, dict) and d.get("status") == "failed":
            return {
                "id": RunSpec(spec_dict["protocol"], spec_dict["params"]).run_id,
                "protocol": spec_dict["protocol"],
                "params": spec_dict["params"],
                "status": "failed",
                "error": f"source run failed: {d.get('error')}",
            }
    return execute_run(spec_dict, folder, source)
