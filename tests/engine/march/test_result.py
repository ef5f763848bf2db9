"""Whole-engine result (fpem.engine.march.result): array shapes, reactions, per-cycle IMEP."""

import numpy as np
import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.mechanism.phasing import firing_angles


def test_result_arrays(params, throttles):
    inp = EngineInputs(throttle=throttles[150.0])
    r = simulate_engine(params, inp, 0.3)
    n = r.time.size
    assert r.time[0] == 0.0 and r.time[-1] <= 0.3 and r.time[-1] > 0.29
    for name in ("crank_angle", "speed", "manifold_pressure", "fuel_film", "throttle_deg",
                 "crank_torque", "delivered_air_fuel_ratio"):
        assert getattr(r, name).shape == (n,), name
    assert r.cylinder_pressure.shape == r.piston_force.shape == (n, 4)
    assert r.rod_tension.shape == (n, 4)
    assert r.piston_pin_force.shape == r.crank_pin_force.shape == (n, 4, 2)
    np.testing.assert_allclose(r.piston_position,
                               fpem.piston_position(params.engine, r.crank_angle))
    # reactions are those of the reduced model at the solution
    j = fpem.joint_reactions(params.engine, r.crank_angle[::97], r.speed[::97],
                             r.crank_torque[::97], r.piston_force[::97])
    np.testing.assert_allclose(r.rod_tension[::97], j.rod_tension)
    # per-cycle IMEP: the steady cycle's at the manifold pressure and speed of that cylinder's
    # last cycle (the pressure follows P_man within the cycle, which moves it by ~0.1 %)
    assert r.cycle_imep.shape[1] == 4 and r.cycle_imep.shape[0] >= 2
    spark = params.spark_schedule(EngineInputs(throttle=0.0))
    for b in range(4):
        t_f = r.cycle_firing_time[-1, b]
        period = 4 * np.pi / r.speed[-1]
        near = np.abs(r.time - t_f) < 0.5 * period
        p_b = float(np.mean(r.manifold_pressure[near]))
        w_b = r.mean_speed(t_f - 0.5 * period, t_f + 0.5 * period)
        ref = params.charge.steady_cycle(p_b, w_b, spark.advance_deg(t_f, w_b, p_b)).net_imep
        assert r.cycle_imep[-1, b] == pytest.approx(ref[b], rel=3e-3)
    assert np.all(np.isfinite(r.cycle_firing_time))
    # the peak pressure lies after firing TDC
    k = np.argmax(r.cylinder_pressure[:, 0])
    psi = np.degrees(np.mod(r.crank_angle[k] - firing_angles(params.engine)[0] + np.pi,
                            4 * np.pi) - np.pi)
    assert 0.0 < psi < 40.0


def test_piston_force_is_the_pressures_when_read(params, throttles):
    """The piston force is computed from the cylinder pressure when first read, so a result
    never asked for it (a batch's, kept by the hundred) does not hold a fifth more arrays;
    its values are the gas force on each piston, realization a's zeros, the MVEM's None."""
    inp = EngineInputs(throttle=throttles[150.0])
    r = simulate_engine(params, inp, 0.1)
    assert "piston_force" not in r.__dict__             # not held before it is read
    pm = params.pressure_model
    expected = (r.cylinder_pressure - pm.parameters.crankcase_pressure) * pm.piston_area
    # the same expression on the same arrays: the same bits
    np.testing.assert_array_equal(r.piston_force, expected)
    assert r.piston_force is r.piston_force              # computed once
    a = simulate_engine(params.with_realization("a"), inp, 0.05)
    assert a.piston_force.shape == (a.time.size, 4) and not a.piston_force.any()
    assert simulate_engine(params.with_realization("mvem"), inp, 0.05).piston_force is None
