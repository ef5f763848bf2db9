"""Writing outputs: whole files and folders only, with the permissions of the user's umask.

``tempfile.mkstemp`` and ``mkdtemp`` create 0600 files and 0700 folders whatever the umask;
everything fpem writes goes through a temporary name and is then renamed into place, so the
permissions are set here to what ``open()`` and ``mkdir`` would give (0666 / 0777 less the
umask).  :func:`check_writable` tells an ``--out`` that can never be written from one that
can, before any work is done.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import threading
from pathlib import Path

from fpem.errors import UsageError
from fpem.interrupts import committing

__all__ = ["user_mode", "make_temp_dir", "replace_folder", "move_into", "write_atomic",
           "check_writable", "json_text", "JSON_DIGITS"]

#: Significant digits of the floats in every JSON file fpem writes: the 13th-17th digits
#: of a computed figure are rounding noise (``15.000000000000194`` for a load of 15 N m),
#: and 12 keep a relative resolution of 1e-12, far below any tolerance of the project.
JSON_DIGITS = 12

_UMASK_LOCK = threading.Lock()


def user_mode(directory: bool = False) -> int:
    """Permission bits a new file (``0o666``) or folder (``0o777``) gets under the umask."""
    with _UMASK_LOCK:              # os.umask can only be read by setting it
        mask = os.umask(0o022)
        os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def make_temp_dir(parent: str | Path, prefix: str, suffix: str = "") -> Path:
    """A new empty folder in ``parent`` (created if missing) with the umask's permissions.

    Returns
    -------
    Path
        The folder, named ``<prefix><random><suffix>``; the caller renames it into place or
        removes it.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    os.chmod(folder, user_mode(directory=True))
    return folder


def replace_folder(tmp: Path, out: Path) -> None:
    """Move the finished folder ``tmp`` (from :func:`make_temp_dir` beside ``out``) to
    ``out``, replacing an old ``out`` whole: the old folder is renamed aside first, put back
    when the move fails, and removed after it."""
    with committing():                  # not after a Ctrl-C; one during the move waits
        if not out.exists():
            tmp.rename(out)
            return
        old = out.parent / f".{out.name}.old-{tmp.name}"
        out.rename(old)
        try:
            tmp.rename(out)
        except OSError:
            old.rename(out)             # the old folder back, whole
            raise
    shutil.rmtree(old, ignore_errors=True)


def move_into(tmp: Path, out: Path) -> list[Path]:
    """Move every file and folder of the finished folder ``tmp`` into ``out`` (created if
    missing), replacing same-named entries and keeping the others; returns the new paths.
    Not begun after a Ctrl-C (:func:`fpem.interrupts.committing`)."""
    written = []
    with committing():
        out.mkdir(parents=True, exist_ok=True)
        for item in sorted(tmp.iterdir()):
            dest = out / item.name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)
            os.replace(item, dest)
            written.append(dest)
    return written


def write_atomic(path: str | Path, content: str | bytes) -> Path:
    """Write ``content`` (str as UTF-8, LF line ends kept) to ``path`` through a temporary
    file in the same folder: either the old file stays or the complete new one replaces it.
    The file gets the umask's permissions; missing parent folders are created.
    """
    path = Path(path)
    data = content.encode("utf-8") if isinstance(content, str) else content
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        os.chmod(temporary, user_mode())
        with committing():
            os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise
    return path


def check_writable(path: str | Path, option: str = "--out", folder: bool = True) -> Path:
    """Raise :class:`UsageError` (one line) unless ``path`` can be written.

    Parameters
    ----------
    path : str or Path
        An output folder (``folder=True``) or file.
    option : str
        The command-line option, for the message.
    folder : bool
        Whether ``path`` names a folder (it may exist) or a file (its folder may be missing).

    Returns
    -------
    Path
        ``path``.  Nothing is left behind: the check creates and removes a probe folder in
        the nearest existing ancestor.
    """
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise UsageError(f"{option} {path}: exists and is not a folder")
        if not folder and path.is_dir():
            raise UsageError(f"{option} {path}: is a folder; give a file name")
    anchor = path if folder and path.is_dir() else path.parent
    while not anchor.exists() and anchor != anchor.parent:
        anchor = anchor.parent
    if not anchor.is_dir():
        raise UsageError(f"{option} {path}: {anchor} is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fpem-probe-", dir=anchor))
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write in {anchor}: "
                         f"{exc.strerror or exc}") from None
    return path


def _rounded(x):
    """``x`` with every float rounded to :data:`JSON_DIGITS` significant digits."""
    if isinstance(x, float) or type(x).__name__ in ("float64", "float32", "float16"):
        x = float(x)
        return float(f"{x:.{JSON_DIGITS}g}") if math.isfinite(x) else x
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_rounded(v) for v in x]
    return x


def json_text(data, **kw) -> str:
    """``json.dumps(data, **kw)`` with the floats rounded to :data:`JSON_DIGITS` significant
    digits: the one place where fpem's JSON outputs (metrics, summaries, sweep and
    steady-state figures) are formatted.  ``default`` converts what JSON lacks (numpy arrays
    and scalars become lists and numbers by default)."""
    kw.setdefault("default", _json_default)
    return json.dumps(_rounded(_plain(data, kw["default"])), **kw)


def _json_default(x):
    tolist = getattr(x, "tolist", None)      # numpy arrays and scalars
    if tolist is not None:
        return tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _plain(x, default):
    """Numpy scalars and arrays made Python numbers and lists before the rounding."""
    if isinstance(x, dict):
        return {k: _plain(v, default) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v, default) for v in x]
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    try:
        return _plain(default(x), default)
    except TypeError:
        return x
