"""Fixtures of the whole-engine tests: the inline four's parameters and the throttles of its
two thesis speeds."""

import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import throttle_for_speed
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def params():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))


@pytest.fixture(scope="module")
def throttles(params):
    """Throttle angles whose mean-value steady states run at 75 and 150 rad/s (Appendix A)."""
    base = EngineInputs(throttle=0.0)
    return {w: throttle_for_speed(params, base, w) for w in (75.0, 150.0)}
