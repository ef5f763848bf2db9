"""fpem.shipped: where the shipped engines live, and engine names given instead of paths.

Run from the checkout here; tests/test_packaging.py runs the same from an unpacked wheel.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import fpem

from fpem import shipped
from fpem.errors import UsageError
from shipped_paths import ENGINE_FILES, ENGINES_DIR, ROOT


def test_checkout_layout():
    assert shipped.checkout_root() == ROOT
    assert shipped.models_dir() == ROOT / "models"
    assert shipped.engines_dir() == ENGINES_DIR
    assert shipped.urdf_dir() == ROOT / "models" / "urdf"
    assert shipped.mjcf_dir() == ROOT / "models" / "mjcf"
    assert shipped.default_engine_path() == ENGINES_DIR / "thesis_i4.toml"
    assert shipped.engine_names() == [p.stem for p in ENGINE_FILES]


def test_titles_are_the_definitions_titles():
    titles = shipped.engine_titles()
    assert list(titles) == shipped.engine_names()
    assert titles["thesis_i4"] == "1.3 L inline four of the thesis (chapter 4, Table A.1)"
    assert all(titles.values())


@pytest.mark.parametrize("name", ["v6_60", "v6-60", "v6_60.toml"])
def test_a_name_means_the_shipped_file(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                      # from anywhere
    assert shipped.resolve_engine(name) == ENGINES_DIR / "v6_60.toml"
    assert shipped.engine_path(name) == ENGINES_DIR / "v6_60.toml"


def test_a_path_means_the_path(tmp_path, monkeypatch):
    own = tmp_path / "mine.toml"
    own.write_text("", encoding="utf-8")
    assert shipped.resolve_engine(own) == own
    assert shipped.resolve_engine(str(ENGINES_DIR / "inline3.toml")) == \
        ENGINES_DIR / "inline3.toml"
    monkeypatch.chdir(tmp_path)
    assert shipped.resolve_engine("mine.toml") == Path("mine.toml")
    # a path with a folder that does not exist is left for the loader to report
    assert shipped.resolve_engine("nowhere/thesis_i4.toml") == Path("nowhere/thesis_i4.toml")


def test_a_name_that_is_also_a_path_means_the_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("thesis_i4").write_text("", encoding="utf-8")
    assert shipped.resolve_engine("thesis_i4") == Path("thesis_i4")
    assert shipped.resolve_engine("thesis_i4.toml") == ENGINES_DIR / "thesis_i4.toml"


def test_unknown_name_lists_the_shipped_names_and_suggests_the_nearest():
    with pytest.raises(UsageError) as err:
        shipped.resolve_engine("thesis_14")
    text = str(err.value)
    assert text.startswith("thesis_14: no such engine file, and no shipped engine")
    assert "did you mean 'thesis_i4'?" in text
    assert all(name in text for name in shipped.engine_names())
    with pytest.raises(UsageError) as err:
        shipped.engine_path("diesel")
    assert "did you mean" not in str(err.value) and "flat_twin" in str(err.value)


def test_repository_label():
    assert shipped.repository_label(ENGINES_DIR / "flat_twin.toml") == \
        "models/engines/flat_twin.toml"
    assert shipped.repository_label(ROOT / "tests" / "conftest.py") == "tests/conftest.py"
    assert shipped.repository_label(Path("/")) is None


#: Idle speed of each shipped engine, rad/s: 75 (716 rpm) for all but the 250 cc single,
#: 100 rad/s (955 rpm; a real single of that size idles at 1000-1500 rpm; its flywheel,
#: 0.045 kg m^2, also holds 75 rad/s: 35.8 kPa, 28.5 %).
IDLE = {"single_offset": 100.0}


def _with_combustion():
    import tomllib
    return [p for p in ENGINE_FILES if "combustion" in tomllib.loads(p.read_text("utf-8"))]


@pytest.mark.slow
@pytest.mark.parametrize("path", _with_combustion(), ids=lambda p: p.stem)
def test_every_shipped_engine_idles_plausibly(path):
    """At its idle speed and with its own load and spark, every shipped engine with a
    cylinder-pressure model idles where real spark-ignition engines do: manifold pressure
    28-45 kPa, gross indicated efficiency 20-38 % (Heywood; docs/plausibility.md).  Before
    the plausible defaults the illustrative engines idled at 13 kPa and 42 %."""
    from fpem.engine.operating_point import operating_point
    from fpem.engine.params import EngineParams
    engine = fpem.load_engine(path)
    op = operating_point(EngineParams.from_engine(engine), IDLE.get(path.stem, 75.0))
    assert 28e3 <= op.manifold_pressure <= 45e3, op
    assert 0.20 <= op.indicated_efficiency <= 0.38, op
