"""kernel_cache: one numba cache folder per build of the package, keyed by its sources."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from safety_sim import kernel_cache

REPO = Path(__file__).resolve().parents[1]


def _tree(root: Path) -> Path:
    """A tiny fake package: two modules, a subpackage, a non-source file and numba's leftovers."""
    pkg = root / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "kernels.py").write_text("def kernel():\n    return 1\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "loop.py").write_text("from pkg.kernels import kernel\n")
    (pkg / "notes.txt").write_text("not a source\n")
    (pkg / "sub" / "__pycache__" / "loop.run-1.py311.nbi").write_bytes(b"x")
    return pkg


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_the_key_follows_every_source_byte_and_path(tmp_path):
    pkg = _tree(tmp_path)
    key = kernel_cache.cache_key(pkg)
    assert len(key) == 64 and key == kernel_cache.cache_key(str(pkg))  # a str root too
    loop = pkg / "sub" / "loop.py"
    source = loop.read_bytes()
    loop.write_bytes(source.replace(b"kernel\n", b"kernel \n"))  # one byte more
    assert kernel_cache.cache_key(pkg) != key
    loop.write_bytes(source)
    assert kernel_cache.cache_key(pkg) == key  # the same sources: the same key
    loop.rename(pkg / "sub" / "loop2.py")  # the path is hashed, not only the bytes
    assert kernel_cache.cache_key(pkg) != key
    (pkg / "sub" / "loop2.py").rename(loop)
    (pkg / "sub" / "new.py").write_text("")  # an empty new module
    assert kernel_cache.cache_key(pkg) != key
    (pkg / "sub" / "new.py").unlink()
    (pkg / "notes.txt").write_text("edited\n")  # not a .py file
    (pkg / "sub" / "__pycache__" / "loop.run-1.py311.1.nbc").write_bytes(b"y")  # numba's files
    assert kernel_cache.cache_key(pkg) == key


def test_the_key_follows_the_library_versions(tmp_path, monkeypatch):
    pkg = _tree(tmp_path)
    key = kernel_cache.cache_key(pkg)
    found = kernel_cache.versions()
    assert [v.split("=")[0] for v in found] == [*kernel_cache.DISTRIBUTIONS, "cpython"]
    assert all(v.split("=")[1] not in ("", "none") for v in found)  # all four are installed
    bumped = (*found[:-1], "cpython=9.9.9")
    monkeypatch.setattr(kernel_cache, "versions", lambda: bumped)
    assert kernel_cache.cache_key(pkg) != key


def test_configure_sets_the_folder_or_keeps_the_users(tmp_path):
    pkg = _tree(tmp_path)
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    folder = kernel_cache.configure(env, root=pkg)
    expected = tmp_path / "cache" / "safety_sim" / f"numba-{kernel_cache.cache_key(pkg)[:16]}"
    assert folder == env["NUMBA_CACHE_DIR"] == str(expected)
    assert not (tmp_path / "cache").exists()  # numba makes it when it saves a kernel
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache"), "NUMBA_CACHE_DIR": "/somewhere/else"}
    assert kernel_cache.configure(env, root=pkg) == "/somewhere/else"
    assert env["NUMBA_CACHE_DIR"] == "/somewhere/else"


@pytest.mark.skipif(sys.platform in ("win32", "darwin"), reason="the XDG default is Linux's")
def test_the_cache_root_without_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    assert kernel_cache.cache_root({}) == tmp_path / ".cache"
    assert kernel_cache.cache_root({"XDG_CACHE_HOME": "relative"}) == tmp_path / ".cache"


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_a_read_only_tree_works(tmp_path):
    """(As root the permissions do not stop writes: then it checks that nothing is written.)"""
    pkg = _tree(tmp_path)
    before = _files(pkg)
    key = kernel_cache.cache_key(pkg)
    modes = {}
    for p in sorted(pkg.rglob("*"), reverse=True) + [pkg]:
        modes[p] = p.stat().st_mode
        p.chmod(stat.S_IMODE(modes[p]) & ~0o222)
    try:
        assert kernel_cache.cache_key(pkg) == key
        env: dict[str, str] = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
        assert kernel_cache.configure(env, root=pkg).endswith(key[:16])
    finally:
        for p, mode in modes.items():
            p.chmod(mode)
    assert _files(pkg) == before


def _import_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), **extra)
    return env


def _run(code: str, env: dict[str, str], cwd: Path = REPO) -> str:
    """stdout of ``python -c code`` (or of the script ``code`` names)."""
    args = [code] if code.endswith(".py") else ["-c", code]
    out = subprocess.run(
        [sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def test_importing_the_package_sets_the_folder_under_xdg(tmp_path):
    code = "import safety_sim, os; print(os.environ['NUMBA_CACHE_DIR'])"
    folder = Path(_run(code, _import_env(tmp_path)))
    key = kernel_cache.cache_key()
    assert folder == tmp_path / "xdg" / "safety_sim" / f"numba-{key[:16]}"
    assert not (tmp_path / "xdg").exists()  # nothing written at import
    mine = _run(code, _import_env(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "mine")))
    assert mine == str(tmp_path / "mine")


def test_numba_imported_first_gets_the_folder_too(tmp_path):
    code = (
        "import numba, os, safety_sim; "
        "print(numba.config.CACHE_DIR == os.environ['NUMBA_CACHE_DIR'], numba.config.CACHE_DIR)"
    )
    same, folder = _run(code, _import_env(tmp_path)).split()
    assert same == "True" and Path(folder).parent == tmp_path / "xdg" / "safety_sim"


def test_kernels_are_cached_under_the_key_not_in_the_package(tmp_path):
    """A kernel defined after the import caches in the keyed folder (numba creates it)."""
    script = tmp_path / "probe.py"
    script.write_text(
        "import os\n\nimport numba\n\nimport safety_sim  # noqa: F401\n\n\n"
        "@numba.njit(cache=True)\ndef plus_one(x):\n    return x + 1\n\n\n"
        "assert plus_one(1) == 2\nprint(os.environ['NUMBA_CACHE_DIR'])\n"
    )
    env = _import_env(tmp_path, PYTHONPATH=str(REPO))
    folder = Path(_run(str(script), env, cwd=tmp_path))
    assert folder.parent == tmp_path / "xdg" / "safety_sim"
    assert any(folder.rglob("*.nbi")) and not list(tmp_path.glob("__pycache__/*.nbi"))


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_a_read_only_install_imports(tmp_path):
    """A copy of the package's sources, read only: the import works and writes nothing (no
    bytecode either, which Python would skip in a read-only folder but root could write)."""
    site = tmp_path / "site"
    shutil.copytree(
        REPO / "safety_sim", site / "safety_sim", ignore=shutil.ignore_patterns("__pycache__")
    )
    before = _files(site)
    paths = sorted(site.rglob("*"), reverse=True) + [site]
    for p in paths:
        p.chmod(stat.S_IMODE(p.stat().st_mode) & ~0o222)
    try:
        env = _import_env(tmp_path, PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
        code = "import safety_sim, os; print(safety_sim.__file__, os.environ['NUMBA_CACHE_DIR'])"
        where, folder = _run(code, env, cwd=tmp_path).split()
    finally:
        for p in paths:
            p.chmod(stat.S_IMODE(p.stat().st_mode) | 0o200)
    assert Path(where).parent == site / "safety_sim"
    key = kernel_cache.cache_key(site / "safety_sim")
    assert folder == str(tmp_path / "xdg" / "safety_sim" / f"numba-{key[:16]}")
    assert _files(site) == before and not (tmp_path / "xdg").exists()
