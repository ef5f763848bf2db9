"""Deceleration (overrun) fuel cut-off of the engine controller (``[fuel]``
``cutoff_speed``, ``resume_speed``, ``cutoff_throttle_deg``).

Not in the thesis.  A production engine controller stops injecting on overrun: when the
throttle is closed (the idle contact of the throttle switch, or the pedal sensor below a
threshold) and the engine speed is above a cut-off speed; it injects again when the throttle
opens or the speed falls below a lower resume speed (the hysteresis keeps it from toggling).
Sources are in the engine files' ``[assumptions]``.

The decision is taken once per cylinder cycle, at its inlet-valve closing (the event at which
the conserved charge latches the cycle's trapped air, spark and heat-release efficiency,
:mod:`fpem.engine.march.cycle_forcing`), from the *input* throttle angle (the driver's pedal: the
throttle positioner holds the plate, not the pedal) and the crank speed at that instant, and
with the controller's state left by the event before::

    cut_k = closed_k and (omega_k > cutoff_speed or (cut_{k-1} and omega_k >= resume_speed))

with ``closed_k = alpha_input(t_k) <= cutoff_throttle_deg``.  A cut cycle traps its air but
no fuel: it does not burn (``Y = 0`` and the misfire's pressure shape, the motored cycle of
:mod:`fpem.engine.cylinder.charge`), and the injector is off from that event to the next one (the fuel
film only evaporates).  The decisions are in ``EngineResult.cycles["fuel_cut"]``.

Realization b with the conserved charge honours it (the numpy sweeps and the compiled
sweeps of :mod:`fpem.engine.march.kernels.sweep_kernel` alike); the quasi-steady charge,
realization a and
the MVEM have no cycle events and do not (docs/plausibility.md).  Without the three keys
there is no cut-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fpem.definition import EngineDefinitionError, Key

__all__ = ["FuelCutoff", "CUTOFF_KEYS", "validate_cutoff", "decide"]

#: the ``[fuel]`` keys of the cut-off (all three or none)
CUTOFF_KEYS: dict[str, Key] = {
    "cutoff_speed": Key("float", positive=True,
                        doc="rad/s, overrun fuel cut-off: injection stops when the throttle "
                            "is closed and the speed is above this (no cut-off without it)"),
    "resume_speed": Key("float", positive=True,
                        doc="rad/s, injection resumes below this speed (< cutoff_speed), or "
                            "when the throttle opens"),
    "cutoff_throttle_deg": Key("float", nonnegative=True,
                               doc="deg, the input throttle counts as closed at or below this "
                                   "angle (the idle contact)"),
}


def validate_cutoff(source, v) -> None:
    """Check the cut-off keys of a ``[fuel]`` section's values ``v`` (EngineDefinitionError
    naming ``fuel.<key>`` and the file)."""
    given = [k for k in CUTOFF_KEYS if v.get(k) is not None]
    if not given:
        return
    missing = [k for k in CUTOFF_KEYS if v.get(k) is None]
    if missing:
        raise EngineDefinitionError(source, f"fuel.{missing[0]}",
                                    "an overrun fuel cut-off needs cutoff_speed, resume_speed "
                                    f"and cutoff_throttle_deg; {', '.join(given)} given")
    if not v["resume_speed"] < v["cutoff_speed"]:
        raise EngineDefinitionError(source, "fuel.resume_speed",
                                    f"{v['resume_speed']:g} rad/s must lie below cutoff_speed "
                                    f"= {v['cutoff_speed']:g} rad/s (the hysteresis)")


@dataclass(frozen=True)
class FuelCutoff:
    """The cut-off settings (:data:`CUTOFF_KEYS`); ``enabled`` False without them."""

    cutoff_speed: float = math.inf
    resume_speed: float = math.inf
    cutoff_throttle_deg: float = -math.inf

    @property
    def enabled(self) -> bool:
        return math.isfinite(self.cutoff_speed)

    @classmethod
    def from_section(cls, v) -> "FuelCutoff":
        """From a ``[fuel]`` section's values (no cut-off when the keys are absent)."""
        if v is None or v.get("cutoff_speed") is None:
            return cls()
        return cls(float(v["cutoff_speed"]), float(v["resume_speed"]),
                   float(v["cutoff_throttle_deg"]))

    def as_array(self):
        """``[enabled, cutoff_speed, resume_speed, cutoff_throttle_deg]`` for the kernel."""
        import numpy as np
        return np.array([1.0 if self.enabled else 0.0, self.cutoff_speed, self.resume_speed,
                         self.cutoff_throttle_deg])


def decide(cut_before: bool, throttle_deg: float, omega: float, cutoff: FuelCutoff) -> bool:
    """The controller's decision at one event (the module docstring's rule)."""
    if not throttle_deg <= cutoff.cutoff_throttle_deg:
        return False
    if omega > cutoff.cutoff_speed:
        return True
    return bool(cut_before) and omega >= cutoff.resume_speed
