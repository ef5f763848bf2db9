"""The built distribution: what the wheel and the sdist hold, and the wheel run elsewhere.

The wheel is built once per session (``python -m build --no-isolation``: sdist first, then the
wheel from the unpacked sdist, as in CI) from a copy of the checkout, so the checkout gets no
``build/`` or ``*.egg-info``.  Then it is unpacked (a pure-Python wheel unpacked is its
installed layout) and the CLI runs from a temporary folder with only the unpacked wheel on
the path: the shipped engines and model files must come from the package, never from here.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from fpem._version import __version__
from shipped_paths import ENGINE_FILES, ROOT

MODELS = ROOT / "models"
SHIPPED_SUBFOLDERS = ("engines", "urdf", "mjcf")


def _shipped_files() -> list[str]:
    """Every file under models/engines, models/urdf and models/mjcf, relative to models/."""
    return sorted(p.relative_to(MODELS).as_posix() for sub in SHIPPED_SUBFOLDERS
                  for p in (MODELS / sub).iterdir() if p.is_file())


def _code_files() -> list[str]:
    return sorted([p.relative_to(ROOT).as_posix() for top in ("fpem", "reference_sims")
                   for p in (ROOT / top).rglob("*.py") if "__pycache__" not in p.parts]
                  + ["fpem_entry.py"])       # the console script's module (Ctrl-C at import)


def _clean_env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(extra)
    return env


@dataclass(frozen=True)
class Built:
    wheel: Path
    sdist: Path


@pytest.fixture(scope="session")
def built(tmp_path_factory) -> Built:
    """Wheel and sdist of a copy of this checkout (what .gitignore ignores is left out)."""
    tmp = tmp_path_factory.mktemp("build")
    ignored = [line.strip().rstrip("/") for line in
               (ROOT / ".gitignore").read_text(encoding="utf-8").splitlines()
               if line.strip() and not line.startswith("#")]
    source = tmp / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", *ignored))
    run = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir",
                          str(tmp / "dist"), str(source)],
                         capture_output=True, text=True, env=_clean_env(), timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    wheels = sorted((tmp / "dist").glob("fpem-*.whl"))
    sdists = sorted((tmp / "dist").glob("fpem-*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted((tmp / "dist").iterdir())
    return Built(wheels[0], sdists[0])


# --------------------------------------------------------------------------- configuration

def test_the_version_has_one_home():
    """pyproject.toml takes the version from fpem/_version.py (the wheel test checks the
    built metadata); fpem and the CLI import the same name."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" not in config["project"] and config["project"]["dynamic"] == ["version"]
    assert config["tool"]["setuptools"]["dynamic"]["version"] == \
        {"attr": "fpem._version.__version__"}
    import fpem
    assert fpem.__version__ is __version__


# --------------------------------------------------------------------------- contents

def test_wheel_holds_every_shipped_file_and_module(built):
    names = set(zipfile.ZipFile(built.wheel).namelist())
    shipped = _shipped_files()
    assert len(shipped) >= 3 * len(ENGINE_FILES)        # a definition, a URDF, an MJCF each
    missing = [f for f in shipped if f"fpem/_models/{f}" not in names]
    assert not missing, f"{built.wheel.name} lacks models/{missing}"
    missing = [f for f in _code_files() if f not in names]
    assert not missing, f"{built.wheel.name} lacks {missing}"
    # nothing of the checkout besides the packages (no tests, no top-level models/)
    tops = {n.split("/")[0] for n in names}
    assert tops == {"fpem", "reference_sims", "fpem_entry.py",
                    f"fpem-{__version__}.dist-info"}, tops


def test_wheel_metadata(built):
    wheel = zipfile.ZipFile(built.wheel)
    info = f"fpem-{__version__}.dist-info"
    meta = wheel.read(f"{info}/METADATA").decode()
    headers = dict(line.split(": ", 1) for line in meta.split("\n\n")[0].splitlines()
                   if ": " in line and not line.startswith(" "))
    assert headers["Version"] == __version__
    assert headers["License-Expression"] == "MIT"
    assert "Copyright (c) 2026 fpem developers" in wheel.read(f"{info}/licenses/LICENSE").decode()
    assert "fpem = fpem_entry:main" in wheel.read(f"{info}/entry_points.txt").decode()


def test_sdist_holds_models_license_and_tests(built):
    with tarfile.open(built.sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    wanted = [f"models/{f}" for f in _shipped_files()] + [
        "LICENSE", "pyproject.toml", "README.md", "tests/shipped_paths.py", ".ci/run",
        *_code_files()]
    missing = [f for f in wanted if f not in names]
    assert not missing, f"{built.sdist.name} lacks {missing}"


# --------------------------------------------------------------------------- installed use

@pytest.fixture(scope="session")
def installed(built, tmp_path_factory):
    """(run, cwd): the unpacked wheel, and a function running ``python -m fpem ARGS`` in
    ``cwd`` (a folder outside the checkout) with only the unpacked wheel on the path."""
    site = tmp_path_factory.mktemp("site")
    zipfile.ZipFile(built.wheel).extractall(site)
    cwd = tmp_path_factory.mktemp("elsewhere")

    def run(*args: str, code: str | None = None) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-c", code] if code else [sys.executable, "-m", "fpem", *args]
        return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300,
                              env=_clean_env(PYTHONPATH=str(site), MPLBACKEND="Agg"))
    return site, cwd, run


def test_installed_package_reads_its_own_models(installed):
    site, _, run = installed
    probe = run(code="import fpem, fpem.shipped as s; "
                     "print(fpem.__file__); print(s.models_dir()); print(s.checkout_root())")
    assert probe.returncode == 0, probe.stderr
    module, models, checkout = probe.stdout.splitlines()
    assert Path(module).is_relative_to(site) and Path(models) == site / "fpem" / "_models"
    assert checkout == "None"


def test_installed_version_and_engines(installed):
    _, _, run = installed
    version = run("--version")
    assert version.returncode == 0 and version.stdout == f"fpem {__version__}\n"
    engines = run("engines")
    assert engines.returncode == 0, engines.stderr
    assert [line.split()[0] for line in engines.stdout.splitlines()] == \
        [p.stem for p in ENGINE_FILES]


def test_installed_generate_writes_the_committed_files_into_the_cwd(installed):
    """An engine named from the package: the files equal the committed ones byte for byte
    (their header names ``models/engines/thesis_i4.toml`` wherever fpem is installed)."""
    _, cwd, run = installed
    gen = run("generate", "thesis_i4")
    assert gen.returncode == 0, gen.stderr
    for sub, name in (("urdf", "thesis_i4.urdf"), ("mjcf", "thesis_i4.xml")):
        assert (cwd / "models" / sub / name).read_bytes() == (MODELS / sub / name).read_bytes()


def test_installed_quick_validation_uses_both_references(installed):
    """``fpem validate --quick`` on a shipped engine: the packaged definition, the packaged
    URDF/MJCF (checked current) and both references."""
    site, cwd, run = installed
    val = run("validate", "--engine", "single_offset", "--quick", "--out", "quick")
    assert val.returncode == 0, val.stderr[-3000:]
    metrics = json.loads((cwd / "quick" / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["engine"] == "single-offset"
    refs = {c["reference"] for c in metrics["checks"]}
    assert {"pinocchio-urdf", "pinocchio-mjcf", "mujoco-soft", "mujoco-exact"} <= refs
    assert metrics["passed"] and all(c["passed"] for c in metrics["checks"] if c["required"])
    assert Path(metrics["source"]) == site / "fpem" / "_models" / "engines" / "single_offset.toml"
