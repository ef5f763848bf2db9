"""Derived trajectory tolerances (fpem.validation.trajectory_tolerance): each term bounds
what it names, checked against runs the derivation does not use (MuJoCo at a quarter of the
step; the doubled time constant at half the step), and the premise of the soft model term
(looser loops, smaller step error) holds."""

from __future__ import annotations

import numpy as np
import pytest

import fpem
from fpem.mechanism.forcelaw import ConstantInputs
from fpem.mechanism.simulation import simulate_mechanism
from fpem.validation import state
from fpem.validation.references import REFERENCES
from fpem.validation.sampling import OMEGA_3000_RPM
from fpem.validation.trajectory_tolerance import Terms, derive_tolerance
from shipped_paths import ENGINES_DIR

T = 0.03                      # s at 3000 rpm: 3000 steps of 1e-5 s
SOFT = next(s for s in REFERENCES if s.soft_loops)


def _zero_input_run(spec):
    """thesis_i4 with no input: the engine, the quick sizes, a run state holding only the
    reference ``spec``, the law, the reference and its run at the quick step."""
    engine = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    sizes = state.Sizes.quick()
    run = state.RunState(engine, "", sizes, (spec,), state.Progress("t", lambda line: None))
    run.build_references()
    law = ConstantInputs(engine.n_cylinders)
    ref = run.ref(spec)
    base = ref.simulate(law, 0.0, OMEGA_3000_RPM, T, dt=sizes.dt,
                        record_every=sizes.record_every)
    return engine, sizes, run, law, ref, base


@pytest.fixture(scope="module")
def setting():
    """thesis_i4 with no input: the run state, the law, MuJoCo's run at dt and the tight
    FPEM with its loose twin on the same times."""
    engine, sizes, run, law, ref, base = _zero_input_run(SOFT)
    kw = dict(t_eval=base.time)
    t_end = float(base.time[-1])
    fp = simulate_mechanism(engine, law, 0.0, OMEGA_3000_RPM, t_end, rtol=3e-14, atol=3e-14,
                            **kw)
    loose = simulate_mechanism(engine, law, 0.0, OMEGA_3000_RPM, t_end, rtol=3e-13,
                               atol=3e-13, **kw)
    derived = derive_tolerance(run, "test", SOFT, law, OMEGA_3000_RPM, base, fp,
                               fpem_loose=loose)
    return dict(run=run, law=law, ref=ref, base=base, fp=fp, derived=derived,
                tau=float(base.info["constraint_timeconst_s"]))


def _sim(setting, dt, tau):
    s = setting["run"].sizes
    return setting["ref"].simulate(setting["law"], 0.0, OMEGA_3000_RPM, T, dt=dt,
                                   record_every=int(round(s.record_every * s.dt / dt)),
                                   timeconst=tau)


def _diff(a, b, k):
    return float(np.max(np.abs(getattr(a, k) - getattr(b, k))))


def test_the_runs_of_the_derivation_are_cached(setting):
    d, run = setting["derived"], setting["run"]
    assert set(d.terms) == {"theta", "omega"}
    assert d.timeconst == setting["tau"] == pytest.approx(2 * run.sizes.dt)
    half, wide = run.cache[("test", SOFT.name, "half")], run.cache[("test", SOFT.name, "wide")]
    assert half.info["dt"] == run.sizes.dt / 2 and half.info["eq_solref"][0][0] == d.timeconst
    assert wide.info["dt"] == run.sizes.dt and wide.info["eq_solref"][0][0] == 2 * d.timeconst
    for k in ("theta", "omega"):
        t = d.terms[k]
        assert t.e_step == _diff(setting["base"], half, k) > 0
        assert t.e_wide == _diff(setting["base"], wide, k) > 0
        assert t.e_fpem > 0
        assert t.tolerance == pytest.approx(t.e_fpem + 6 * t.e_step + t.e_wide, rel=1e-12)
        # a correct FPEM passes
        assert _diff(setting["base"], setting["fp"], k) <= t.tolerance


def test_step_term_bounds_the_step_error(setting):
    """The run at dt against the run at dt/4 (the same time constant): its step error is
    within the 2 e_step the tolerance allows."""
    quarter = _sim(setting, setting["run"].sizes.dt / 4, setting["tau"])
    for k in ("theta", "omega"):
        assert _diff(setting["base"], quarter, k) <= 2 * setting["derived"].terms[k].e_step


def test_looser_loops_step_better(setting):
    """The premise of e_model = e_wide + 4 e_step: the step error at 2 tau is no larger
    than at tau (the loops' fast mode is resolved better)."""
    dt, tau = setting["run"].sizes.dt, setting["tau"]
    wide, wide_half = _sim(setting, dt, 2 * tau), _sim(setting, dt / 2, 2 * tau)
    for k in ("theta", "omega"):
        assert _diff(wide, wide_half, k) <= setting["derived"].terms[k].e_step


def test_model_term_bounds_the_soft_model(setting):
    """MuJoCo at dt/4 (step error negligible) against the tight FPEM is the soft model's
    own departure: within e_model."""
    quarter = _sim(setting, setting["run"].sizes.dt / 4, setting["tau"])
    for k in ("theta", "omega"):
        t = setting["derived"].terms[k]
        assert _diff(quarter, setting["fp"], k) <= t.e_model


def test_hard_constraints_get_the_floor():
    t = Terms(1e-11, 2e-10, None, 3e-12)
    assert t.e_model == 3e-12 and t.tolerance == pytest.approx(1e-11 + 4e-10 + 3e-12)
    assert "hard-constraint floor" in t.text("rad")


def test_fluctuation_amplitude_moves_no_more_than_the_speed():
    """|A_ref - A_fpem| <= ptp(omega_ref - omega_fpem): both detrended by the FPEM's line in
    the FPEM's window; thesis_i4's free spin fluctuates by about 5.26 rad/s."""
    from fpem.mechanism.closed_form import kinetic_energy
    from fpem.mechanism.phasing import FOUR_PI
    from fpem.validation.sampling import FREE_SPIN_OMEGA
    from fpem.validation.trajectories import fluctuation_amplitudes
    engine = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    law = ConstantInputs(engine.n_cylinders,
                         torque=0.01 * float(kinetic_energy(engine, 0.0, FREE_SPIN_OMEGA)) / FOUR_PI)
    times = np.arange(1343) * 1e-4          # the validation run's record times
    fp = simulate_mechanism(engine, law, 0.0, FREE_SPIN_OMEGA, times[-1], t_eval=times,
                            rtol=1e-12, atol=1e-12)
    a0, a_same = fluctuation_amplitudes(fp, fp.omega)
    assert a0 == a_same == pytest.approx(5.258, abs=1e-3)
    rng = np.random.default_rng(1)
    for scale in (1e-6, 1e-3, 1e-1):
        e = scale * rng.standard_normal(fp.omega.size)
        a = fluctuation_amplitudes(fp, fp.omega + e)[1]
        assert abs(a - a0) <= np.ptp(e) and abs(a - a0) > 0
        assert fluctuation_amplitudes(fp, fp.omega + 3.0)[1] == pytest.approx(a0, abs=1e-12)


def test_hard_constraints_double_the_step():
    """Pinocchio (Baumgarte gains fixed, no time constant tied to the step): e_step from the
    run at 2 h, factor 1; the run at h errs by no more than that against a run at h / 4
    the derivation does not use."""
    hard = next(s for s in REFERENCES if s.name == "pinocchio-urdf")
    engine, sizes, run, law, ref, base = _zero_input_run(hard)
    fp = simulate_mechanism(engine, law, 0.0, OMEGA_3000_RPM, float(base.time[-1]),
                            rtol=3e-14, atol=3e-14, t_eval=base.time)
    d = derive_tolerance(run, "test", hard, law, OMEGA_3000_RPM, base, fp)
    double = run.cache[("test", hard.name, "double")]
    assert double.info["dt"] == 2 * sizes.dt and ("test", hard.name, "half") not in run.cache
    quarter = ref.simulate(law, 0.0, OMEGA_3000_RPM, T, dt=sizes.dt / 4,
                           record_every=4 * sizes.record_every)
    for k in ("theta", "omega"):
        t = d.terms[k]
        assert t.step_factor == 1.0 and t.e_wide is None
        assert t.e_step == _diff(base, double, k) > 0
        assert t.tolerance == pytest.approx(t.e_step + t.floor, rel=1e-12)
        assert _diff(base, quarter, k) <= t.e_step
        assert _diff(base, fp, k) <= t.tolerance
