"""kernel_cache: a module's numba cache goes when a module its kernels call changes."""

from __future__ import annotations

from safety_sim.kernel_cache import refresh_dependent_cache


def _cell(tmp_path):
    mod, dep = tmp_path / "loop.py", tmp_path / "callee.py"
    mod.write_text("# kernels\n")
    dep.write_text("def kernel(): return 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    files = [cache / "loop._run-10.py311.nbi", cache / "loop._run-10.py311.1.nbc"]
    other = cache / "callee.kernel-1.py311.nbi"  # another module's cache stays
    for f in (*files, other):
        f.write_bytes(b"x")
    return mod, dep, files, other


def test_cache_is_dropped_when_a_dependency_changes_and_kept_otherwise(tmp_path):
    mod, dep, files, other = _cell(tmp_path)
    assert refresh_dependent_cache(str(mod), [str(dep)])  # no stamp yet: start clean
    assert not any(f.exists() for f in files) and other.exists()
    for f in files:
        f.write_bytes(b"x")  # numba caches again
    assert not refresh_dependent_cache(str(mod), [str(dep)])
    assert all(f.exists() for f in files)
    dep.write_text("def kernel(): return 2\n")
    assert refresh_dependent_cache(str(mod), [str(dep)])
    assert not any(f.exists() for f in files) and other.exists()


def test_a_read_only_cache_folder_is_left_alone(tmp_path):
    mod, dep, files, _ = _cell(tmp_path)
    cache = tmp_path / "__pycache__"
    cache.chmod(0o500)
    try:
        assert refresh_dependent_cache(str(mod), [str(dep)]) in (False, True)  # no exception
    finally:
        cache.chmod(0o700)


def test_the_compiled_loop_stamps_its_dependencies():
    from pathlib import Path

    import safety_sim.compiled_loop as cl

    stamp = list((Path(cl.__file__).parent / "__pycache__").glob("compiled_loop.deps-*"))
    assert stamp and len(stamp[0].read_text()) == 64


def test_dependencies_are_relative_to_the_module(tmp_path):
    mod, dep, files, _ = _cell(tmp_path)
    assert refresh_dependent_cache(str(mod), ["callee.py"])
    for f in files:
        f.write_bytes(b"x")
    assert not refresh_dependent_cache(str(mod), ["callee.py"])
    dep.write_text("def kernel(): return 3\n")
    assert refresh_dependent_cache(str(mod), ["callee.py"])
