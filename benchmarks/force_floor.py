"""How close float64 forces can come on the peers' states: each code's forces against extended precision.

Usage::

    python benchmarks/force_floor.py                 # the peers' states at N = 1e3 and 1e4 (~1 min)

``peers.py`` reports each peer's largest force difference from ours, relative
to the largest force (LAMMPS ``lepton/sphere`` and JAX-MD: 1e-10 at N = 1e3,
1e-11 at 1e4). The states are relaxed, so a bubble's net force (max 1e-5 at
N = 1e3, 1e-3 at 1e4) is a sum of pair forces (median 4e-3) up to a
thousand times larger, and the round-off of each pair's separation
(positions ~10 apart, ~1e-15 each), against overlaps of ~1e-2, shows in the
net force at that level: float64 separations with every other operation in
extended precision miss by 1.7e-10 at N = 1e3 (checked once). Here
the same pairs (our list's) are summed in numpy's extended precision
(``longdouble``, 64-bit mantissa on x86) from the same float64 positions, and
compared with our kernel and with two float64 evaluations: our overlap
(s - r)/s and the peers' 1 - r/s. Where all three miss the extended sum by
the same amount as the peers miss ours, the codes agree to float64's
round-off. Writes benchmarks/results/force_floor.json.
"""

from __future__ import annotations

from common import machine, single_thread, write_json

single_thread()  # before numba is imported
import numpy as np  # noqa: E402


def net_forces(pos, radii, lengths, i, j, dtype, overlap: str) -> np.ndarray:
    """Net harmonic forces (eps = 1) of the listed pairs (i, j), in ``dtype``, orthorhombic minimum image."""
    p = pos.astype(dtype)
    a = radii.astype(dtype)
    box = lengths.astype(dtype)
    d = p[i] - p[j]
    d -= box * np.rint(d / box)
    r = np.sqrt((d * d).sum(axis=1))
    s = a[i] + a[j]
    ov = (s - r) / s if overlap == "(s - r)/s" else 1 - r / s
    g = np.where(r < s, ov / (s * r), 0)  # F_ij = eps (ov / s) d / r
    f = g[:, None] * d
    out = np.zeros((len(pos), 3), dtype)
    np.add.at(out, i, f)
    np.add.at(out, j, -f)
    return out


def main() -> None:
    import peers

    rows = []
    for n in (1000, 10_000):
        atoms = peers.relaxed_state(n)
        ours = peers.AseFoam(atoms)
        ours.call()
        pos = atoms.positions
        radii = atoms.arrays["radii"]
        lengths = np.diag(atoms.cell.array)
        i, j = ours.nl.pairs()
        exact = net_forces(pos, radii, lengths, i, j, np.longdouble, "(s - r)/s")
        scale = np.abs(exact).max()
        row = {"n": n, "max_force": float(scale)}
        for name, f in (
            ("ase_foam kernel", ours.forces),
            ("float64, (s - r)/s", net_forces(pos, radii, lengths, i, j, np.float64, "(s - r)/s")),
            ("float64, 1 - r/s", net_forces(pos, radii, lengths, i, j, np.float64, "1 - r/s")),
        ):
            row[name] = float(np.abs(f.astype(np.longdouble) - exact).max() / scale)
        rows.append(row)
        print(n, {k: (f"{v:.1e}" if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    write_json(
        "force_floor.json",
        {
            "machine": machine(),
            "command": "python benchmarks/force_floor.py",
            "longdouble_mantissa_bits": int(np.finfo(np.longdouble).nmant),
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
