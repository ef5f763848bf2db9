"""Shared fixtures: the shipped engine definitions."""

from pathlib import Path

import pytest

import fpem

ROOT = Path(__file__).resolve().parent.parent
ENGINES_DIR = ROOT / "models" / "engines"
ENGINE_FILES = sorted(ENGINES_DIR.glob("*.toml"))


@pytest.fixture(params=ENGINE_FILES, ids=lambda p: p.stem)
def engine(request):
    """Each shipped engine in turn."""
    return fpem.load_engine(request.param)


@pytest.fixture
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.fixture
def lumped():
    return fpem.load_engine(ENGINES_DIR / "thesis_lumped.toml")
