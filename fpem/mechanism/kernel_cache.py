"""numba's disk cache of fpem's kernels, dropped when any kernel module changed.

numba's cache checks only the source file of the function it loads, not the files of the
compiled functions it calls, so a kernel whose callee changed in another file would load
stale machine code.  :func:`drop_stale_caches` (run by :mod:`fpem.mechanism.kernels` on
import, before any kernel loads) keeps a stamp in each kernel module's ``__pycache__``:
a hash of every kernel module's bytes and numba's version.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numba

__all__ = ["KERNEL_MODULES", "drop_stale_caches"]

#: Every module of fpem with compiled kernels, relative to the package.  numba's disk cache
#: checks only the source file of the function it loads, not the files of the compiled
#: functions it calls: a kernel whose callee changed in another file would load stale
#: machine code (seen after a merge: the compiled RK4 of the old gravity-free signature
#: drove thesis_i4 from 314 to 265 rad/s while the Python loop held 303-314).
#: Every module that imports numba is here (tests/mechanism/test_kernel_cache.py checks it:
#: the step march's modules and the cranking kernel were missing until 24 Dec 2026, so an
#: edit of ``mean_kernel.mean_gas`` ran the old machine code of ``step_kernel.march``).
KERNEL_MODULES = ("mechanism/kernels.py", "mechanism/rk4_kernel.py", "mechanism/tables.py",
                  "engine/march/kernels/sweep_kernel.py",
                  "engine/march/kernels/segment_kernels.py",
                  "engine/march/kernels/step_kernel.py", "engine/march/kernels/kink_kernel.py",
                  "engine/march/kernels/mean_kernel.py", "engine/march/kernels/input_calls.py",
                  "engine/cylinder/charge_kernel.py", "engine/cranking/kernel.py")
_STAMP = "fpem-kernels.stamp"


def drop_stale_caches(root=None, modules=KERNEL_MODULES) -> bool:
    """Delete numba's cache files in the kernel modules' ``__pycache__`` folders when any
    kernel module (or numba) changed since they were written; True when it deleted.

    The folders hold a stamp: a hash of every kernel module's bytes and numba's version.
    A folder that cannot be written is left as it is (numba then caches elsewhere)."""
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)
    digest = hashlib.sha256(numba.__version__.encode())
    for rel in modules:
        try:
            digest.update((root / rel).read_bytes())
        except OSError:
            digest.update(rel.encode())
    stamp_text = digest.hexdigest()
    dropped = False
    for folder in sorted({(root / rel).parent / "__pycache__" for rel in modules}):
        stamp = folder / _STAMP
        try:
            if stamp.read_text(encoding="ascii") == stamp_text:
                continue
        except OSError:
            pass
        try:
            for f in list(folder.glob("*.nbi")) + list(folder.glob("*.nbc")):
                f.unlink(missing_ok=True)
                dropped = True
            folder.mkdir(exist_ok=True)
            stamp.write_text(stamp_text, encoding="ascii")
        except OSError:
            pass
    return dropped


