"""numba caches are dropped when any package source changes (a cached loop inlines other modules' kernels)."""

import os
import time

from ase_foam._cache import STAMP, guard_numba_cache, sources_stamp


def _package(tmp_path):
    root = tmp_path / "pkg"
    (root / "sub" / "__pycache__").mkdir(parents=True)
    (root / "__pycache__").mkdir()
    (root / "kernels.py").write_text("x = 1\n")
    (root / "sub" / "loops.py").write_text("y = 2\n")
    return root


def test_cache_files_survive_while_sources_are_unchanged_and_go_when_one_changes(tmp_path):
    root = _package(tmp_path)
    guard_numba_cache(root)
    caches = [root / "__pycache__" / "loops.f-1.py311.nbi", root / "sub" / "__pycache__" / "loops.f-1.py311.1.nbc"]
    for c in caches:
        c.write_bytes(b"cached")
    assert guard_numba_cache(root) == 0 and all(c.exists() for c in caches)
    kernels = root / "kernels.py"
    kernels.write_text("x = 10\n")  # an edit of a module other than the cached loop's
    later = time.time() + 5
    os.utime(kernels, (later, later))
    assert guard_numba_cache(root) == 2
    assert not any(c.exists() for c in caches)
    assert (root / "__pycache__" / STAMP).read_text() == sources_stamp(root)
