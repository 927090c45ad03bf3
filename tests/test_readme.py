"""The README's Python tour runs verbatim (it is written at N = 300, so it is cheap enough to test)."""

import re
import warnings
from pathlib import Path

README = Path(__file__).parent.parent / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_tour_runs_verbatim(tmp_path, monkeypatch):
    blocks = _python_blocks()
    assert len(blocks) >= 2 and "random_foam(300" in blocks[0]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for code in blocks:  # one namespace: the second block continues with the first one's foam
            exec(compile(code, str(README), "exec"), namespace)
    # the short run is analysed over its second half, and the user is told so
    assert any("second half" in str(w.message) for w in caught)
    strain = namespace["strain"]
    assert strain.results.t_min == 50.0 and len(strain.results.lagtimes) >= 10
    assert 1.0 < strain.fit().exponent < 2.1 and namespace["path"].results.fractal_dimension is not None
    assert namespace["qr"].get_time() > 100.0 and (tmp_path / "xi1e-4.traj").exists()
    # plain ase.io.read + BubbleCalculator gives the stored energy: the radii came along
    assert namespace["plain"].get_potential_energy() == namespace["last"].get_potential_energy()
