"""Whole-engine cross-validation: the pressure-force law driving the references."""

import pytest

import fpem
from fpem.engine.params import EngineParams
from fpem.validation import whole_engine
from shipped_paths import ENGINES_DIR

SHORT = dict(cycles=2, speeds=(("150", 150.0),), misfire=(1, 0), progress=False)


@pytest.fixture(scope="module")
def params():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))


class _Counting:
    """A reference that counts its simulations."""

    def __init__(self, ref):
        self.ref, self.name, self.calls, self.args = ref, ref.name, 0, []

    def simulate(self, *args, **kw):
        self.calls += 1
        self.args.append((args, kw))
        return self.ref.simulate(*args, **kw)


def test_engine_cross_validation_short(params):
    """Two cycles at 150 rad/s against Pinocchio, healthy and with a misfire in cycle 0;
    the tolerance is the sum of its named terms."""
    from reference_sims import PinocchioEngine
    eng = params.engine
    with pytest.raises(ValueError, match="cycles"):
        whole_engine.engine_cross_validation(eng, [], cycles=3, misfire=(1, 3))
    res = whole_engine.engine_cross_validation(eng, [PinocchioEngine(eng)], **SHORT)
    assert [r.name for r in res] == ["engine-150-healthy", "engine-150-misfire",
                                     "engine-air-balance", "engine-manifold-balance",
                                     "engine-run-forces"]
    forces = res.pop()
    x = forces.extra
    assert forces.passed and forces.reference == "pinocchio-urdf"
    assert forces.tolerance == pytest.approx(2 * x["e_fpem"] + 2 * x["e_step"] + x["e_law"]
                                             + x["floor"], rel=1e-12)
    manifold = res.pop()
    assert manifold.passed and manifold.unit == "Pa"
    # the throttle step swings the manifold by kilopascals; the balance holds it to a Pa
    assert manifold.scale > 5e3 and manifold.tolerance < 5.0
    air = res.pop()
    assert air.passed and air.unit == "kg" and air.max_rel_error < 1e-6
    assert air.extra["cycles"] >= 20
    for r in res:
        assert r.passed and r.unit == "rad/s" and r.reference == "pinocchio-urdf"
        assert r.max_abs_error < 1e-4 and "step error" in r.tolerance_reason
        x = r.extra
        assert r.tolerance == pytest.approx(x["e_fpem"] + 2 * x["e_step"] + x["e_model"],
                                            rel=1e-12)
        assert x["e_model"] == pytest.approx(whole_engine.HARD_CONSTRAINT_FLOOR
                                             * x["mean_speed"])
    assert res[1].extra["speed_range"] > res[0].extra["speed_range"]


def test_mujoco_step_halving_holds_the_constraint_model(params):
    """MuJoCo's step error is measured with the loops' time constant held at 2 dt in both
    runs (halving dt alone would also halve it); its soft-loop bias by doubling the time
    constant at the same dt.  Both MuJoCo paths integrate the soft loops, so both get the
    same terms; the cache makes a second call simulate nothing."""
    from reference_sims import MujocoEngine
    eng = params.engine
    cache = {}
    refs = [_Counting(MujocoEngine(eng, "exact")), _Counting(MujocoEngine(eng, "soft"))]
    res = whole_engine.engine_cross_validation(eng, refs, cache=cache, **SHORT)
    exact, soft = res[0], res[1]
    assert (exact.reference, soft.reference) == ("mujoco-exact", "mujoco-soft")
    assert exact.max_abs_error == soft.max_abs_error          # the same simulation
    assert exact.extra["e_model"] == soft.extra["e_model"] > 0
    dt = soft.extra["dt"]
    runs = cache[("mujoco-soft", "engine-150-healthy", soft.extra["steps"], dt)]
    assert runs["full"].info["constraint_timeconst_s"] == pytest.approx(2 * dt)
    assert runs["half"].info["constraint_timeconst_s"] == pytest.approx(2 * dt)
    assert runs["half"].info["dt"] == pytest.approx(dt / 2)
    assert runs["wide"].info["constraint_timeconst_s"] == pytest.approx(4 * dt)
    assert soft.passed and soft.tolerance == pytest.approx(
        soft.extra["e_fpem"] + 2 * soft.extra["e_step"] + soft.extra["e_model"], rel=1e-12)
    # the soft model term carries both runs' step errors: e_wide + 4 e_step
    assert soft.extra["e_model"] == pytest.approx(
        soft.extra["e_wide"] + 4 * soft.extra["e_step"], rel=1e-12)
    # its premise: with the time constant doubled (4 dt) the step error is no larger than
    # at 2 dt (the loops' fast mode is resolved better); a run the derivation does not use
    wide = runs["wide"]
    args, kw = next((a, k) for a, k in refs[1].args if k.get("timeconst") == 4 * dt)
    wide_half = refs[1].ref.simulate(*args, **{**kw, "dt": dt / 2})
    n = min(wide.omega.size, wide_half.omega[::2].size)
    step_wide = float(abs(wide_half.omega[::2][:n] - wide.omega[:n]).max())
    print(f"step error at 4 dt {step_wide:.3e}, at 2 dt e_step {soft.extra['e_step']:.3e}")
    assert 0 < step_wide <= soft.extra["e_step"]
    calls = [r.calls for r in refs]
    assert calls == [6, 6]                     # 2 cases x (full, half, wide)
    again = whole_engine.engine_cross_validation(eng, refs, cache=cache, **SHORT)
    assert [r.calls for r in refs] == calls
    assert [r.max_abs_error for r in again] == [r.max_abs_error for r in res]


def test_a_wrong_piston_mass_fails_against_both_families(params):
    """The FPEM given piston masses x 1.001 while the references keep the true engine:
    the whole-engine check fails against Pinocchio and against MuJoCo's soft loops."""
    from reference_sims import MujocoEngine, PinocchioEngine
    eng = params.engine
    wrong = eng.with_changes(piston={"mass": eng.cylinders[0].piston.mass * 1.001})
    res = whole_engine.engine_cross_validation(
        eng, [PinocchioEngine(eng), MujocoEngine(eng, "soft")], fpem_engine=wrong,
        cycles=2, speeds=(("150", 150.0),), misfire=(1, 0), progress=False)
    assert {r.reference for r in res if not r.passed} == {"pinocchio-urdf", "mujoco-soft"}
    assert all(r.max_abs_error > r.tolerance for r in res if r.name.endswith("healthy"))


def test_manifold_balance_catches_a_wrong_manifold(params):
    """The FPEM's manifold 1 % larger than the definition's (as the sensitivity self-test
    gives it) moves its pressure through the throttle step by some 100 Pa, hundreds of
    tolerances; ten times larger (the bug of issue 25) fails by far more."""
    from fpem.definition import engine_from_dict
    eng = params.engine
    for factor, at_least in ((1.01, 100.0), (10.0, 1e4)):
        data = eng.to_dict()
        data["intake"]["manifold_volume"] *= factor
        run = whole_engine._air_path_run(engine_from_dict(data))
        c = whole_engine.engine_manifold_balance(eng, run, progress=False)
        assert not c.passed
        assert c.max_abs_error > at_least * c.tolerance / 100.0 and c.max_abs_error > 10.0


@pytest.mark.slow
def test_run_forces_catch_a_wrong_crank_inertia(params):
    """The FPEM's crank inertia x 1.001 (the reference keeps the true one): driven by the
    run's own forces the reference's speed parts from the run's by 0.031 rad/s, 8.3 times
    the tolerance (measured; 0.057 rad/s and 26 times before the first-law wall loss and
    its spark map: the error follows the run's speed excursion, smaller now)."""
    from fpem.definition import engine_from_dict
    from reference_sims import PinocchioEngine
    eng = params.engine
    data = eng.to_dict()
    data["crankshaft"]["inertia"] *= 1.001
    wrong = engine_from_dict(data)
    run = whole_engine._air_path_run(wrong)
    c, = whole_engine.engine_run_forces(wrong, run, [PinocchioEngine(eng)], progress=False)
    assert not c.passed and c.max_abs_error > 4 * c.tolerance
