"""The whole engine: cylinder pressure, air path, fuel film, friction and load, its inputs,
right-hand side, steady state, crank-angle integrator and scenarios. May import
fpem.definition, fpem.interfaces and fpem.mechanism; never fpem.modelfiles or above.

Its rooms, one job each, lowest first (a room imports only the rooms before it;
``tests/test_layering.py``, docs/architecture.md):

- :mod:`fpem.engine.air`: the mean-value air path, fuel film and its cut-off, friction and
  load, the throttle positioner and the air balance;
- :mod:`fpem.engine.commands`: what drives the engine (throttle, load, misfire, spark);
- :mod:`fpem.engine.cylinder`: the thermodynamics of the charge (cylinder pressure, heat
  release and wall heat, residual gas, the trapped charge and its compiled lookups, knock
  and the spark map calibrated on the model);
- :mod:`fpem.engine.params`: every section of the engine file turned into the arrays the
  model runs on;
- :mod:`fpem.engine.operating`: the mean-value steady states (the march's default start);
- :mod:`fpem.engine.march`: the state, right-hand side and crank-angle integration of a run
  or a batch, its compiled sweeps and its result;
- :mod:`fpem.engine.operating_point`: the operating point ``fpem steady`` prints, with its
  periodic orbit;
- :mod:`fpem.engine.scenarios`: the named runs behind ``fpem simulate --scenario``.
"""

# the engine sections ([combustion], [intake], [fuel], [friction], [load], [starter],
# [cranking]) register their keys with the definition format on import
from fpem.engine.air import airpath  # noqa: F401
from fpem.engine.cylinder import combustion_params  # noqa: F401
from fpem.engine.cranking import cylinder as _cranking, starter as _starter  # noqa: F401
from fpem.engine.march.batch import BatchMember, simulate_batch
from fpem.engine.commands.inputs import (EngineInputs, EngineStallError, LoadProfile,
                                         ManifoldPressureError, MisfirePattern,
                                         ThrottleProfile)
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import REALIZATIONS, EngineParams
from fpem.engine.march.pressure_law import PressureForceLaw, simulate_law
from fpem.engine.march.result import EngineResult
from fpem.engine.march.equations import STATE_NAMES, rhs
from fpem.engine.operating.steady import SteadyState, steady_state, throttle_for_speed

__all__ = [
    "BatchMember", "simulate_batch",
    "REALIZATIONS", "STATE_NAMES", "EngineInputs", "EngineParams", "EngineResult",
    "EngineStallError", "ManifoldPressureError", "MisfirePattern", "PressureForceLaw",
    "SteadyState", "ThrottleProfile", "LoadProfile", "rhs", "simulate_engine", "simulate_law",
    "steady_state", "throttle_for_speed",
]
