"""fpem.mechanism.kernel_cache: numba's cache files are dropped when any kernel module
changes (numba itself checks only the loaded function's own file)."""

from __future__ import annotations

from fpem.mechanism.kernel_cache import drop_stale_caches

MODULES = ("mechanism/a.py", "engine/b.py")


def _tree(tmp_path):
    for rel in MODULES:
        f = tmp_path / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("x = 1\n")
        cache = f.parent / "__pycache__"
        cache.mkdir(exist_ok=True)
        (cache / f"{f.stem}.k-1.py311.nbi").write_bytes(b"index")
        (cache / f"{f.stem}.k-1.py311.1.nbc").write_bytes(b"code")
        (cache / f"{f.stem}.cpython-311.pyc").write_bytes(b"pyc")


def _numba_files(tmp_path):
    return sorted(p.name for p in tmp_path.rglob("*.nb?"))


def test_a_change_in_any_kernel_module_drops_every_kernel_cache(tmp_path):
    _tree(tmp_path)
    assert drop_stale_caches(tmp_path, MODULES)          # no stamp yet: unknown provenance
    assert _numba_files(tmp_path) == []
    assert len(list(tmp_path.rglob("*.pyc"))) == 2       # Python's own cache is not touched
    _tree(tmp_path)
    assert not drop_stale_caches(tmp_path, MODULES)      # nothing changed: kept
    assert len(_numba_files(tmp_path)) == 4
    (tmp_path / "engine/b.py").write_text("x = 2\n")     # the callee's file changed
    assert drop_stale_caches(tmp_path, MODULES)
    assert _numba_files(tmp_path) == []                  # the caller's cache too


def test_the_package_keeps_its_stamp():
    """Importing the kernels stamps the checkout's kernel caches (a writable checkout)."""
    import fpem.mechanism.kernels as kernels
    from pathlib import Path
    folder = Path(kernels.__file__).parent / "__pycache__"
    assert (folder / "fpem-kernels.stamp").is_file()
    assert not drop_stale_caches()                       # just stamped: nothing to drop


def test_every_module_with_kernels_is_listed():
    """A module that compiles with numba (directly or through kernels._jit) and is not in
    KERNEL_MODULES keeps its stale cache
    when a kernel it inlines changes in another file (the check cannot see it)."""
    import re
    from pathlib import Path
    import fpem
    from fpem.mechanism.kernel_cache import KERNEL_MODULES
    root = Path(fpem.__file__).parent
    found = {p.relative_to(root).as_posix() for p in root.rglob("*.py")
             if re.search(r"^\s*(import numba|from numba|from fpem\.mechanism\.kernels import .*_jit)", p.read_text(encoding="utf-8"), re.M)
             and p.name != "kernel_cache.py"}
    assert found == set(KERNEL_MODULES)
