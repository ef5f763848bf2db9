"""The whole engine: cylinder pressure, air path, fuel film, friction and load, its inputs,
right-hand side, steady state, crank-angle integrator and scenarios. May import
fpem.definition, fpem.interfaces and fpem.mechanism; never fpem.modelfiles or above."""

# the engine sections ([combustion], [intake], [fuel], [friction], [load]) register their
# keys with the definition format on import
from fpem.engine import airpath, combustion_params  # noqa: F401
from fpem.engine.batch import BatchMember, simulate_batch
from fpem.engine.inputs import (EngineInputs, EngineStallError, LoadProfile, MisfirePattern,
                               ThrottleProfile)
from fpem.engine.integrator import simulate_engine
from fpem.engine.params import REALIZATIONS, EngineParams
from fpem.engine.pressure_law import PressureForceLaw, simulate_law
from fpem.engine.result import EngineResult
from fpem.engine.equations import STATE_NAMES, rhs
from fpem.engine.steady import SteadyState, steady_state, throttle_for_speed

__all__ = [
    "BatchMember", "simulate_batch",
    "REALIZATIONS", "STATE_NAMES", "EngineInputs", "EngineParams", "EngineResult",
    "EngineStallError", "MisfirePattern", "PressureForceLaw", "SteadyState",
    "ThrottleProfile", "LoadProfile", "rhs", "simulate_engine", "simulate_law", "steady_state",
    "throttle_for_speed",
]
