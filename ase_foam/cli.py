"""The ``ase-foam`` command line: build, ripen, quench, analyse and draw ripening foams.

Every subcommand takes ``--config FILE.toml``: keys of the table named like
the subcommand (``[ripen]``, ``[build]``, ...) or of the top level supply
defaults, and flags on the command line override them, so a study can live
in one file under version control::

    # study.toml
    [build]
    n = 1000
    seed = 4
    [ripen]
    xi = 1e-3
    t_end = 600
    integrator = "euler"

    ase-foam build --config study.toml -o foam.traj
    ase-foam ripen --config study.toml foam.traj -o run.traj
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

EPILOG = """\
examples:
  ase-foam demo                                   # the main job: build, ripen, analyse, figures
  ase-foam build -n 1000 --seed 1 -o foam.traj    # Weibull foam at phi = 0.75, relaxed by FIRE
  ase-foam ripen foam.traj --xi 1e-3 --t-end 600 -o run.traj
  ase-foam ripen --resume run.traj --t-end 900    # continue an interrupted run
  ase-foam quench run.traj --frame -1 --ensemble 20 -o rq.traj
  ase-foam is run.traj --every 10 -o is.json      # inherent structures U_IS(t)
  ase-foam scramble run.traj --at 400 --no-ripening --t-end 600 -o scrambled.traj
  ase-foam analyse run1.traj run2.traj -o results/
  ase-foam show run.traj --frame -1 --color-by pressure -o snapshot.png
  ase-foam study run examples/study_quick.toml    # many runs on Dask, resumable
  ase-foam moduli foam.traj --check               # static G, B by linear response (docs/rheology.md)
  ase-foam shear foam.traj --xi 0.1 --rate 1e-3 --t-end 200 -o sheared.traj

Model: xi dr/dt = F (harmonic bubbles, eps = 1), dV/dt from Ostwald ripening
(alpha = 0.05, b_mf = 0.04); Deborah number De = xi * alpha. See docs/.
"""


def _load_config(path: str | None, section: str) -> dict:
    if not path:
        return {}
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    top.update(data.get(section, {}))
    return {k.replace("-", "_"): v for k, v in top.items()}


def _apply_config(args: argparse.Namespace, parser: argparse.ArgumentParser, section: str) -> argparse.Namespace:
    config = _load_config(getattr(args, "config", None), section)
    if not config:
        return args
    defaults = vars(parser.parse_args([a for a in _required_positionals(parser, args)]))
    for key, value in config.items():
        if not hasattr(args, key):
            raise SystemExit(f"config key {key!r} is not an option of 'ase-foam {section}'")
        if getattr(args, key) == defaults.get(key):  # not given on the command line
            setattr(args, key, value)
            args._given = getattr(args, "_given", set()) | {key}
    return args


def _required_positionals(parser, args):
    out = []
    for action in parser._actions:
        if not action.option_strings and action.dest not in ("help",) and action.nargs not in ("?", "*"):
            value = getattr(args, action.dest, None)
            if isinstance(value, list):
                out.extend(str(v) for v in value)
            elif value is not None:
                out.append(str(value))
    return out


# 2D random packings of these radii jam near phi ~ 0.84 (3D: ~0.72, SPEC 6); below it a relaxed
# foam has no contacts and nothing ripens by contact.
PHI_JAM = {2: 0.84, 3: 0.72}


def _check_build_args(args) -> None:
    """Refuse impossible foams before any work; warn about an unjammed 2D default."""
    if getattr(args, "foam", None):
        return
    if args.n < args.dim + 2:
        raise ValueError(f"-n {args.n}: a foam needs at least {args.dim + 2} bubbles in {args.dim}D")
    if not (0 < args.phi < 1):
        raise ValueError(f"--phi {args.phi}: the packing fraction must lie in (0, 1)")
    if not (args.fmax >= 0):
        raise ValueError(f"--fmax {args.fmax}: must be >= 0")
    jam = PHI_JAM[args.dim]
    if args.phi < jam:
        print(
            f"warning: --phi {args.phi:g} is below jamming ({args.dim}D foams of these radii jam near phi = {jam:g}): "
            f"the relaxed foam will be unjammed (no contacts, no ripening by contact). "
            f"Use --phi {jam + 0.06:.2f} or more for a jammed {args.dim}D foam",
            file=sys.stderr,
        )


def _foam_from(args):
    from .build import random_foam
    from .io import read
    from .protocols import relax

    if getattr(args, "foam", None):
        return read(args.foam, getattr(args, "frame", -1))
    _check_build_args(args)
    atoms = random_foam(args.n, phi=args.phi, dim=args.dim, seed=args.seed)
    if not getattr(args, "no_relax", False):
        res = relax(atoms, fmax=args.fmax)
        print(
            f"relaxed: {res.steps} FIRE steps, U/N = {res.energy_per_bubble:.4e}, <z> = {res.mean_z:.3f} ({res.reason})"
        )
        if res.reason == "unjammed":
            print(
                f"warning: the foam is unjammed at phi = {args.phi:g} (its bubbles barely touch); "
                f"raise --phi above ~{PHI_JAM[args.dim]:g} for a jammed foam",
                file=sys.stderr,
            )
    atoms.info["time"] = 0.0
    return atoms


def _add_build_args(p, with_foam: bool = True):
    if with_foam:
        p.add_argument(
            "foam",
            nargs="?",
            help="starting foam (.traj or extended XYZ; --frame, default the last); omit to build one",
        )
        p.add_argument("--frame", type=int, default=-1, help="frame of the starting foam file (default -1, the last)")
    p.add_argument("-n", type=int, default=1000, help="number of bubbles (default 1000)")
    p.add_argument(
        "--phi", type=float, default=0.75, help="packing fraction (default 0.75; 3D jams near 0.72, 2D near 0.84)"
    )
    p.add_argument("--dim", type=int, default=3, choices=(2, 3), help="2D or 3D foam (default 3)")
    p.add_argument("--seed", type=int, default=None, help="random seed of radii and positions")
    p.add_argument("--fmax", type=float, default=1e-10, help="FIRE force tolerance for the initial relaxation")


def cmd_build(args) -> int:
    from .io import write

    atoms = _foam_from(args)
    write(args.output, atoms)
    print(f"wrote {args.output}: {len(atoms)} bubbles, {'2D' if args.dim == 2 else '3D'}, phi = {args.phi}")
    return 0


def _dyn_kwargs(args) -> dict:
    kw = dict(
        alpha=args.alpha,
        b_mf=args.b_mf,
        dt=args.dt,
        integrator=args.integrator,
        ripening=not args.no_ripening,
        frame_dt=args.frame_dt,
        rtol=args.rtol,
        atol=args.atol,
        stability=args.stability,
    )
    if args.properties:
        kw["properties"] = tuple(args.properties.split(","))
    return kw


def _add_dynamics_args(p):
    p.add_argument("--xi", type=float, default=1e-3, help="damping factor xi (default 1e-3; paper: 1e-4 .. 1)")
    p.add_argument("--alpha", type=float, default=0.05, help="ripening rate alpha (default 0.05)")
    p.add_argument("--b-mf", type=float, default=0.04, help="mean-field ripening weight b_mf (default 0.04)")
    p.add_argument("--dt", type=float, default=None, help="time step (default: xi/10 for xi <= 0.01, else 0.001)")
    p.add_argument(
        "--integrator",
        default="euler",
        choices=("euler", "heun", "rk4", "bs23", "ros1", "ros2", "implicit", "bdf2", "auto"),
        help="time integrator (default euler, the paper's; implicit: adaptive backward Euler by minimisation, "
        "fastest at xi <= 1e-3; bdf2: the same at second order; 'auto' picks one for --rtol)",
    )
    p.add_argument("--rtol", type=float, default=1e-3, help="tolerance of bs23 / target accuracy of 'auto'")
    p.add_argument(
        "--atol", type=float, default=None, help="implicit: local error target per step, length units (default 3e-4)"
    )
    p.add_argument(
        "--t-end",
        type=float,
        default=None,
        help="absolute simulated time to reach; the clock continues from the starting frame's time "
        "(default: --duration 100)",
    )
    p.add_argument("--duration", type=float, default=None, help="simulated time to run, counted from the start")
    p.add_argument("--frame-dt", type=float, default=1.0, help="simulated time between frames (default 1)")
    p.add_argument("--no-ripening", action="store_true", help="relaxation only: radii fixed")
    p.add_argument("--properties", default=None, help="frame properties, comma separated (default energies,stresses)")
    p.add_argument(
        "--stability",
        default="raise",
        choices=("raise", "warn", "ignore"),
        help="when dt exceeds the predicted explicit limit 2 xi / lambda_max",
    )
    p.add_argument("--log", default=None, help="log file ('-' for stdout)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


BUILD_DESTS = ("foam", "frame", "n", "phi", "dim", "seed", "fmax")
OVERRIDE_FLAGS = {
    "xi": "xi",
    "integrator": "integrator",
    "dt": "dt",
    "rtol": "rtol",
    "atol": "atol",
    "alpha": "alpha",
    "b_mf": "b_mf",
    "frame_dt": "frame_dt",
    "properties": "properties",
    "no_ripening": "ripening",
}


def _check_dynamics_args(args) -> None:
    """Every ripen argument checked before any foam is built or relaxed."""
    from .dynamics import RipeningDynamics
    from .io import FRAME_PROPERTIES

    if args.xi == 0:
        raise ValueError("--xi 0 is the quasistatic limit: use 'ase-foam qr'")
    props = tuple(args.properties.split(",")) if args.properties else ("energies", "stresses")
    integrator = "euler" if args.integrator in ("auto", "implicit", "bdf2") else args.integrator
    RipeningDynamics._validate(
        args.xi, args.alpha, args.b_mf, args.dt, integrator, args.rtol, args.stability, 0.5, args.frame_dt, None, props
    )
    if args.atol is not None and not (args.atol > 0):
        raise ValueError(f"--atol {args.atol}: must be > 0 (a length)")
    for name in ("t_end", "duration"):
        value = getattr(args, name)
        if value is not None and not (value == value and abs(value) != float("inf")):
            raise ValueError(f"--{name.replace('_', '-')} {value}: must be finite")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration {args.duration:g}: must be > 0")
    bad = [p for p in props if p not in FRAME_PROPERTIES]
    if bad:
        raise ValueError(f"--properties: {bad} unknown; frames can store {','.join(FRAME_PROPERTIES)}")


def cmd_ripen(args) -> int:
    from .workflows import resolve_end, ripen

    given = getattr(args, "_given", set())
    _check_dynamics_args(args)
    if args.resume:
        extra = sorted(d for d in BUILD_DESTS if d in given or (d == "foam" and args.foam))
        if extra:
            raise ValueError(
                f"--resume continues the foam of {args.resume}; {', '.join(extra)} would start another one. "
                f"Drop them, or branch a new run from a frame: ase-foam ripen {args.resume} --frame -1 ... -o new.traj"
            )
        overrides = {}
        for dest, key in OVERRIDE_FLAGS.items():
            if dest in given:
                value = getattr(args, dest)
                if dest == "no_ripening":
                    value = not value
                elif dest == "properties":
                    value = tuple(value.split(","))
                overrides[key] = value
        ripen(
            None,
            args.resume,
            xi=args.xi,
            t_end=args.t_end,
            duration=args.duration,
            resume=True,
            progress=not args.no_progress,
            logfile=args.log,
            overrides=overrides,
            stability=args.stability,
        )
        return 0
    if args.t_end is None and args.duration is None:
        args.duration = 100.0
    if args.foam:
        atoms = _foam_from(args)
        t_end = resolve_end(float(atoms.info.get("time", 0.0)), args.t_end, args.duration, where=args.foam)
    else:
        _check_build_args(args)
        t_end = resolve_end(0.0, args.t_end, args.duration)
        atoms = _foam_from(args)
    kw = _dyn_kwargs(args)
    kw.pop("stability")
    if args.integrator == "auto":
        from .autoselect import choose_integrator

        choice = choose_integrator(args.xi, len(atoms), args.rtol)
        print(f"integrator auto: {choice.method} (dt={choice.dt}) because {choice.reason}")
        kw.update(integrator=choice.method, dt=choice.dt)
        if choice.rtol is not None:
            kw["atol" if choice.method in ("implicit", "bdf2") else "rtol"] = choice.rtol
    if kw["integrator"] == "bdf2":  # ImplicitRipening at second order
        kw.update(integrator="implicit", order=2)
    if kw["integrator"] == "implicit" and kw.get("dt") is not None:
        print("note: --dt is ignored by the implicit integrator (it chooses its steps; --atol sets their accuracy)")
    if kw["integrator"] != "implicit" and kw.get("atol") is not None:
        print("note: --atol applies to --integrator implicit only", file=sys.stderr)
    if kw["integrator"] != "implicit":
        kw.pop("atol", None)
    ripen(
        atoms,
        args.output,
        xi=args.xi,
        t_end=t_end,
        progress=not args.no_progress,
        logfile=args.log,
        stability=args.stability,
        **kw,
    )
    print(f"wrote {args.output}")
    return 0


def cmd_qr(args) -> int:
    from .workflows import quasistatic

    atoms = _foam_from(args)
    quasistatic(
        atoms,
        args.output,
        t_end=args.t_end,
        dt=args.dt,
        progress=not args.no_progress,
        alpha=args.alpha,
        b_mf=args.b_mf,
        fmax=args.fmax,
        minimizer=args.minimizer,
        variant=args.variant,
    )
    print(f"wrote {args.output}")
    return 0


def cmd_quench(args) -> int:
    from .io import read, write
    from .protocols import random_quench, rq_ensemble

    snap = read(args.source, args.frame)
    if args.ensemble:
        records = rq_ensemble(
            [snap],
            args.output,
            n_per_snapshot=args.ensemble,
            seed=args.seed or 0,
            fmax=args.fmax,
            paths_dir=args.paths,
            progress=not args.no_progress,
        )
        u = [r["energy_per_bubble"] for r in records]
        print(f"{len(records)} minima in {args.output}: U/N mean {sum(u) / len(u):.4e}")
        return 0
    minimum, res = random_quench(snap, seed=args.seed, fmax=args.fmax, trajectory=args.paths, interval=args.interval)
    write(args.output, minimum)
    print(json.dumps(res.asdict()))
    return 0


def cmd_is(args) -> int:
    from .protocols import inherent_structures

    out = inherent_structures(
        args.source,
        every=args.every,
        fmax=args.fmax,
        output=args.traj,
        progress=not args.no_progress,
        minimizer=args.minimizer,
    )
    table = {k: v.tolist() for k, v in out.items()}
    Path(args.output).write_text(json.dumps(table))
    print(f"wrote {args.output} ({len(out['time'])} inherent structures)")
    return 0


def cmd_scramble(args) -> int:
    import numpy as np

    from .calculator import BubbleCalculator
    from .dynamics import RipeningDynamics
    from .io import read

    frames = read(args.source, ":")
    times = np.array([f.info.get("time", 0.0) for f in frames])
    k = int(np.argmin(np.abs(times - args.at)))
    atoms = frames[k]
    params = atoms.info.get("dynamics", {})
    atoms.calc = BubbleCalculator()
    xi = args.xi if args.xi is not None else params.get("xi", 1e-3)
    dyn = RipeningDynamics(
        atoms,
        xi=xi,
        ripening=not args.no_ripening,
        trajectory=args.output,
        dt=params.get("dt"),
        integrator=params.get("integrator", "euler"),
        stability="ignore",
    )
    dyn.scramble(args.seed)
    print(f"scrambled the frame at t = {times[k]:g} (seed {args.seed}); ripening {'off' if args.no_ripening else 'on'}")
    try:
        dyn.run_until(args.t_end)
    finally:
        dyn.close()
    print(f"wrote {args.output}")
    return 0


def cmd_analyse(args) -> int:
    from .workflows import analyse

    res = analyse(
        args.trajectories,
        args.output,
        t_min="auto" if args.t_min is None else args.t_min,
        path_step=args.path_step,
        figures=not args.no_figures,
    )
    summary = {
        k: res[k]
        for k in (
            "strain_exponent",
            "stress_exponent",
            "beta",
            "fractal_dimension",
            "energy_drops",
            "mean_z",
            "mean_energy_per_bubble",
        )
        if k in res
    }
    print(json.dumps(summary, indent=1, default=float))
    print(f"wrote {args.output}/results.json" + ("" if args.no_figures else f" and {args.output}/analysis.png"))
    return 0


def cmd_show(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import read
    from .plotting import animate, snapshot, write_extxyz

    if args.extxyz:
        given = getattr(args, "_given", set())
        frames = read(args.source, args.frame) if "frame" in given else read(args.source, f"::{args.every}")
        n = write_extxyz(args.extxyz, frames, wrap=args.wrap)
        print(
            f"wrote {args.extxyz}: {n} frame(s); OVITO reads 'radius' as the particle radius and 'id' as the "
            + (
                "identifier (positions wrapped into the cell)"
                if args.wrap
                else "identifier. Positions are unwrapped (exact displacements): add OVITO's 'Wrap at periodic "
                "boundaries' modifier, or write with --wrap"
            )
        )
        return 0
    if args.animate:
        frames = read(args.source, f"::{args.every}")
        out = animate(frames, args.animate, color_by=args.color_by)
        print(f"wrote {out}")
        return 0
    atoms = read(args.source, args.frame)
    fig, ax = plt.subplots(figsize=(5.5, 5))
    snapshot(atoms, ax=ax, color_by=None if args.color_by == "none" else args.color_by, projection=args.projection)
    fig.tight_layout()
    fig.savefig(args.output, dpi=130)
    print(f"wrote {args.output}")
    return 0


def cmd_demo(args) -> int:
    from .workflows import demo

    demo(args.output, n=args.n, xi=args.xi, t_end=args.t_end, seed=args.seed, progress=not args.no_progress)
    return 0


def cmd_study(args) -> int:
    from .study import Study

    if args.action == "run":
        study = Study.from_toml(args.path, directory=args.directory)
        study.run(scheduler=args.scheduler, workers=args.workers)
        print(study.status_text())
        return 0 if not study.failed() else 1
    study = Study.open(args.path)
    print(study.status_text())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ase-foam",
        description="Simulate and analyse ripening wet foams (the bubble model of Thirumalaiswamy et al.).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"ase_foam {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="the main job: a small ripening run, its analysis and figures")
    p.add_argument("-o", "--output", default="ase_foam_demo", help="output folder (default ase_foam_demo)")
    p.add_argument("-n", type=int, default=400, help="bubbles (default 400)")
    p.add_argument("--xi", type=float, default=0.01, help="damping (default 0.01)")
    p.add_argument("--t-end", type=float, default=300.0, help="simulated time (default 300)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("build", help="a random Weibull foam, relaxed by FIRE to its nearest minimum")
    _add_build_args(p, with_foam=False)
    p.add_argument("--no-relax", action="store_true", help="keep the random positions")
    p.add_argument("-o", "--output", default="foam.traj")
    p.add_argument("--config", help="TOML file with defaults ([build] table)")
    p.set_defaults(func=cmd_build, section="build")

    p = sub.add_parser(
        "ripen",
        help="viscous ripening dynamics (any integrator) to a .traj",
        description="Integrate xi dr/dt = F with Ostwald ripening. Frames every --frame-dt; "
        "Ctrl-C stops cleanly and --resume continues.",
    )
    _add_build_args(p)
    _add_dynamics_args(p)
    p.add_argument("--resume", metavar="TRAJ", help="continue this run from its last good frame")
    p.add_argument("-o", "--output", default="run.traj")
    p.add_argument("--config", help="TOML file with defaults ([ripen] table)")
    p.set_defaults(func=cmd_ripen, section="ripen")

    p = sub.add_parser("qr", help="quasistatic ripening (xi = 0): ripen at a minimum, relax, repeat")
    _add_build_args(p)
    p.add_argument("--dt", type=float, default=0.1, help="ripening time per step (default 0.1)")
    p.add_argument(
        "--minimizer",
        default="fire+cg",
        choices=("fire+cg", "fire"),
        help="fire+cg (default): FIRE to |F| < 1e-5, then conjugate gradients; fire: FIRE all the way (the paper)",
    )
    p.add_argument(
        "--variant", default="fire2", choices=("fire2", "fire"), help="FIRE 2.0 (default) or the original FIRE"
    )
    p.add_argument("--t-end", type=float, default=100.0)
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--b-mf", type=float, default=0.04)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-o", "--output", default="qr.traj")
    p.add_argument("--config", help="TOML file with defaults ([qr] table)")
    p.set_defaults(func=cmd_qr, section="qr")

    p = sub.add_parser("quench", help="random quench (RQ) of a snapshot, or an RQ ensemble (resumable)")
    p.add_argument("source", help="foam .traj holding the snapshot")
    p.add_argument("--frame", type=int, default=-1)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--ensemble", type=int, default=0, help="quenches per snapshot (0: a single quench)")
    p.add_argument("--paths", default=None, help="single: path .traj; ensemble: folder for the paths")
    p.add_argument("--interval", type=int, default=100, help="FIRE steps between path frames")
    p.add_argument("--fmax", type=float, default=1e-10)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-o", "--output", default="rq.traj")
    p.add_argument("--config", help="TOML file with defaults ([quench] table)")
    p.set_defaults(func=cmd_quench, section="quench")

    p = sub.add_parser("is", help="inherent structures U_IS(t) of a run's frames")
    p.add_argument("source")
    p.add_argument("--every", type=int, default=1, help="quench every k-th frame")
    p.add_argument("--fmax", type=float, default=1e-10)
    p.add_argument("--traj", default=None, help="also write the inherent structures here")
    p.add_argument(
        "--minimizer",
        choices=("fire", "fire+cg"),
        default="fire",
        help="fire (the paper's) or fire+cg: the same minima, several times faster far from one",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-o", "--output", default="inherent_structures.json")
    p.add_argument("--config", help="TOML file with defaults ([is] table)")
    p.set_defaults(func=cmd_is, section="is")

    p = sub.add_parser("scramble", help="randomise positions at a time of a run and continue (ripening on or off)")
    p.add_argument("source")
    p.add_argument("--at", type=float, required=True, help="time of the frame to scramble")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--xi", type=float, default=None, help="damping (default: the run's)")
    p.add_argument("--no-ripening", action="store_true")
    p.add_argument("--t-end", type=float, required=True)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-o", "--output", default="scrambled.traj")
    p.set_defaults(func=cmd_scramble, section="scramble")

    p = sub.add_parser("analyse", aliases=["analyze"], help="MSDs, G*, path fractal dimension, drops, structure")
    p.add_argument("trajectories", nargs="+", help="one .traj per seed")
    p.add_argument(
        "--t-min",
        type=float,
        default=None,
        help="start of the analysis window (default: the paper's 180 for runs lasting to t >= 360, "
        "else the second half of the shortest run)",
    )
    p.add_argument("--path-step", type=int, default=1, help="use every k-th frame in the path analysis")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("-o", "--output", default="analysis")
    p.add_argument("--config", help="TOML file with defaults ([analyse] table)")
    p.set_defaults(func=cmd_analyse, section="analyse")

    p = sub.add_parser("show", aliases=["plot"], help="snapshot PNG, animation, or extended XYZ for OVITO")
    p.add_argument("source")
    p.add_argument("--frame", type=int, default=-1)
    p.add_argument(
        "--color-by", default="coordination", choices=("coordination", "pressure", "shear", "energy", "radius", "none")
    )
    p.add_argument("--projection", action="store_true", help="3D: project all bubbles instead of a slice")
    p.add_argument("--animate", default=None, help="write an animation (.gif/.mp4)")
    p.add_argument("--every", type=int, default=1, help="animation and --extxyz: every k-th frame")
    p.add_argument(
        "--extxyz",
        default=None,
        help="write extended XYZ for OVITO instead (radius and id columns; --frame one frame, else every "
        "--every-th frame)",
    )
    p.add_argument("--wrap", action="store_true", help="--extxyz: positions wrapped into the cell")
    p.add_argument("-o", "--output", default="snapshot.png")
    p.set_defaults(func=cmd_show, section="show")

    p = sub.add_parser("study", help="ensembles of runs on Dask: 'run STUDY.toml' or 'status DIR'")
    p.add_argument("action", choices=("run", "status"))
    p.add_argument("path", help="study TOML (run) or study folder (status)")
    p.add_argument("--directory", default=None, help="study folder (default: next to the TOML)")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (default: LocalCluster)")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: cores)")
    p.set_defaults(func=cmd_study, section="study")

    from .shear_cli import add_commands as add_rheology_commands

    add_rheology_commands(sub)  # moduli, shear
    return parser


def _given_dests(parser: argparse.ArgumentParser, argv: list[str], args: argparse.Namespace) -> set[str]:
    """The destinations set on the command line (a value equal to the default counts as given)."""
    sub = parser._subparsers._group_actions[0].choices.get(args.command)
    if sub is None:
        return set()
    given = set()
    flags = {a.split("=", 1)[0] for a in argv if a.startswith("-")}
    for action in sub._actions:
        if any(opt in flags for opt in action.option_strings):
            given.add(action.dest)
    return given


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args._given = _given_dests(parser, sys.argv[1:] if argv is None else argv, args)
    if getattr(args, "config", None):
        sub = [
            a for a in parser._subparsers._group_actions[0].choices.values() if a.get_default("section") == args.section
        ]
        args = _apply_config(args, sub[0], args.section)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError) as exc:
        print(f"ase-foam {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
