"""Keep numba's on-disk caches consistent with the package's sources.

numba's ``cache=True`` keys each cached function on its *own* source file
only. A kernel that another module's jitted loop calls is compiled into that
loop, so after an edit or an upgrade that changes ``kernels.py`` but not
``optimize.py`` the cached FIRE loop would keep running the old kernel,
silently (measured: a fast and a step-by-step FIRE run, meant to be
bit-identical, differed by 2e-16 after one step). At import the package
compares a stamp of all its sources (names, sizes, modification times) with
the one stored beside the caches and, when they differ, removes the cache
files (``*.nbi``, ``*.nbc``) so that everything recompiles together.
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


def guard_numba_cache(root: Path = PACKAGE) -> int:
    """Drop the package's numba cache files if any source changed since they were written; returns the count."""
    cache = root / "__pycache__"
    stamp_file = cache / STAMP
    stamp = sources_stamp(root)
    try:
        if stamp_file.read_text() == stamp:
            return 0
    except OSError:
        pass
    removed = 0
    for pattern in ("*.nbi", "*.nbc"):
        for f in root.rglob(pattern):
            try:
                f.unlink()
                removed += 1
            except OSError:
                pass
    try:
        cache.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)
    except OSError:  # a read-only install: numba then caches elsewhere, keyed the same way
        pass
    return removed
