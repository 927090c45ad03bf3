"""Static moduli by linear response, checked against relaxed finite strains (docs/rheology.md, item 2).

For Weibull foams (the paper's radii) at several packing fractions, relaxed
to max |F| < 1e-12 (FIRE + CG), this computes G and B from the analytic
Hessian (ase_foam.elasticity.static_moduli) and by relaxed finite strains of
+-1e-5 (finite_strain_moduli), and writes the table to
benchmarks/results/rheology_moduli.json.

python examples/rheology_moduli.py [--scale quick|small]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from ase_foam.elasticity import finite_strain_moduli, static_moduli  # noqa: E402
from ase_foam.minimize import minimize  # noqa: E402
from ase_foam.protocols import relaxed_foam  # noqa: E402

SCALES = {
    "quick": dict(cases=[(2, 100, 0.88, 3)]),
    "small": dict(
        cases=[(2, 200, p, s) for p in (0.86, 0.9) for s in (1, 2)]
        + [(3, 400, p, s) for p in (0.75, 0.8, 0.9) for s in (1, 2)]
    ),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=tuple(SCALES), default="small")
    p.add_argument("--out", default=str(HERE.parent / "benchmarks" / "results" / "rheology_moduli.json"))
    args = p.parse_args()
    rows = []
    for dim, n, phi, seed in SCALES[args.scale]["cases"]:
        atoms, _ = relaxed_foam(n, phi=phi, dim=dim, seed=seed, fmax=1e-10)
        minimize(atoms, fmax=1e-12)
        t0 = time.perf_counter()
        m = static_moduli(atoms)
        t_lr = time.perf_counter() - t0
        t0 = time.perf_counter()
        f = finite_strain_moduli(atoms, strain=1e-5, fmax=1e-12)
        t_fs = time.perf_counter() - t0
        f6 = finite_strain_moduli(atoms, strain=1e-6, fmax=1e-12)
        row = dict(
            dim=dim, n=n, phi=phi, seed=seed, G=m.G, B=m.B, G_affine=m.G_affine, B_affine=m.B_affine,
            G_mean=m.G_mean, pressure=m.pressure, n_rattlers=m.n_rattlers, solver=m.solver,
            G_finite=f.G, B_finite=f.B, G_rel_diff=f.G / m.G - 1, B_rel_diff=f.B / m.B - 1,
            contact_changes=f.contact_changes, G_rel_diff_1e6=f6.G / m.G - 1, B_rel_diff_1e6=f6.B / m.B - 1,
            contact_changes_1e6=f6.contact_changes,
            wall_linear_response_s=t_lr, wall_finite_strain_s=t_fs,
        )  # fmt: skip
        rows.append(row)
        print(
            f"{dim}D N={n} phi={phi} seed={seed}: G={m.G:.6g} (affine {m.G_affine:.4g}, mean over planes {m.G_mean:.4g}) "
            f"B={m.B:.6g} P={m.pressure:.3g}; strain 1e-5: dG/G={row['G_rel_diff']:.1e} dB/B={row['B_rel_diff']:.1e} "
            f"({f.contact_changes} contact changes); 1e-6: dG/G={row['G_rel_diff_1e6']:.1e} "
            f"dB/B={row['B_rel_diff_1e6']:.1e} ({f6.contact_changes}); "
            f"{t_lr:.3f} s vs {t_fs:.2f} s"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"scale": args.scale, "strain": 1e-5, "fmax": 1e-12, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
