"""Fixtures of the march kernels' tests."""

import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.operating.steady import throttle_for_speed
from fpem.engine.params import EngineParams
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module", params=["a", "mvem", "b quasi-steady"])
def mean_engine(request):
    """``(params, throttles, charge)``: each run of the quasi-steady charge (realizations a
    and MVEM, and b with ``charge="quasi-steady"``), with the throttles whose mean-value
    steady states run at 75 and 150 rad/s."""
    real, _, charge = request.param.partition(" ")
    params = EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"), real)
    base = EngineInputs(throttle=0.0)
    return (params, {w: throttle_for_speed(params, base, w) for w in (75.0, 150.0)},
            charge or "conserved")
