"""One numba cache folder per build of the package, chosen before any kernel is defined.

numba invalidates a cached kernel when *its own* source file changes, not when a kernel it calls
from another module does, nor (reliably) when numpy or llvmlite change. Instead of tracking who
calls whom, the whole package gets one key: the sha256 of every ``.py`` file under
``safety_sim/`` (relative path and bytes, in path order) and of the numba, numpy, llvmlite,
mujoco and Python versions. :func:`configure`, which ``safety_sim/__init__.py`` calls first
thing, points ``NUMBA_CACHE_DIR`` at ``<cache root>/safety_sim/numba-<key[:16]>``: any edit of
the package or upgrade of those libraries starts in a new, empty folder, and the cache files
no longer go into the package (a read-only install works). A ``NUMBA_CACHE_DIR`` the user set
is respected as it is. ``import safety_sim`` writes nothing: numba creates the folder when the
first ``cache=True`` kernel is defined (and, should it not be writable, falls back to its own
locations). Folders of older keys are left behind (``rm -r ~/.cache/safety_sim`` clears them).

This module must not import numba (numba reads ``NUMBA_CACHE_DIR`` when it is imported), so the
versions come from the installed distributions' metadata.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import MutableMapping
from importlib import metadata
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent
DISTRIBUTIONS = ("numba", "numpy", "llvmlite", "mujoco")
ENV_VAR = "NUMBA_CACHE_DIR"


def versions() -> tuple[str, ...]:
    """``name=version`` of each of :data:`DISTRIBUTIONS` (``name=none`` when not installed) and
    of the Python implementation, as the cache key hashes them."""
    out = []
    for name in DISTRIBUTIONS:
        try:
            out.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}=none")
    py = ".".join(str(v) for v in sys.version_info[:3])
    return (*out, f"{sys.implementation.name}={py}")


def cache_key(root: str | Path = PACKAGE_ROOT) -> str:
    """sha256 (hex) of the ``.py`` files under ``root`` (sorted by relative path; each file's
    path and length, then its bytes) and of :func:`versions`."""
    files = []
    for folder, subfolders, names in os.walk(root):
        subfolders[:] = [d for d in subfolders if d != "__pycache__"]  # no sources: not scanned
        files += [os.path.join(folder, n) for n in names if n.endswith(".py")]
    h = hashlib.sha256()
    for rel, path in sorted((Path(f).relative_to(root).as_posix(), f) for f in files):
        data = Path(path).read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    for v in versions():
        h.update(f"{v}\0".encode())
    return h.hexdigest()


def cache_root(environ: MutableMapping[str, str] | None = None) -> Path:
    """The user's cache folder: ``$XDG_CACHE_HOME`` when set to an absolute path, else
    ``%LOCALAPPDATA%`` on Windows, ``~/Library/Caches`` on macOS, ``~/.cache`` elsewhere."""
    env = os.environ if environ is None else environ
    xdg = env.get("XDG_CACHE_HOME", "")
    if xdg and os.path.isabs(xdg):
        return Path(xdg)
    if sys.platform == "win32":
        local = env.get("LOCALAPPDATA", "")
        return Path(local) if local else Path.home() / "AppData" / "Local"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    return Path.home() / ".cache"


def cache_dir(
    root: str | Path = PACKAGE_ROOT, environ: MutableMapping[str, str] | None = None
) -> Path:
    """The folder numba caches the kernels of the package at ``root`` in, unless the user chose
    one: ``<cache root>/safety_sim/numba-<key[:16]>``."""
    return cache_root(environ) / "safety_sim" / f"numba-{cache_key(root)[:16]}"


def configure(
    environ: MutableMapping[str, str] | None = None, root: str | Path = PACKAGE_ROOT
) -> str:
    """Set ``NUMBA_CACHE_DIR`` to :func:`cache_dir` unless it is already set (then it stays);
    returns the folder in effect. When numba was imported before (and read the variable then),
    its ``config.CACHE_DIR`` is set too. Writes no file."""
    env = os.environ if environ is None else environ
    chosen = env.get(ENV_VAR, "")
    if chosen:
        return chosen
    chosen = str(cache_dir(root, env))
    env[ENV_VAR] = chosen
    config = sys.modules.get("numba.core.config")
    if config is not None and environ is None:
        config.CACHE_DIR = chosen  # type: ignore[attr-defined]
    return chosen
