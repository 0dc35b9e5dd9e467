"""Keep numba's on-disk cache of a module's kernels in step with the kernels they call.

numba invalidates a cached kernel when *its own* source file changes, not when a kernel it
calls from another module does: after an edit of, say, ``robot._rate_limit_kernel`` the cached
compiled loop would still run the old one (the Python path the new one). A module whose
kernels call other modules' kernels calls :func:`refresh_dependent_cache` at import, before any
of its kernels runs: when the sources it depends on differ from those its cache was built with,
its cache files are deleted, so numba compiles them again from the current sources.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Iterable
from pathlib import Path


def _digest(paths: Iterable[Path]) -> str:
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def refresh_dependent_cache(module_file: str, dependencies: Iterable[str | Path]) -> bool:
    """Delete the numba cache of ``module_file``'s kernels if ``dependencies`` (source files of
    the modules its kernels call, relative to ``module_file``'s folder or absolute) changed
    since the cache was stamped; returns whether it did.

    The stamp lives beside numba's index files (``__pycache__/<module>.deps-<python>``). A
    read-only package folder (numba then caches elsewhere) is left alone.
    """
    here = Path(module_file)
    cache = here.parent / "__pycache__"
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    stamp = cache / f"{here.stem}.deps-{tag}"
    digest = _digest(here.parent / d for d in dependencies)
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for f in (*cache.glob(f"{here.stem}.*.nbi"), *cache.glob(f"{here.stem}.*.nbc")):
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return False
    return True
