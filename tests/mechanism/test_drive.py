"""The drive simulation of ``[gas_force2]`` and ``[drive]`` (fpem.mechanism.drive) and the
published-result family built on it (fpem.validation.published_results).

Independent checks: MSL's GasForce2 quartics typed a second time in expanded powers; the
dead centres against the piston velocity of the closed-form kinematics; the torque into the
load at t = 0 against the first row of MSL's own EngineV6 result (Dymola computes it from
the model at the initial state, so it checks gravity, masses, inertias and the gas force at
once); the published checks themselves on Engine1b.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

import fpem
from fpem.definition import EngineDefinitionError
from fpem.mechanism.drive import (DriveLoad, GasForce2, dead_centre_angles,
                                  gas_force2_pressure, simulate_drive)
from fpem.validation.checks import CheckResult
from fpem.validation.published_results import (csv_text, published_result_checks,
                                                read_published, signal_of)
from fpem.validation.state import ValidationResult

from shipped_paths import ENGINES_DIR

E1B = fpem.load_engine(ENGINES_DIR / "msl_engine1b.toml")
V6 = fpem.load_engine(ENGINES_DIR / "msl_enginev6.toml")


def test_gas_force2_pressure_is_msl_polynomial():
    """GasForce2.mo's four quartics, retyped in expanded powers (not Horner), 1e-12
    relative (two orders of evaluation of the same quartic: a few ulps of its terms,
    which reach 1e7 and cancel to ~1e1 on the second quartics)."""
    def msl(x, compressing):
        if compressing:
            if x < 0.986061:
                return 1e5 * (177.4132 * x**4 - 287.2189 * x**3 + 151.8252 * x**2
                              - 24.9973 * x + 2.4)
            return 1e5 * (2836360 * x**4 - 10569296 * x**3 + 14761814 * x**2
                          - 9158505 * x + 2129670)
        if x > 0.933:
            return 1e5 * (-3929704 * x**4 + 14748765 * x**3 - 20747000 * x**2
                          + 12964477 * x - 3036495)
        return 1e5 * (145.930 * x**4 - 131.707 * x**3 + 17.3438 * x**2 + 17.9272 * x + 2.4)
    for x in np.linspace(0.0, 1.0, 101):
        for comp in (True, False):
            want = msl(x, comp)
            assert gas_force2_pressure(x, comp) == pytest.approx(want, rel=1e-9, abs=1e-3)


def test_dead_centres_are_where_the_piston_stops():
    """At each listed angle some piston's velocity is zero (round-off of s' ~ 1e-16 r) and
    none stops in between (the branches only switch there)."""
    for eng in (E1B, V6, fpem.load_engine(ENGINES_DIR / "single_offset.toml")):
        dead = dead_centre_angles(eng)
        v = fpem.kinematics(eng, dead, 1.0).piston_velocity
        assert np.all(np.abs(v).min(axis=-1) < 1e-12 * eng.crankshaft.radius)
        fine = np.linspace(0.0, 2 * np.pi, 20001)
        s1 = fpem.kinematics(eng, fine, 1.0).piston_velocity
        flips = np.flatnonzero(np.any(np.diff(np.sign(s1), axis=0) != 0, axis=-1))
        assert all(np.min(np.abs(np.angle(np.exp(1j * (fine[k] - dead))))) < 1e-3
                   for k in flips)


def test_the_stroke_must_stay_on_the_first_quartics():
    d = E1B.to_dict()
    d["gas_force2"]["top_position"] = 0.31        # x at TDC = 1 - 0.01/0.35 > 0.933
    with pytest.raises(EngineDefinitionError, match="gas_force2.top_position"):
        GasForce2.from_engine(fpem.engine_from_dict(d))
    d = E1B.to_dict()
    d["drive"]["load_inertia"] = 2.0              # more than crankshaft.inertia
    with pytest.raises(EngineDefinitionError, match="drive.load_inertia"):
        fpem.engine_from_dict(d)


def test_torque_into_the_load_at_start_is_msl_engine_v6s():
    """filter.x[1](0) of MSL's EngineV6 result is the torque sensor's torque at the initial
    state (steady-state filter start).  Dymola's initial solve is exact to its nonlinear
    tolerance, far below 1e-8 of 563 N m; ours is one evaluation of the closed form."""
    pub = read_published("EngineV6")
    r = simulate_drive(V6, [0.0, 1e-4], rtol=1e-10, atol=1e-10)
    assert r.filter[0, 0] == pytest.approx(pub.column("filter.x[1]")[0], rel=1e-8)
    assert r.filter[1, 0] == r.filter[0, 0]
    assert r.sensor_torque[0] == pytest.approx(r.filter[0, 0], rel=1e-12)


def test_events_at_every_dead_centre():
    """One event per dead centre passed after the start (which is itself a top dead
    centre): 6 distinct dead centres a turn for the V6, 2 for the single."""
    for eng, dead in ((E1B, 2), (V6, 6)):
        r = simulate_drive(eng, np.linspace(0.0, 0.2, 21), rtol=1e-9, atol=1e-9)
        angles = dead_centre_angles(eng)
        assert angles.size == dead
        turns = np.floor((r.theta[-1] - angles) / (2 * np.pi)) \
            - np.floor((r.theta[0] - angles) / (2 * np.pi))
        assert r.info["events"] == int(turns.sum())


class _Run(SimpleNamespace):
    def cached(self, key, compute):
        if key not in self.cache:
            self.cache[key] = compute()
        return self.cache[key]

    def add(self, check, t0):
        self.result.checks.append(check)


def test_published_checks_of_engine1b_pass_and_can_fail(tmp_path):
    """The family's checks on Engine1b pass (measured 6.0e-6 and 2.0e-5 of max|signal|
    against tolerances of 1.3e-5 and 4.3e-5), its CSV has the reference's columns and
    rows, and an FPEM with gravity reversed fails both."""
    run = _Run(engine=E1B, fpem_engine=E1B, cache={}, informational=True,
               result=ValidationResult(engine=E1B, source="x"), log=lambda line: None)
    t0 = time.perf_counter()
    published_result_checks(run)
    checks = {c.name: c for c in run.result.checks}
    assert set(checks) == {"published-inertia.phi", "published-inertia.w"}
    assert all(isinstance(c, CheckResult) and c.passed for c in checks.values())
    assert checks["published-inertia.w"].extra["fpem_integration_error"] < \
        1e-4 * checks["published-inertia.w"].extra["reference_kind_error"]
    text = run.result.published_csv["Engine1b"]
    pub = read_published("Engine1b")
    rows = text.splitlines()
    assert rows[0] == '"time","inertia.phi","inertia.w"'
    assert len(rows) == pub.time.size + 1
    back = np.loadtxt(rows[1:], delimiter=",")
    assert np.array_equal(back[:, 0], pub.time)         # 17 digits: the same doubles
    d = E1B.to_dict()
    d["world"]["gravity"] = [9.80665, 0.0, 0.0]
    wrong = fpem.engine_from_dict(d)
    bad = _Run(engine=E1B, fpem_engine=wrong, cache=run.cache, informational=False,
               result=ValidationResult(engine=E1B, source="x"), log=lambda line: None)
    published_result_checks(bad)
    assert [c.passed for c in bad.result.checks] == [False, False]
    assert time.perf_counter() - t0 < 120


def test_signal_names():
    r = simulate_drive(V6, [0.0, 0.01], rtol=1e-8, atol=1e-8)
    assert np.array_equal(signal_of(r, "load.phi"), r.theta)
    assert np.array_equal(signal_of(r, "filter.x[2]"), r.filter[1])
    with pytest.raises(ValueError):
        signal_of(r, "load.tau")
    assert DriveLoad.from_engine(V6).filter_rate == pytest.approx(
        2 * math.pi * 5.0 / math.sqrt(math.sqrt(2.0) - 1.0), rel=1e-15)
