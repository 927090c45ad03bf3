"""Keep numba's on-disk caches consistent with the package's sources.

numba's ``cache=True`` keys each cached function on its *own* source file
only. A kernel that another module's jitted loop calls is compiled into that
loop, so after an edit or an upgrade that changes ``kernels.py`` but not
``optimize.py`` the cached FIRE loop would keep running the old kernel,
silently (measured: a fast and a step-by-step FIRE run, meant to be
bit-identical, differed by 2e-16 after one step). At import the package
compares a stamp of all its sources (names, sizes, modification times) with
the one stored beside the caches and, when they differ, removes the cache
files (``*.nbi``, ``*.nbc``) so that everything recompiles together. Where
``NUMBA_CACHE_DIR`` is set (a read-only install, a cluster's scratch) numba
keeps the caches there, one folder per source folder, and those are guarded
the same way.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
STAMP = "ase_foam_sources.stamp"


def sources_stamp(root: Path = PACKAGE) -> str:
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        st = path.stat()
        digest.update(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def user_cache_dirs(root: Path, cache_dir: str | Path) -> list[Path]:
    """Where numba keeps the caches of ``root``'s sources under ``cache_dir`` (``NUMBA_CACHE_DIR``).

    One folder per source folder, named by numba's own rule
    (``_CacheLocator.get_suitable_cache_subpath``: the folder's name and the
    SHA-1 of its absolute path, symbolic links kept as they are).
    """
    from numba.core.caching import _CacheLocator

    sources = {str(p.parent / "_.py") for p in root.rglob("*.py")} | {str(root / "_.py")}
    return sorted(Path(cache_dir) / _CacheLocator.get_suitable_cache_subpath(f) for f in sources)


def _drop_if_stale(stamp: str, stamp_file: Path, tree: Path) -> int:
    """Remove the cache files under ``tree`` unless ``stamp_file`` holds ``stamp``; then write it."""
    try:
        if stamp_file.read_text() == stamp:
            return 0
    except OSError:
        pass
    removed = 0
    for pattern in ("*.nbi", "*.nbc"):
        for f in tree.rglob(pattern):
            try:
                f.unlink()
                removed += 1
            except OSError:
                pass
    try:
        stamp_file.parent.mkdir(parents=True, exist_ok=True)
        stamp_file.write_text(stamp)
    except OSError:  # a read-only install: numba then caches under NUMBA_CACHE_DIR, guarded below
        pass
    return removed


def guard_numba_cache(root: Path = PACKAGE, cache_dir: str | Path | None = None) -> int:
    """Drop the package's numba cache files if any source changed since they were written; returns the count.

    ``cache_dir``: numba's ``NUMBA_CACHE_DIR`` (read from numba's configuration when None; empty: unset).
    """
    if cache_dir is None:
        from numba.core import config

        cache_dir = config.CACHE_DIR
    stamp = sources_stamp(root)
    removed = _drop_if_stale(stamp, root / "__pycache__" / STAMP, root)
    if cache_dir:  # stamped even before numba writes there, so that its first caches are kept
        for d in user_cache_dirs(root, cache_dir):
            removed += _drop_if_stale(stamp, d / STAMP, d)
    return removed
