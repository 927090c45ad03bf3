"""Snapshots, animations, OVITO export and the ASE viewer plugin."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ase_foam import BubbleCalculator, random_foam  # noqa: E402
from ase_foam.plotting import animate, snapshot, write_extxyz  # noqa: E402


@pytest.mark.parametrize("dim,color_by", [(2, "coordination"), (3, "pressure"), (3, "shear"), (2, "energy"), (3, None)])
def test_snapshot_draws_bubbles_to_scale(dim, color_by):
    import matplotlib.pyplot as plt

    atoms = random_foam(250 if dim == 3 else 80, phi=0.8, dim=dim, seed=1)
    atoms.calc = BubbleCalculator()
    fig, ax = plt.subplots()
    snapshot(atoms, ax=ax, color_by=color_by)
    circles = ax.collections[0].get_paths()
    assert len(circles) >= (len(atoms) if dim == 2 else 1)
    if dim == 2:  # every bubble appears with its own radius (periodic copies added at edges)
        sizes = np.array([p.get_extents().width for p in circles]) / 2
        assert np.isclose(sizes.max(), atoms.arrays["radii"].max(), rtol=1e-6)
    plt.close(fig)


def test_animation_writes_a_gif_or_frames(tmp_path):
    frames = [random_foam(60, phi=0.8, dim=2, seed=s) for s in range(3)]
    out = animate(frames, tmp_path / "run.gif", color_by="radius")
    assert out.exists()
    if out.is_dir():
        assert len(list(out.glob("*.png"))) == 3
    else:
        assert out.read_bytes()[:3] == b"GIF"


def test_extxyz_has_a_radius_column_for_ovito(tmp_path):
    from ase.io import read

    atoms = random_foam(250, seed=2)
    write_extxyz(tmp_path / "f.xyz", atoms)
    header = (tmp_path / "f.xyz").read_text().splitlines()[1]
    assert "radius:R:1" in header and "id:I:1" in header
    back = read(tmp_path / "f.xyz")
    assert np.allclose(back.arrays["radius"], atoms.arrays["radii"])


def test_ase_visualize_entry_point_draws_radii(tmp_path, monkeypatch):
    from ase.visualize import view

    monkeypatch.chdir(tmp_path)
    atoms = random_foam(80, phi=0.8, dim=2, seed=3)
    view([atoms, atoms], viewer="foam")
    assert (tmp_path / "foam_view.png").stat().st_size > 5000


@pytest.mark.parametrize("lo, hi", [(2.3e-4, 6.5e-4), (2e-4, 4e-3)])
def test_log_axes_of_short_spans_carry_several_labels(lo, hi):
    """The energy panel of analysis.png spans under a decade of U/N: it must not show a single tick label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ase_foam.analysis.plotting import plain_log_ticks

    fig, ax = plt.subplots()
    ax.plot([0, 1], [lo, hi])
    ax.set_yscale("log")
    plain_log_ticks(ax)
    fig.canvas.draw()
    ticks = ax.get_yticklabels(minor=False) + ax.get_yticklabels(minor=True)
    shown = [t.get_text() for t in ticks if t.get_text() and lo <= t.get_position()[1] <= hi]
    plt.close(fig)
    assert len(shown) >= 3, shown
