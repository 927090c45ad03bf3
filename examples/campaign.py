"""The simulations behind the figure scripts, run once per scale and shared (a Dask study).

Every ``fig_*.py`` calls :func:`campaign` with its ``--scale``; the runs live
in ``examples/_runs/<scale>/`` and are reused (and resumed) by the other
figures. Scales:

* ``quick``: seconds per run (CI keeps the examples alive with it);
* ``laptop`` (default): N = 300, 2 seeds, xi = 1e-3, 1e-2, 1e-1 and QR,
  t = 160; the runs take about 6 minutes on 2 cores, all twelve figures
  about 9;
* ``medium``: the paper's N = 1000, 4 seeds and analysis window t > 180 for
  xi = 1e-3 .. 1e-1 (t = 500) and a short QR run; measured on 2 cores: 30 min
  for the ripening runs, 6 min for their inherent structures and scrambles,
  and about 1.5 h for the four QR runs (~37 min per run);
* ``paper``: N = 1000, 4 seeds, xi = 1e-4 .. 1 and QR, t = 600, frames every
  time unit: the paper's set-up; about a day on 2 cores (each xi = 1e-4 run
  needs 6e7 Euler steps, ~2.6 h on one core, and each QR run 6000 minima,
  several hours), a few hours on a cluster with ``--scheduler``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from ase_foam.study import RunSpec, Study  # noqa: E402

SCALES = {
    "quick": dict(
        n=250,
        seeds=[0],
        xis=[1e-2, 1e-1],
        t_end=20.0,
        frame_dt=0.1,
        t_min=4.0,
        qr_dt=0.5,
        qr_t=4.0,
        is_every=40,
        rq=2,
        scramble_at=8.0,
        t_after=14.0,
    ),
    "laptop": dict(
        n=300,
        seeds=[0, 1],
        xis=[1e-3, 1e-2, 1e-1],
        t_end=160.0,
        frame_dt=0.5,
        t_min=50.0,
        qr_dt=0.2,
        qr_t=80.0,
        is_every=10,
        rq=20,
        scramble_at=100.0,
        t_after=160.0,
    ),
    "medium": dict(
        n=1000,
        seeds=[0, 1, 2, 3],
        xis=[1e-3, 1e-2, 1e-1],
        t_end=500.0,
        frame_dt=1.0,
        t_min=180.0,
        qr_dt=0.2,
        qr_t=120.0,
        is_every=20,
        rq=5,
        scramble_at=300.0,
        t_after=500.0,
    ),
    "paper": dict(
        n=1000,
        seeds=[0, 1, 2, 3],
        xis=[1e-4, 1e-3, 1e-2, 1e-1, 1.0],
        t_end=600.0,
        frame_dt=1.0,
        t_min=180.0,
        qr_dt=0.1,
        qr_t=600.0,
        is_every=10,
        rq=20,
        scramble_at=400.0,
        t_after=600.0,
        # the paper's RQ ensemble: 12 QR frames at <a>^2 ~ 0.49 from each of the 4 seeds, 20 quenches each
        rq_a2=0.49,
        rq_snapshots=12,
        # the methods measured to reproduce the paper's Euler statistics at a fraction of its cost
        # (benchmarks/results/regime_speed.json); FIRE+CG for QR and the quenches likewise
        integrators={1e-4: "implicit", 1e-3: "implicit"},
        minimizer="fire+cg",
    ),
}

# numbers the paper reports, printed next to ours by the figure scripts
PAPER = {
    "strain_exponent": 1.36,
    "stress_exponent": 0.88,
    "path_exponent": 1.37,
    "fractal_dimension": 1.46,
    "beta": 0.24,
    "phi_J": 0.72,
    "intermittency_ends_xi": 1e-3,
}


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument(
        "--scale", choices=tuple(SCALES), default="laptop", help="simulation size (see examples/campaign.py)"
    )
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default=str(HERE.parent / "docs" / "img"), help="where the PNG goes")
    return p


def specs(scale: str) -> list[RunSpec]:
    c = SCALES[scale]
    base = {"n": c["n"], "radii_seed": 11, "frame_dt": c["frame_dt"], "t_end": c["t_end"]}
    integrators = c.get("integrators", {})

    def method(xi: float) -> dict:
        return {"integrator": integrators[xi]} if xi in integrators else {}

    runs = [RunSpec("ripen", {**base, "xi": xi, "seed": s, **method(xi)}) for xi in c["xis"] for s in c["seeds"]]
    runs += [
        RunSpec("qr", {"n": c["n"], "radii_seed": 11, "seed": s, "dt": c["qr_dt"], "t_end": c["qr_t"]})
        for s in c["seeds"]
    ]
    for xi in c["xis"]:
        src = {**base, "xi": xi, "seed": c["seeds"][0], **method(xi)}
        quench = {"minimizer": c["minimizer"]} if "minimizer" in c else {}
        runs.append(RunSpec("is", {**src, "source": "ripen", "every": c["is_every"], **quench}))
        for ripening in (True, False):
            runs.append(
                RunSpec(
                    "scramble",
                    {
                        **src,
                        "source": "ripen",
                        "at": c["scramble_at"],
                        "scramble_seed": 5,
                        "ripening_after": ripening,
                        "t_end_after": c["t_after"],
                    },
                )
            )
    qr = {"n": c["n"], "radii_seed": 11, "dt": c["qr_dt"], "t_end": c["qr_t"], "source": "qr", "n_quench": c["rq"]}
    if "rq_a2" in c:  # the paper's: matched-size QR frames of every seed
        extra = {"a2": c["rq_a2"], "n_snapshots": c["rq_snapshots"], "minimizer": c.get("minimizer", "fire")}
        runs += [RunSpec("rq", {**qr, "seed": s, **extra}) for s in c["seeds"]]
    else:  # a small ensemble from the last frame of one QR run
        runs.append(RunSpec("rq", {**qr, "seed": c["seeds"][0]}))
    return runs


def campaign(
    scale: str,
    scheduler: str | None = None,
    workers: int | None = None,
    needs: tuple[str, ...] | None = None,
) -> Study:
    """Run (or reuse) the simulations of a scale; returns the Study (folders via ``study.folder(spec)``).

    ``needs`` names the protocols a figure reads (their source runs come along); a figure that
    draws only ripening runs does not pay for the quenches and scrambles of the others. None runs
    everything. Runs are shared between figures through their parameter-derived ids.
    """
    runs = specs(scale)
    if needs is not None:
        # a run's "source" parameter names the protocol it reads its starting frames from
        wanted = set(needs) | {r.params["source"] for r in runs if r.protocol in needs and "source" in r.params}
        runs = [r for r in runs if r.protocol in wanted]
    study = Study(runs, HERE / "_runs" / scale, name=f"figures-{scale}", retries=2)
    study.directory.mkdir(parents=True, exist_ok=True)
    (study.directory / "study.json").write_text(
        json.dumps(
            {
                "name": study.name,
                "retries": 2,
                # the whole campaign, so that `ase-foam study status` shows what is still to run
                "runs": [{"protocol": r.protocol, "params": r.params} for r in specs(scale)],
            },
            default=str,
        )
    )
    todo = [r for r in study.runs if study._status(r) != "done"]
    if todo:
        study.run(scheduler=scheduler, workers=workers, progress=True)
    failed = study.failed()
    if failed:
        raise RuntimeError("campaign runs failed: " + "; ".join(f"{f['id']}: {f.get('error')}" for f in failed))
    return study


def ripen_paths(study: Study, scale: str, xi: float) -> list[Path]:
    return [study.folder(r) / "run.traj" for r in study.runs if r.protocol == "ripen" and r.params["xi"] == xi]


def find(study: Study, protocol: str, **match) -> Path:
    for r in study.runs:
        if r.protocol == protocol and all(r.params.get(k) == v for k, v in match.items()):
            return study.folder(r)
    raise KeyError(f"no {protocol} run with {match}")


def pm(values) -> str:
    """Mean +- standard error over seeds, as the gallery tables print it."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return f"{v.mean():.3g}"
    return f"{v.mean():.3g} +- {v.std(ddof=1) / np.sqrt(len(v)):.2g}"


def save(fig, out: str, name: str) -> Path:
    path = Path(out) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")
    return path


def report(name: str, scale: str, rows: dict) -> None:
    """Print ours next to the paper's numbers and keep them for the gallery page."""
    print(f"\n{name} ({scale} scale)")
    for key, (ours, paper) in rows.items():
        o = f"{ours:.3g}" if isinstance(ours, float) else str(ours)
        print(f"  {key:<40} ours {o:>10}   paper {paper}")
    path = HERE / "_runs" / scale / "numbers.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data[name] = {k: {"ours": v[0], "paper": v[1]} for k, v in rows.items()}
    path.write_text(json.dumps(data, indent=1, default=str))


def main(argv=None) -> None:
    """Run (or continue) a scale's simulations, or some protocols of it, without drawing anything."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=tuple(SCALES), default="laptop")
    p.add_argument("--needs", nargs="*", default=None, help="only these protocols (and their sources)")
    p.add_argument("--scheduler", default=None)
    p.add_argument("--workers", type=int, default=None)
    a = p.parse_args(argv)
    study = campaign(a.scale, a.scheduler, a.workers, needs=tuple(a.needs) if a.needs else None)
    print(study.status_text())


if __name__ == "__main__":
    main()
