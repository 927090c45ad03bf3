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
    guard_numba_cache(root, cache_dir="")
    caches = [root / "__pycache__" / "loops.f-1.py311.nbi", root / "sub" / "__pycache__" / "loops.f-1.py311.1.nbc"]
    for c in caches:
        c.write_bytes(b"cached")
    assert guard_numba_cache(root, cache_dir="") == 0 and all(c.exists() for c in caches)
    kernels = root / "kernels.py"
    kernels.write_text("x = 10\n")  # an edit of a module other than the cached loop's
    later = time.time() + 5
    os.utime(kernels, (later, later))
    assert guard_numba_cache(root, cache_dir="") == 2
    assert not any(c.exists() for c in caches)
    assert (root / "__pycache__" / STAMP).read_text() == sources_stamp(root)


def test_caches_under_numba_cache_dir_are_guarded_too(tmp_path):
    """With NUMBA_CACHE_DIR set numba keeps a folder per source folder there; an edit elsewhere drops them."""
    from ase_foam._cache import user_cache_dirs

    root = _package(tmp_path)
    user = tmp_path / "numba_cache"
    guard_numba_cache(root, cache_dir=user)
    dirs = user_cache_dirs(root, user)
    assert sorted(d.name.split("_")[0] for d in dirs) == ["pkg", "sub"]
    caches = [dirs[0] / "kernels.f-1.py311.nbi", dirs[1] / "loops.g-2.py311.1.nbc"]
    for c in caches:
        c.write_bytes(b"cached")
    assert guard_numba_cache(root, cache_dir=user) == 0 and all(c.exists() for c in caches)  # first caches kept
    kernels = root / "kernels.py"
    kernels.write_text("x = 10\n")
    later = time.time() + 5
    os.utime(kernels, (later, later))
    assert guard_numba_cache(root, cache_dir=user) == 2
    assert not any(c.exists() for c in caches)
    assert guard_numba_cache(root, cache_dir=user) == 0


def test_numba_names_its_user_cache_folders_as_the_guard_does(tmp_path):
    from numba.core.caching import _CacheLocator

    from ase_foam._cache import PACKAGE, user_cache_dirs

    expected = _CacheLocator.get_suitable_cache_subpath(str(PACKAGE / "kernels.py"))
    assert expected in [d.name for d in user_cache_dirs(PACKAGE, tmp_path)]
