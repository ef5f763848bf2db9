"""One pressure path: ChargeModel (what simulate_engine runs) against CylinderPressureModel."""

import numpy as np
import pytest

import fpem
from fpem.engine.cylinder.charge import ChargeModel
from fpem.validation.pressure_path import PRESSURE_PATH_TOLERANCE, pressure_path_errors
from shipped_paths import ENGINES_DIR

ENGINES = sorted(p for p in ENGINES_DIR.glob("*.toml")
                 if fpem.load_engine(p).sections.get("combustion"))


@pytest.mark.parametrize("path", ENGINES, ids=lambda p: p.stem)
def test_paths_agree_at_round_off(path):
    """Every shipped engine: the two paths within 1e-12 of the largest pressure (the same
    expressions in another order; pressure_path.py derives the bound)."""
    e = pressure_path_errors(fpem.load_engine(path))
    assert e["cases"] == 12
    assert max(e["vector"], e["scalar"]) <= PRESSURE_PATH_TOLERANCE * e["scale"]


def test_a_drift_of_one_path_is_caught(monkeypatch):
    """The compression polytrope of ChargeModel.shape with the expansion exponent (the bug
    of issue 25) is 2.7 % of the peak pressure off: far outside the tolerance."""
    original = ChargeModel.shape

    def wrong_shape(self, psi, soc, fired=True):
        m = self.model
        kc = m._kc
        m._kc = m._ke
        try:
            return original(self, psi, soc, fired)
        finally:
            m._kc = kc

    monkeypatch.setattr(ChargeModel, "shape", wrong_shape)
    e = pressure_path_errors(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))
    # 1e-3: the bug moves the pressure by a few per cent; anything above round-off fails
    assert max(e["vector"], e["scalar"]) > 1e-3 * e["scale"]
