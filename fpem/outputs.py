"""Writing outputs: whole files and folders only, with the permissions of the user's umask.

``tempfile.mkstemp`` and ``mkdtemp`` create 0600 files and 0700 folders whatever the umask;
everything fpem writes goes through a temporary name and is then renamed into place, so the
permissions are set here to what ``open()`` and ``mkdir`` would give (0666 / 0777 less the
umask).  :func:`check_writable` tells an ``--out`` that can never be written from one that
can, before any work is done.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
from pathlib import Path

from fpem.errors import UsageError

__all__ = ["user_mode", "make_temp_dir", "replace_folder", "write_atomic", "check_writable"]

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
    if not out.exists():
        tmp.rename(out)
        return
    old = out.parent / f".{out.name}.old-{tmp.name}"
    out.rename(old)
    try:
        tmp.rename(out)
    except OSError:
        old.rename(out)                 # the old folder back, whole
        raise
    shutil.rmtree(old, ignore_errors=True)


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
