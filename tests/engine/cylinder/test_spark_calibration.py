"""fpem.engine.cylinder.spark_calibration: MBT on the model, the map scripts/mbt_spark_map.py prints."""

from __future__ import annotations

import numpy as np
import pytest

import fpem
from fpem.engine.params import EngineParams
from fpem.engine.commands.spark import SparkMap
from fpem.engine.cylinder.spark_calibration import (MBT_TOLERANCE_DEG, idle_retard, mbt_advance,
                                           mbt_spark_map, spark_section_toml)
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.mark.parametrize("p_man, omega", [(30e3, 75.0), (75e3, 150.0), (101e3, 400.0)])
def test_mbt_is_the_largest_gross_imep(i4, p_man, omega):
    params = EngineParams.from_engine(i4)
    mbt = mbt_advance(params, p_man, omega)
    imep = lambda a: float(np.mean(params.charge.steady_cycle(p_man, omega, a,
                                                              peak=False).gross_imep))
    best = imep(mbt)
    # a smooth maximum: 1 deg either side loses torque; the search's tolerance does not
    assert imep(mbt - 1.0) < best and imep(mbt + 1.0) < best
    assert imep(mbt + MBT_TOLERANCE_DEG) > best - 1e-4 * best


def test_the_computed_map_is_thesis_i4s_hand_made_one(i4):
    """thesis_i4's [spark] was made by hand on the same rule (MBT in 0.5 deg steps less the
    idle retard): the computed map, rounded to 0.5 deg, is within one step of it at the
    points checked (a wrong retard or a wrong optimum is off by 4-8 deg)."""
    params = EngineParams.from_engine(i4)
    speeds, loads = (75.0, 100.0, 150.0), (30e3, 75e3)
    got = mbt_spark_map(params, speeds, loads)
    shipped = SparkMap.from_engine(i4)
    want = [float(shipped(0.0, w, p)) for w in speeds for p in loads]
    assert np.max(np.abs(np.array(got["advance_deg"]) - want)) <= 0.5 + 1e-9
    text = spark_section_toml(got)
    assert text.startswith("[spark]") and text.count("rad/s\n") == len(speeds) + 1


def test_idle_retard():
    assert [idle_retard(w) for w in (50.0, 75.0, 87.5, 100.0, 150.0, 650.0)] == \
        [8.0, 8.0, 6.0, 4.0, 0.0, 0.0]


def test_the_defaults_are_the_plausible_physics():
    """An engine whose [combustion] gives only the compression ratio runs with wall heat
    transfer (Woschni) and the Fox-Cheng-Heywood residual gas, not a fixed 7 %."""
    from fpem.engine.cylinder.charge import ChargeSettings
    data = fpem.load_engine(ENGINES_DIR / "flat_twin.toml").to_dict()
    data["combustion"] = {"compression_ratio": 9.5}
    settings = ChargeSettings.from_engine(fpem.engine_from_dict(data, source="minimal"))
    assert settings.heat_transfer == "woschni"
    assert settings.residual_model == "fox-cheng-heywood"
    assert settings.residual_overlap_coefficient == 0.004
