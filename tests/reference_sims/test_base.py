"""What every reference shares (reference_sims/base.py): the run arguments of ``simulate``."""

import numpy as np
import pytest

import fpem
from fpem.mechanism.forcelaw import ConstantInputs
from reference_sims import MujocoEngine, PinocchioEngine
from reference_sims.base import ReferenceError

from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module", params=["pinocchio", "mujoco"])
def ref(request):
    engine = fpem.load_engine(ENGINES_DIR / "thesis_lumped.toml")
    return PinocchioEngine(engine) if request.param == "pinocchio" else MujocoEngine(engine)


def test_a_whole_number_of_steps_runs(ref):
    # 3e-5 / 1e-5 = 2.9999999999999996 in floating point: round-off, not a fraction
    traj = ref.simulate(ConstantInputs(1), 0.0, 100.0, 3e-5, dt=1e-5)
    assert traj.time.size == 4 and traj.time[-1] == pytest.approx(3e-5, rel=1e-12)
    traj = ref.simulate(ConstantInputs(1), 0.0, 100.0, 5e-5, dt=1e-5, record_every=2.0)
    np.testing.assert_allclose(traj.time, [0.0, 2e-5, 4e-5, 5e-5], rtol=1e-12)


@pytest.mark.parametrize("t_end,dt,record_every,message", [
    (2.6e-5, 1e-5, 1, r"t_end = 2.6e-05 s is not a whole number of steps dt = 1e-05 s "
                      r"\(2.6 steps\); give t_end = 3e-05 s"),
    (0.4e-5, 1e-5, 1, r"t_end = 4e-06 s is not a whole number of steps .*give t_end = 1e-05 s"),
    (np.nan, 1e-5, 1, "t_end and dt must be positive and finite"),
    (1e-4, -1e-5, 1, "t_end and dt must be positive and finite"),
    (1e-4, np.inf, 1, "t_end and dt must be positive and finite"),
    (1e-4, 1e-5, 0, "record_every must be a whole number >= 1, got 0"),
    (1e-4, 1e-5, 1.5, "record_every must be a whole number >= 1, got 1.5"),
])
def test_bad_run_arguments_are_refused_alike(ref, t_end, dt, record_every, message):
    with pytest.raises(ValueError, match=f"{ref.name}: {message}"):
        ref.simulate(ConstantInputs(1), 0.0, 100.0, t_end, dt=dt, record_every=record_every)


@pytest.mark.parametrize("theta0,omega0", [(np.nan, 100.0), (0.0, np.inf)])
def test_a_non_finite_start_is_a_reference_error(ref, theta0, omega0):
    with pytest.raises(ReferenceError, match="non-finite"):
        ref.simulate(ConstantInputs(1), theta0, omega0, 1e-4)
