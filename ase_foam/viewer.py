"""ASE viewer plugin: ``ase.visualize.view(frames, viewer="foam")`` draws bubbles to scale.

``ase gui run.traj`` and ``ase.io.read`` open foam trajectories, but ASE draws
every atom with the covalent radius of its element. This viewer, registered
through ASE's ``ase.visualize`` entry point, draws the radii stored in the
frames (a slice through the middle of a 3D foam, coloured by coordination).
With an interactive matplotlib backend it opens a window; otherwise it writes
``foam_view.png`` (or ``path=...``) and returns the figure.
"""

from __future__ import annotations

from ase.utils.plugins import ExternalViewer

VIEWER_ENTRYPOINT = ExternalViewer(desc="Bubbles to scale (ase_foam, matplotlib)", module="ase_foam.viewer")


def view_foam(atoms, data=None, repeat=None, path: str | None = None, color_by: str | None = "coordination", **kwargs):
    """Draw frames (first, middle, last) to scale; ``data`` and ``repeat`` of ASE's view() are not used."""
    import matplotlib
    import matplotlib.pyplot as plt
    from ase import Atoms

    from .plotting import snapshot

    frames = [atoms] if isinstance(atoms, Atoms) else list(atoms)
    n = min(len(frames), 3)
    picks = [frames[0], frames[len(frames) // 2], frames[-1]][:n] if len(frames) > 1 else frames
    fig, axes = plt.subplots(1, len(picks), figsize=(4.5 * len(picks), 4.5), squeeze=False)
    for ax, frame in zip(axes[0], picks, strict=True):
        snapshot(frame, ax=ax, color_by=color_by, colorbar=False, **kwargs)
    fig.tight_layout()
    interactive = matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo", "template")
    if path is not None or not interactive:
        out = path or "foam_view.png"
        fig.savefig(out, dpi=120)
        print(f"ase_foam viewer: wrote {out}")
    else:
        plt.show(block=False)
    return fig
