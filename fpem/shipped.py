"""Where the shipped engine definitions and their generated model files live.

The bottom layer, beside :mod:`fpem.definition`: the command line, the scenarios and the
model-file generator all find the shipped engines here, so none of them imports another
for it.

The repository's ``models/`` folder is the one source of truth.  A wheel carries it as the
data folder ``fpem/_models/`` (``[tool.setuptools]`` in pyproject.toml maps the package
``fpem._models`` onto ``models/``), found here through :mod:`importlib.resources`; fpem run
from a checkout (``PYTHONPATH`` or ``pip install -e .``) reads ``models/`` beside ``fpem/``.
"""

from __future__ import annotations

import difflib
import tomllib
from importlib import resources
from pathlib import Path

from fpem.errors import UsageError

__all__ = ["DEFAULT_ENGINE", "repo_root", "checkout_root", "models_dir", "engines_dir",
           "urdf_dir", "mjcf_dir", "published_dir", "default_engine_path", "engine_names", "engine_titles",
           "engine_path", "resolve_engine", "repository_label"]

#: Name (file stem) of the default engine of every command (the thesis's inline four).
DEFAULT_ENGINE = "thesis_i4"

_PACKAGED = "_models"            # the data folder of an installed fpem: fpem/_models/


def repo_root() -> Path:
    """The folder that holds ``fpem/``: the checkout, or ``site-packages`` when installed.

    Use :func:`checkout_root` to ask whether fpem runs from a checkout.
    """
    return Path(__file__).resolve().parent.parent


def checkout_root() -> Path | None:
    """The repository checkout fpem runs from, or None when fpem is installed from a wheel.

    A checkout has ``pyproject.toml`` and ``models/engines/`` beside ``fpem/``.
    """
    root = repo_root()
    if (root / "pyproject.toml").is_file() and (root / "models" / "engines").is_dir():
        return root
    return None


def models_dir() -> Path:
    """The shipped ``models/`` folder: ``engines/``, ``urdf/`` and ``mjcf/``.

    ``fpem/_models`` of an installed package, else ``models/`` of the checkout.

    Raises
    ------
    FileNotFoundError
        Neither exists (an installation that lost its data files).
    """
    packaged = resources.files("fpem").joinpath(_PACKAGED)
    if packaged.is_dir():
        # an installed wheel is unpacked on disk, so the resource is a real folder
        return Path(str(packaged))
    root = checkout_root()
    if root is None:
        raise FileNotFoundError(f"{packaged}: the shipped engines are missing from this "
                                "installation of fpem; reinstall it")
    return root / "models"


def engines_dir() -> Path:
    """The shipped engine definitions, ``models/engines/*.toml``."""
    return models_dir() / "engines"


def published_dir() -> Path:
    """Published reference results kept with their provenance and licences,
    ``models/published/msl/<Model>/`` (the Modelica Standard Library's engine examples)."""
    return models_dir() / "published" / "msl"


def urdf_dir() -> Path:
    """The committed URDF files of the shipped engines, ``models/urdf/<name>.urdf``."""
    return models_dir() / "urdf"


def mjcf_dir() -> Path:
    """The committed MJCF files of the shipped engines, ``models/mjcf/<name>.xml``."""
    return models_dir() / "mjcf"


def default_engine_path() -> Path:
    """The default engine definition, shipped ``models/engines/thesis_i4.toml``."""
    return engines_dir() / f"{DEFAULT_ENGINE}.toml"


def engine_names() -> list[str]:
    """Names of the shipped engines (their file stems), sorted: ``["flat_twin", ...]``."""
    return sorted(p.stem for p in engines_dir().glob("*.toml"))


def engine_titles() -> dict[str, str]:
    """Shipped engine name -> the ``title`` of its definition, in name order.

    Read with :mod:`tomllib` only (no validation): a listing, not a load.
    """
    out = {}
    for name in engine_names():
        path = engines_dir() / f"{name}.toml"
        with path.open("rb") as f:
            out[name] = str(tomllib.load(f).get("title", ""))
    return out


def engine_path(name: str) -> Path:
    """The definition of shipped engine ``name``.

    Parameters
    ----------
    name : str
        A file stem (``"thesis_i4"``); the file name (``"thesis_i4.toml"``) and the engine's
        own ``name`` (``"thesis-i4"``) are accepted too.

    Raises
    ------
    UsageError
        No shipped engine has that name; the message lists the shipped names and suggests
        the nearest one.
    """
    names = engine_names()
    key = str(name).removesuffix(".toml").replace("-", "_")
    if key in names:
        return engines_dir() / f"{key}.toml"
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise UsageError(f"{name}: no such engine file, and no shipped engine of that name{hint} "
                     f"(shipped engines: {', '.join(names)})")


def resolve_engine(name_or_path: str | Path) -> Path:
    """The engine definition a command-line argument means: a path, or a shipped name.

    An existing path wins (a file ``thesis_i4`` in the working directory is that file); a
    bare name (no folder) is looked up among the shipped engines (:func:`engine_path`); a
    path that does not exist is returned as it is, for the loader to report.

    Raises
    ------
    UsageError
        A bare name that is neither a file nor a shipped engine (with a suggestion).
    """
    path = Path(name_or_path)
    if path.exists() or len(path.parts) != 1 or path.suffix not in ("", ".toml"):
        return path
    return engine_path(path.name)


def repository_label(path: str | Path) -> str | None:
    """``path`` as the repository names it, or None when it is not one of the repository's.

    A shipped file reads ``models/<sub>/<file>`` wherever fpem is installed (so a model file
    generated from an installed engine says the same as the committed one); another file of
    the checkout reads its checkout-relative POSIX path.
    """
    try:
        resolved = Path(path).resolve()
        roots = [(models_dir().resolve(), "models")]
        checkout = checkout_root()
        if checkout is not None:
            roots.append((checkout.resolve(), ""))
        for root, prefix in roots:
            if resolved.is_relative_to(root):
                rel = resolved.relative_to(root).as_posix()
                return f"{prefix}/{rel}" if prefix else rel
    except (OSError, ValueError):
        pass
    return None
