"""The starter's torque-speed line on the crank."""

import pytest

from fpem.engine.cranking.starter import StarterParameters, starter_torque


def test_stall_and_free_speed():
    s = StarterParameters(stall_torque=15.0, free_speed_rpm=3000.0, ratio=12.0,
                          pinion_inertia=2e-3, motor_resistance=0.012, battery_resistance=0.0)
    # at rest: ratio x stall torque (exact arithmetic of the line: 1 ulp)
    assert float(starter_torque(s, 1.0, 0.0)) == pytest.approx(180.0, rel=1e-15)
    free = 3000.0 * 3.141592653589793 / 30.0 / 12.0
    assert s.crank_free_speed == pytest.approx(free, rel=1e-15)
    assert float(starter_torque(s, 1.0, free)) == pytest.approx(0.0, abs=1e-12)
    assert float(starter_torque(s, 1.0, 2 * free)) == 0.0          # the clutch overruns
    assert float(starter_torque(s, 1.0, 0.5 * free)) == pytest.approx(90.0, rel=1e-14)
    assert s.reflected_inertia == pytest.approx(144 * 2e-3, rel=1e-15)


def test_battery_sag_engagement_and_ramp():
    s = StarterParameters(stall_torque=15.0, ratio=12.0, motor_resistance=0.012,
                          battery_resistance=0.006, engage_time=0.5, ramp_time=0.1)
    # R_m / (R_m + R_b) = 2/3 of the stall torque
    assert s.crank_stall_torque == pytest.approx(120.0, rel=1e-14)
    assert float(starter_torque(s, 0.49, 0.0)) == 0.0
    assert float(starter_torque(s, 0.55, 0.0)) == pytest.approx(60.0, rel=1e-12)
    assert float(starter_torque(s, 0.7, 0.0)) == pytest.approx(120.0, rel=1e-14)
