"""The compiled kernels (fpem.mechanism.kernels) against the numpy path of closed_form.

Both paths evaluate the same expressions in the same order; they differ only by the
vectorized sine/cosine of the kernels (within 1 ulp of the C library's).  An error of
1 ulp in a term of size T moves a result by about 1e-16 T, so the tolerance is 1e-14 of
the size of the terms a result is made of (never of the result alone, which may cancel
to almost nothing): 100 ulps of headroom.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import fpem
from fpem.mechanism import closed_form as cf
from fpem.mechanism.tables import numpy_path
from fpem.mechanism import kernels

from shipped_paths import ROOT
from test_closed_form import geometries

REL = 1e-14          # of the terms' size: see the module docstring


def states(seed, n, n_cyl, scale=1.0):
    rng = np.random.default_rng(seed)
    theta = np.concatenate([rng.uniform(-50.0, 50.0, n - 9), np.arange(8) * np.pi / 4,
                            [9.5e5]])      # one angle beyond the vectorized reduction
    return (theta, rng.uniform(-600, 600, n), rng.uniform(-300, 300, n),
            rng.uniform(-0.2, 1.0, (n, n_cyl)) * 3e4 * scale)


def close(got, want, size):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape
    err = np.abs(got - want)
    assert np.all(err <= REL * size), float(np.max(err / size))


def both(fn, *args):
    compiled = fn(*args)
    with numpy_path():
        reference = fn(*args)
    return compiled, reference


@settings(max_examples=25, deadline=None)
@given(geometries(), st.integers(0, 2 ** 31))
def test_compiled_equals_numpy_on_random_layouts(engine, seed):
    th, om, tq, fo = states(seed, 300, engine.n_cylinders)
    ca = cf.control_affine(engine, th, om)
    # size of the terms of theta'' = f + g_tau tau + sum g_b F_b
    terms = np.abs(ca.f) + np.abs(ca.g_tau * tq) + np.abs(ca.g_b * fo).sum(-1)
    got, want = both(fpem.crank_acceleration, engine, th, om, tq, fo)
    close(got, want, terms)
    for k in range(0, 300, 37):          # the one-state kernel, floats and a list
        one = fpem.crank_acceleration(engine, float(th[k]), float(om[k]), float(tq[k]),
                                      fo[k].tolist())
        close(one, want[k], terms[k])
        close(fpem.crank_acceleration(engine, float(th[k]), float(om[k]), float(tq[k]),
                                      fo[k]), want[k], terms[k])
    j = cf.effective_inertia(engine, th)
    with numpy_path():
        ca0 = cf.control_affine(engine, th, om)
        j0 = cf.effective_inertia(engine, th)
    close(j, j0, j0)
    close(ca.f, ca0.f, np.abs(ca0.f) + 1e-300 + np.abs(ca0.g_tau) * om ** 2 * j0)
    close(ca.g_tau, ca0.g_tau, ca0.g_tau)
    close(ca.g_b, ca0.g_b, np.abs(ca0.g_b).max() + 0 * ca0.g_b)
    r, r0 = both(fpem.joint_reactions, engine, th, om, tq, fo)
    force = np.abs(fo).max(-1) + np.abs(r0.piston_pin).max((-1, -2)) \
        + np.abs(r0.crank_pin).max((-1, -2))             # largest force of each state
    for name in ("piston_pin", "crank_pin", "main_bearing"):
        close(getattr(r, name), getattr(r0, name),
              force.reshape(force.shape + (1,) * (getattr(r0, name).ndim - 1)))
    for name in ("side_thrust", "rod_tension", "rod_axial_force"):
        close(getattr(r, name), getattr(r0, name), force[:, None])
    close(r.crank_acceleration, r0.crank_acceleration, terms)
    k, k0 = both(fpem.kinematics, engine, th, om, tq)
    length = max(c.rod.length for c in engine.cylinders) + engine.crankshaft.radius
    for name in k.__dataclass_fields__:
        a, b = getattr(k, name), getattr(k0, name)
        size = np.abs(b).max() + length     # positions to the engine size, rates to their max
        close(a, b, size)


def test_broadcast_and_empty_inputs_match(i4):
    th = np.linspace(0, 7, 12).reshape(3, 4)
    got, want = both(fpem.crank_acceleration, i4, th, 100.0, 5.0, np.full(4, 1e3))
    close(got, want, np.abs(want).max())
    got, want = both(fpem.joint_reactions, i4, th[None], 100.0, 0.0, np.zeros(4))
    assert got.piston_pin.shape == want.piston_pin.shape == (1, 3, 4, 4, 2)
    empty = fpem.crank_acceleration(i4, np.zeros(0), 0.0, 0.0, np.zeros((0, 4)))
    assert empty.shape == (0,)
    assert isinstance(fpem.crank_acceleration(i4, 0.3, 117.0, 0.0, [0] * 4), float)


def test_one_state_forms_of_the_forces(i4):
    """Every form of one state's forces gives the numpy path's value (the compiled entry
    points take only n floats, or an aligned, writeable, C-contiguous float64 array: a
    strided view or a read-only array must be copied, not misread); bad input raises
    the numpy path's errors."""
    from fpem.mechanism import tables
    forces = [1e3, -2e3, 4.5e3, 0.0]
    with numpy_path():
        want = fpem.crank_acceleration(i4, 0.3, 117.0, 2.0, forces)
    strided = np.repeat(np.array(forces), 2)[::2]
    readonly = np.array(forces)
    readonly.flags.writeable = False
    for form in (forces, tuple(forces), [1000, -2000, 4500, 0], np.array(forces),
                 [np.float64(f) for f in forces], strided, readonly,
                 np.array(forces, dtype=np.float32), np.array(forces, dtype=np.int64)):
        got = fpem.crank_acceleration(i4, 0.3, 117.0, 2.0, form)
        assert isinstance(got, float)
        close(got, want, abs(want))
    for bad in ([0.0] * 3, np.zeros(5), ["x", 0, 0, 0], "abcd"):
        with numpy_path():
            with pytest.raises(ValueError) as expected:
                fpem.crank_acceleration(i4, 0.3, 117.0, 0.0, bad)
        with pytest.raises(ValueError) as raised:
            fpem.crank_acceleration(i4, 0.3, 117.0, 0.0, bad)
        assert str(raised.value) == str(expected.value)
    # without numba's entry points the dispatcher itself serves
    plain = lambda *args: sum(args[3])
    assert tables._entry_point(plain, (0.0, 1.0, 0.0, (1.0, 2.0), None)) is plain


def test_sincos_within_one_ulp_of_libm():
    x = np.concatenate([np.linspace(-20, 20, 200001), np.random.default_rng(3).uniform(
        -8e5, 8e5, 200000), [0.0, -0.0, np.pi / 4, 1e-300, 2e6, np.inf, np.nan]])
    c, s = np.empty(x.size), np.empty(x.size)
    kernels.sincos(x, c, s)
    with np.errstate(invalid="ignore"):
        for mine, ref in ((s, np.sin(x)), (c, np.cos(x))):
            finite = np.isfinite(ref)
            assert np.all(np.abs(mine - ref)[finite] <= np.spacing(np.abs(ref[finite]))
                          + np.spacing(1.0) / 2)      # 1 ulp (absolute 1/2 ulp of 1 at 0)
            assert np.all(np.isnan(mine[~finite]))


def test_kernels_compile_without_a_writable_cache(tmp_path):
    """No writable cache location: the kernels still compile (in memory) and agree."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "file" / "sub"),
               NUMBA_CACHE_LOCATOR_CLASSES="UserProvidedCacheLocator",
               PYTHONPATH=str(ROOT))
    (tmp_path / "file").write_text("a file, not a folder")
    code = ("import fpem, fpem.mechanism.kernels as k; e = fpem.load_engine("
            f"{str(ROOT / 'models/engines/thesis_lumped.toml')!r}); "
            "print(k.CACHED, fpem.crank_acceleration(e, 0.3, 117.0, 1.0, [100.0]))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    cached, value = out.stdout.split()
    assert cached == "False"
    lumped = fpem.load_engine(ROOT / "models/engines/thesis_lumped.toml")
    with numpy_path():
        want = fpem.crank_acceleration(lumped, 0.3, 117.0, 1.0, [100.0])
    assert abs(float(value) - want) <= 1e-14 * abs(want)


def _rk4_pair(engine, law, omega0, t_end):
    from fpem.mechanism.simulation import simulate_mechanism_rk4
    a = simulate_mechanism_rk4(engine, law, 0.1, omega0, t_end, dt=1e-5, record_every=70)
    b = simulate_mechanism_rk4(engine, law, 0.1, omega0, t_end, dt=1e-5, record_every=70,
                               compiled=False)
    assert a.info["loop"] == "compiled" and b.info["loop"] == "python"
    np.testing.assert_array_equal(a.time, b.time)
    return a, b


def _same_trajectory(a, b):
    """The compiled loop evaluates the Python loop's expressions in its order (the law's
    Hermite sums, the torque's terms, the one-state kernel), so the two agree to rounding:
    1e-13 relative leaves a few hundred roundings of headroom (on x86-64 they are equal
    bit for bit)."""
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-13, atol=0)
    np.testing.assert_allclose(a.omega, b.omega, rtol=1e-13, atol=0)


def test_compiled_rk4_equals_the_python_loop(i4):
    """Same stages, same updates, same law: the compiled RK4 reproduces the Python loop."""
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.params import EngineParams
    from fpem.engine.march.pressure_law import PressureForceLaw
    from fpem.mechanism.forcelaw import ConstantInputs, SyntheticGasForce, TabulatedGasForce
    params = EngineParams.from_engine(i4)
    laws = [ConstantInputs(4, torque=3.0, forces=(10.0, 0.0, -5.0, 2e3)),
            TabulatedGasForce(i4, SyntheticGasForce(i4, torque=-20.0), step_deg=0.5),
            PressureForceLaw(params, EngineInputs(throttle=20.0, load_torque=15.0), 0.6e5)]
    for law in laws:
        a, b = _rk4_pair(i4, law, 150.0, 0.02)
        _same_trajectory(a, b)
        assert np.ptp(a.omega) > 0.1 or isinstance(law, ConstantInputs)


def test_compiled_rk4_takes_the_speed_table_load(i4):
    """The shipped load is a table over speed (15, 15, 18, 21, 25 N m at 0, 75, 150, 300,
    650 rad/s): the compiled loop interpolates it as the one-state law does.  From 140
    rad/s the run crosses the node at 150 into the next slope, so a kernel that ignored the
    slope (or took the wrong interval) would be off by the load's change over the run,
    about 0.3 N m: far beyond rounding, which the last lines show."""
    import dataclasses
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.params import EngineParams
    from fpem.engine.march.pressure_law import PressureForceLaw
    from fpem.mechanism.simulation import _rk4_compiled
    params = EngineParams.from_engine(i4)
    law = PressureForceLaw(params, EngineInputs(throttle=20.0), 0.6e5)
    table = law.cycle_table()
    assert table is not None and table.load_speeds is not None
    a, b = _rk4_pair(i4, law, 140.0, 0.05)
    assert a.omega.min() < 150.0 < a.omega.max()
    _same_trajectory(a, b)
    # the load held at its start value instead of its table: a different trajectory
    held = dataclasses.replace(table, load_speeds=None, load_torques=None,
                               load=float(np.interp(140.0, table.load_speeds,
                                                    table.load_torques)))
    c = _rk4_compiled(i4, held, 0.1, 140.0, a.info["steps"], 1e-5, 70)
    assert np.max(np.abs(c.omega - b.omega)) > 1e-6 * np.max(np.abs(b.omega))


def test_compiled_rk4_takes_a_misfire_pattern(i4):
    """A persistent misfire and intermittent ones: the table carries the motored forces
    and the pattern, cycle by cycle, and the compiled loop equals the Python loop."""
    from fpem.engine.commands.inputs import EngineInputs, MisfirePattern
    from fpem.engine.params import EngineParams
    from fpem.engine.march.pressure_law import PressureForceLaw
    params = EngineParams.from_engine(i4)
    healthy = _rk4_pair(i4, PressureForceLaw(params, EngineInputs(throttle=20.0), 0.6e5),
                        150.0, 0.1)[0]
    for pattern in (MisfirePattern.persistent_in(2), MisfirePattern(events=((1, 0), (3, 1)))):
        law = PressureForceLaw(params, EngineInputs(throttle=20.0, misfire=pattern), 0.6e5)
        assert law.cycle_table().motored_table is not None
        a, b = _rk4_pair(i4, law, 150.0, 0.1)
        _same_trajectory(a, b)
        # the misfires matter over the run (0.1 s: 15 rad, both patterns' cycles burn in it)
        assert np.max(np.abs(a.omega - healthy.omega)) > 0.1


def test_cycle_table_checks_its_parts():
    from fpem.mechanism.forcelaw import CycleTable
    table = np.zeros((8, 4, 2))
    for kwargs in (dict(load_speeds=[0.0, 1.0]),
                   dict(load_speeds=[0.0, 0.0], load_torques=[1.0, 2.0]),
                   dict(load_speeds=[0.0, 1.0], load_torques=[1.0, 2.0], load=3.0),
                   dict(motored_table=np.zeros((8, 4, 3)), firing_angles=[0.0, 1.0]),
                   dict(motored_table=table, firing_angles=[0.0]),
                   dict(never_fires=(1,))):
        with pytest.raises(ValueError, match="CycleTable"):
            CycleTable(table, [0.0], **kwargs)
    with pytest.raises(ValueError, match="shape"):
        CycleTable(np.zeros((8, 3, 2)), [0.0])
    law = CycleTable(table, [2.0, 1.0], torque_scale=0.5, sign_speed=1.0,
                     load_speeds=[0.0, 10.0], load_torques=[1.0, 3.0])
    w = np.array([-1.0, 5.0, 20.0])
    np.testing.assert_allclose(law.torque(w), -np.tanh(w) * 0.5 * (2 * np.abs(w) + 1)
                               - np.array([1.0, 2.0, 3.0]), rtol=1e-15)


def test_law_without_table_runs_in_python(i4):
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.params import EngineParams
    from fpem.engine.march.pressure_law import PressureForceLaw
    from fpem.mechanism.simulation import simulate_mechanism_rk4
    law = PressureForceLaw(EngineParams.from_engine(i4),
                           EngineInputs(throttle=20.0, load_torque=lambda t, w: 0.1 * w),
                           0.6e5)
    assert law.cycle_table() is None          # a callable load
    r = simulate_mechanism_rk4(i4, law, 0.0, 150.0, 0.002, dt=1e-5)
    assert r.info["loop"] == "python"


def test_an_inertia_variant_shares_the_tables_exactly(i4):
    """An engine that differs from a recent one only in ``crankshaft.inertia`` takes its
    compiled tables with the inertia's column set: the same numbers as building them; any
    other change of the mechanism builds its own."""
    from fpem.mechanism import tables
    tables.compiled_tables(i4)
    for changes in ({"crankshaft": {"inertia": 0.123}}, {"rod": {"mass": 0.61}},
                    {"crankshaft": {"inertia": 0.123, "com_radius": 0.01}}):
        variant = i4.with_changes(**changes)
        shared = tables.compiled_tables(variant)
        built = tables._build_compiled_tables(variant)
        assert shared.keys() == built.keys()
        for name, value in built.items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(shared[name], value, err_msg=name)
            else:
                assert shared[name] == value, name
        shared_table = tables.mechanism_key(variant) == tables.mechanism_key(i4)
        assert shared_table == (changes == {"crankshaft": {"inertia": 0.123}})
    # the variant's own table is a copy: the first engine's stays as it was
    assert tables.compiled_tables(i4)["table"][0, tables._INERTIA_COLUMN] == \
        i4.crankshaft.inertia
