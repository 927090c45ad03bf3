"""``ase-foam moduli`` and ``ase-foam shear``: the rheology subcommands (registered by :mod:`ase_foam.cli`)."""

from __future__ import annotations

import json
import sys

import numpy as np

EXAMPLES = """\
examples:
  ase-foam moduli foam.traj --check                       # G, B by linear response (+ finite strains)
  ase-foam shear foam.traj --xi 0.1 --rate 1e-3 --t-end 200 -o sheared.traj
  ase-foam shear foam.traj --xi 0.1 --gamma0 1e-4 --omega 0.3 --periods 6 --no-ripening -o osc.traj
  ase-foam shear foam.traj --quasistatic --rate 1e-4 --dt 1 --t-end 100 -o aqs.traj
  ase-foam shear --resume sheared.traj --t-end 400
"""


def cmd_moduli(args) -> int:
    from .calculator import BubbleCalculator
    from .elasticity import finite_strain_moduli, static_moduli
    from .io import read
    from .minimize import minimize

    atoms = read(args.foam, args.frame)
    atoms.calc = BubbleCalculator()
    if args.relax_fmax > 0:
        res = minimize(atoms, fmax=args.relax_fmax)
        if not res.converged:
            print(f"ase-foam moduli: relaxation ended '{res.reason}'", file=sys.stderr)
            return 2
    out = {"n": len(atoms), **static_moduli(atoms).asdict()}
    if args.check:
        out["finite_strain"] = finite_strain_moduli(
            atoms, strain=args.strain, fmax=max(args.relax_fmax, 1e-12)
        ).asdict()
        out["finite_strain"]["G_rel_diff"] = out["finite_strain"]["G"] / out["G"] - 1 if out["G"] else None
        out["finite_strain"]["B_rel_diff"] = out["finite_strain"]["B"] / out["B"] - 1 if out["B"] else None
    text = json.dumps(out, indent=1)
    print(text)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text + "\n")
    return 0


def _protocol(args):
    from .shear import OscillatoryShear, SteadyShear

    if args.rate is not None and args.gamma0 is not None:
        raise ValueError("give either --rate (steady shear) or --gamma0 with --omega (oscillatory), not both")
    if args.rate is not None:
        return SteadyShear(args.rate)
    if args.gamma0 is None or args.omega is None:
        raise ValueError("shear needs --rate, or --gamma0 and --omega")
    return OscillatoryShear(args.gamma0, args.omega)


def cmd_shear(args) -> int:
    from .calculator import BubbleCalculator
    from .dynamics import RipeningDynamics
    from .io import read
    from .shear import OscillatoryShear, QuasistaticShear, StressRecorder, lock_in

    if args.resume:
        atoms = read(args.resume, -1)
        kind = (atoms.info.get("dynamics") or {}).get("type")
        cls = QuasistaticShear if kind == QuasistaticShear.kind else RipeningDynamics
        dyn = cls.resume(args.resume)
        protocol = dyn.shear if cls is QuasistaticShear else dyn.shear.protocol
        output = args.resume
    else:
        protocol = _protocol(args)
        atoms = read(args.foam, args.frame)
        atoms.calc = BubbleCalculator()
        output = args.output
        if args.quasistatic:
            dyn = QuasistaticShear(
                atoms, protocol, ripening=not args.no_ripening, dt=args.dt or 1.0, trajectory=output,
                loginterval=args.every, properties=("energy", "energies", "stress", "stresses"),
            )  # fmt: skip
        else:
            dyn = RipeningDynamics(
                atoms, xi=args.xi, dt=args.dt, integrator=args.integrator, ripening=not args.no_ripening,
                shear=protocol, trajectory=output, frame_dt=args.frame_dt,
                properties=("energy", "energies", "stress", "stresses"),
            )  # fmt: skip
    t_end = args.t_end
    if isinstance(protocol, OscillatoryShear) and args.periods:
        t_end = dyn.get_time() + args.periods * 2 * np.pi / protocol.omega
    if t_end is None:
        raise ValueError("give --t-end (or --periods for oscillatory shear)")
    rec = None
    if not isinstance(dyn, QuasistaticShear):
        rec = StressRecorder(dyn)
        dyn.attach(rec, interval=max(1, args.stress_every))
    dyn.run_until(t_end)
    dyn.close()
    print(f"wrote {output}: t = {dyn.get_time():g}, strain = {dyn.atoms.info.get('shear_strain', 0.0):.6g}")
    if rec is not None and rec.t:
        r = rec.arrays()
        summary = {"t_end": float(r["t"][-1]), "mean_sigma_xy": float(np.mean(r["stress"][len(r["t"]) // 2 :, 5]))}
        if isinstance(protocol, OscillatoryShear):
            period = 2 * np.pi / protocol.omega
            keep = r["t"] >= r["t"][0] + 2 * period  # the transient of the first two periods is dropped
            if keep.sum() > 10:
                li = lock_in(r["t"][keep], r["stress"][keep, 5], protocol.gamma0, protocol.omega, protocol.phase)
                summary.update(G_storage=li.G_storage, G_loss=li.G_loss, phase_deg=li.phase_deg, residual=li.residual)
        print(json.dumps(summary, indent=1))
        if args.stress_out:
            np.savez(args.stress_out, **r)
    return 0


def add_commands(sub) -> None:
    """Register ``moduli`` and ``shear`` on the ``ase-foam`` subparsers."""
    import argparse

    p = sub.add_parser(
        "moduli",
        help="static shear and bulk moduli G, B by linear response (Hessian), optionally checked by finite strains",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("foam", help="foam .traj")
    p.add_argument("--frame", type=int, default=-1)
    p.add_argument("--relax-fmax", type=float, default=1e-12, help="relax to this max |F| first (0: no relaxation)")
    p.add_argument("--check", action="store_true", help="also measure G, B by relaxed finite strains")
    p.add_argument("--strain", type=float, default=1e-5, help="finite strain of --check (default 1e-5)")
    p.add_argument("-o", "--output", default=None, help="write the JSON here too")
    p.set_defaults(func=cmd_moduli, section="moduli")

    p = sub.add_parser(
        "shear",
        help="steady or oscillatory shear (Lees-Edwards cell), viscous or quasistatic, ripening on or off",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("foam", nargs="?", help="starting foam (.traj, last frame)")
    p.add_argument("--frame", type=int, default=-1)
    p.add_argument("--xi", type=float, default=0.1, help="damping factor (default 0.1)")
    p.add_argument("--rate", type=float, default=None, help="steady shear rate gamma_dot")
    p.add_argument("--gamma0", type=float, default=None, help="oscillatory strain amplitude")
    p.add_argument("--omega", type=float, default=None, help="oscillatory angular frequency")
    p.add_argument("--periods", type=float, default=None, help="oscillatory: run this many periods")
    p.add_argument("--t-end", type=float, default=None)
    p.add_argument("--dt", type=float, default=None, help="time step (quasistatic: time per strain step, default 1)")
    p.add_argument("--integrator", default="euler", choices=("euler", "heun", "rk4"))
    p.add_argument("--no-ripening", action="store_true")
    p.add_argument("--quasistatic", action="store_true", help="xi -> 0: strain steps, each followed by a minimisation")
    p.add_argument("--frame-dt", type=float, default=1.0, help="time between frames (viscous runs)")
    p.add_argument("--every", type=int, default=1, help="quasistatic: steps between frames")
    p.add_argument("--stress-every", type=int, default=10, help="steps between stress samples (viscous runs)")
    p.add_argument("--stress-out", default=None, help="write the stress series (.npz)")
    p.add_argument("--resume", metavar="TRAJ", help="continue this sheared run from its last frame")
    p.add_argument("-o", "--output", default="sheared.traj")
    p.set_defaults(func=cmd_shear, section="shear")
