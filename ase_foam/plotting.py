"""Pictures of the foam itself: snapshots to scale, animations, and OVITO-ready export.

* :func:`snapshot`: a 2D foam as circles to scale; a 3D foam as the slab
  |z - z0| < half-thickness, each sphere drawn as its cross-section circle in
  the plane z0 (radius sqrt(a^2 - (z - z0)^2)), or as a projection of all
  bubbles. Colour by coordination, per-bubble stress (pressure or shear),
  energy or radius.
* :func:`animate`: a matplotlib animation of a trajectory, to GIF/MP4 when a
  writer (pillow, ffmpeg) exists, else PNG frames.
* :func:`write_extxyz`: extended XYZ with a ``radius`` column, which OVITO
  maps to the particle radius on import without any set-up.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from ase import Atoms

from .geometry import box_of, get_radii

COLOR_BY = ("coordination", "pressure", "shear", "energy", "radius", None)


def _colour_values(atoms: Atoms, color_by: str | None) -> tuple[np.ndarray | None, str]:
    from .calculator import BubbleCalculator

    if color_by is None:
        return None, ""
    if color_by == "radius":
        return get_radii(atoms), "radius a"
    calc = atoms.calc if isinstance(atoms.calc, BubbleCalculator) else BubbleCalculator()
    a = atoms.copy()
    a.calc = calc
    if color_by == "coordination":
        return calc.get_coordination(a).astype(float), "coordination z"
    vol = box_of(a).measure
    if color_by == "energy":
        return a.get_potential_energies(), "bubble energy"
    s = a.get_stresses() * vol  # the paper's sigma_i
    if color_by == "pressure":
        dim = box_of(a).dim
        return -s[:, :dim].sum(axis=1) / dim, r"bubble pressure $-\mathrm{tr}\,\sigma_i/d$"
    if color_by == "shear":
        return np.abs(s[:, 5]), r"$|\sigma_{xy,i}|$"
    raise ValueError(f"color_by={color_by!r}: choose one of {COLOR_BY}")


def snapshot(
    atoms: Atoms,
    ax=None,
    color_by: str | None = "coordination",
    slab: float | None = None,
    z0: float | None = None,
    projection: bool = False,
    cmap: str = "viridis",
    colorbar: bool = True,
    wrap: bool = True,
):
    """Draw a foam configuration to scale (see module docstring); returns the Axes."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Rectangle

    box = box_of(atoms)
    if not box.ortho:
        raise ValueError("snapshots need an orthorhombic box")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    L = np.diag(box.H)
    pos = atoms.positions % L if wrap else atoms.positions.copy()
    a = get_radii(atoms)
    values, label = _colour_values(atoms, color_by)
    if box.dim == 3 and not projection:
        z0 = L[2] / 2 if z0 is None else z0
        dz = pos[:, 2] - z0
        dz -= L[2] * np.round(dz / L[2])
        keep = np.abs(dz) < a if slab is None else np.abs(dz) < slab
        r = np.sqrt(np.maximum(a[keep] ** 2 - dz[keep] ** 2, 0.0)) if slab is None else a[keep]
        pos, a_draw = pos[keep], r
        values = None if values is None else values[keep]
        title = f"slice z = {z0:.2f}"
    else:
        a_draw = a
        title = "projection" if box.dim == 3 else ""
    circles = []
    colours = []
    for k, (p, r) in enumerate(zip(pos, a_draw, strict=True)):
        # periodic copies so bubbles cut by the box edge are drawn whole
        for sx in (-1, 0, 1):
            for sy in (-1, 0, 1):
                c = p[:2] + np.array([sx, sy]) * L[:2]
                if -r < c[0] < L[0] + r and -r < c[1] < L[1] + r:
                    circles.append(Circle(c, r))
                    colours.append(values[k] if values is not None else 0.0)
    coll = PatchCollection(circles, cmap=cmap, edgecolor="k", linewidth=0.3, alpha=0.85)
    if values is not None:
        coll.set_array(np.array(colours))
    else:
        coll.set_facecolor("#9ecae1")
    ax.add_collection(coll)
    ax.add_patch(Rectangle((0, 0), L[0], L[1], fill=False, lw=1.0, ls="--", color="grey"))
    ax.set_xlim(-0.02 * L[0], 1.02 * L[0])
    ax.set_ylim(-0.02 * L[1], 1.02 * L[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    t = atoms.info.get("time")
    ax.set_title(
        " ".join(x for x in (title, f"t = {t:g}" if t is not None else "", f"N = {len(atoms)}") if x), fontsize=9
    )
    if values is not None and colorbar:
        plt.colorbar(coll, ax=ax, fraction=0.046, pad=0.04, label=label)
    return ax


def animate(frames, path: str | os.PathLike, color_by: str | None = "coordination", fps: int = 10, **kwargs) -> Path:
    """Animate foam frames to ``path`` (.gif via pillow, .mp4 via ffmpeg), or PNG frames if no writer exists."""
    import matplotlib.pyplot as plt
    from matplotlib import animation

    frames = list(frames)
    path = Path(path)
    fig, ax = plt.subplots(figsize=(5, 5))

    def draw(k):
        ax.clear()
        snapshot(frames[k], ax=ax, color_by=color_by, colorbar=False, **kwargs)
        return []

    writer = None
    if path.suffix == ".mp4" and animation.writers.is_available("ffmpeg"):
        writer = animation.FFMpegWriter(fps=fps)
    elif path.suffix == ".gif" and animation.writers.is_available("pillow"):
        writer = animation.PillowWriter(fps=fps)
    if writer is not None:
        anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=False)
        anim.save(str(path), writer=writer)
        plt.close(fig)
        return path
    outdir = path.with_suffix("")
    outdir.mkdir(parents=True, exist_ok=True)
    for k in range(len(frames)):
        draw(k)
        fig.savefig(outdir / f"frame_{k:05d}.png", dpi=100)
    plt.close(fig)
    return outdir


def write_extxyz(path: str | os.PathLike, frames, wrap: bool = False) -> int:
    """Write foam frames as extended XYZ for OVITO (and back into ase_foam); returns the frame count.

    Columns: ``radius`` (OVITO maps it to the particle radius on import),
    ``id`` (OVITO's particle identifier; the persistent bubble id) and, when
    the frames carry them, per-bubble ``energies`` and ``stresses`` (ASE's
    names, so ``ase.io.read`` restores them as calculator results); per
    frame the ``time``, ``energy`` and ``stress``. :func:`ase_foam.io.read`
    reads such a file back to the same foam frames.

    Parameters
    ----------
    path : str or PathLike
        Output file (.xyz / .extxyz).
    frames : Atoms or iterable of Atoms
        Foam frames (radii in ``arrays['radii']``).
    wrap : bool
        Write positions wrapped into the cell (what OVITO shows without a
        "Wrap at periodic boundaries" modifier). The default keeps ase_foam's
        unwrapped positions, which displacement analyses need; wrapped files
        are marked ``positions_wrapped=True`` and ase_foam's MSD analyses
        refuse them.
    """
    from ase.calculators.singlepoint import SinglePointCalculator
    from ase.io import write

    if isinstance(frames, Atoms):
        frames = [frames]
    keep = ("energy", "free_energy", "stress", "energies", "stresses", "forces")
    out = []
    for f in frames:
        a = Atoms(numbers=f.numbers, positions=f.positions, cell=f.cell, pbc=f.pbc)
        if wrap:
            a.wrap()
            a.info["positions_wrapped"] = True
        a.set_array("radius", get_radii(f).copy())
        a.set_array("id", f.get_tags().astype(int))
        for key in ("time", "step"):
            if key in f.info:
                a.info[key] = f.info[key]
        results = getattr(f.calc, "results", None) or {}
        results = {k: np.array(v) if np.ndim(v) else v for k, v in results.items() if k in keep}
        if "stresses" in results and "stress" not in results:
            results["stress"] = results["stresses"].sum(axis=0)
        if results:
            a.calc = SinglePointCalculator(a, **results)
        out.append(a)
    write(str(path), out, format="extxyz")
    return len(out)
