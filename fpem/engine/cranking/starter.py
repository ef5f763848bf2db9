"""The starter motor: the ``[starter]`` section of an engine file (registered on import) and
its torque on the crank.

A DC starter (series- or permanent-magnet field; over the short cranking range both are
close to a straight torque-speed line) gives at its pinion

    T_pinion(w_p) = T_stall,eff (1 - w_p / w_free),      w_p = ratio * omega

clipped at 0 above the free speed, where ``ratio`` = ring-gear teeth / pinion teeth.  On the
crank it is ``tau = ratio * T_pinion``, and the armature (with a reduction starter's gears,
all that the pinion turns) adds ``ratio^2 J_pinion`` to the crank's inertia while its
overrunning clutch drives; when the crank runs ahead (an expansion stroke) the clutch lets it
go (:mod:`fpem.engine.cranking.kernel`).  The line is the motor's at
a stiff supply; the battery's internal resistance ``R_b`` in series with the motor's
``R_m`` lowers the stall current, and so the stall torque, by ``R_m / (R_m + R_b)`` while
the free speed (no current, no drop) stays: ``T_stall,eff = T_stall R_m / (R_m + R_b)``.
The starter is engaged from ``engage_time`` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from fpem.definition import Engine, float_key as _f, register_section

__all__ = ["STARTER_KEYS", "StarterParameters", "starter_torque"]

#: Keys of ``[starter]``.  Defaults: a 1.4 kW reduction starter of a 2-4 L petrol engine
#: (docs/engine_sections.md gives the public figures they come from).
STARTER_KEYS = {
    "stall_torque": _f("N m at the pinion with the motor held still at a stiff supply",
                       13.0, positive=True),
    "free_speed_rpm": _f("rpm of the pinion without load", 3000.0, positive=True),
    "ratio": _f("ring-gear teeth / pinion teeth (crank turns once per `ratio` pinion turns)",
                12.0, positive=True),
    "pinion_inertia": _f("kg m^2, armature (and reduction gears) referred to the pinion; adds "
                         "ratio^2 times this to the crank", 2.0e-4, nonnegative=True),
    "engage_time": _f("s, when the starter engages (the crank is at rest before)", 0.0,
                      bounds=(0.0, 1.0e3)),
    "ramp_time": _f("s, the torque rises linearly from 0 over this time after engagement "
                    "(solenoid contacts closing, pinion meshing)", 0.0, nonnegative=True,
                    bounds=(0.0, 2.0)),
    "motor_resistance": _f("ohm, the motor's own resistance (sets the battery's share of "
                           "the voltage drop)", 0.012, positive=True),
    "battery_resistance": _f("ohm, the battery's and cables' internal resistance: lowers "
                             "the stall torque by R_m / (R_m + R_b); 0 = stiff supply", 0.0,
                             nonnegative=True),
}

register_section("starter", STARTER_KEYS)


@dataclass(frozen=True)
class StarterParameters:
    """``[starter]`` with defaults filled in (SI; ``free_speed_rpm`` in rpm).

    Attributes
    ----------
    stall_torque : float
        N m at the pinion, stiff supply.
    free_speed_rpm : float
        Pinion speed without load, rpm.
    ratio : float
        Ring gear over pinion teeth.
    pinion_inertia : float
        kg m^2 at the pinion.
    engage_time, ramp_time : float
        s.
    motor_resistance, battery_resistance : float
        ohm.
    """

    stall_torque: float = STARTER_KEYS["stall_torque"].default
    free_speed_rpm: float = STARTER_KEYS["free_speed_rpm"].default
    ratio: float = STARTER_KEYS["ratio"].default
    pinion_inertia: float = STARTER_KEYS["pinion_inertia"].default
    engage_time: float = STARTER_KEYS["engage_time"].default
    ramp_time: float = STARTER_KEYS["ramp_time"].default
    motor_resistance: float = STARTER_KEYS["motor_resistance"].default
    battery_resistance: float = STARTER_KEYS["battery_resistance"].default

    @classmethod
    def from_engine(cls, engine: Engine) -> "StarterParameters":
        sec = engine.section("starter")
        return cls(**{f.name: float(sec[f.name]) for f in fields(cls) if f.name in sec})

    def with_values(self, **kw) -> "StarterParameters":
        return replace(self, **kw)

    @property
    def effective_stall_torque(self) -> float:
        """Stall torque at the pinion with the battery's drop, N m."""
        return self.stall_torque * self.motor_resistance / (self.motor_resistance
                                                            + self.battery_resistance)

    @property
    def crank_stall_torque(self) -> float:
        """Stall torque on the crank, N m."""
        return self.ratio * self.effective_stall_torque

    @property
    def crank_free_speed(self) -> float:
        """Crank speed at which the starter's torque falls to zero, rad/s."""
        return self.free_speed_rpm * math.pi / 30.0 / self.ratio

    @property
    def reflected_inertia(self) -> float:
        """The armature's inertia seen at the crank, ``ratio^2 J_pinion``, kg m^2."""
        return self.ratio ** 2 * self.pinion_inertia


def starter_torque(starter: StarterParameters, time, omega):
    """Starter torque on the crank, N m (module docstring), broadcast over ``time`` (s) and
    ``omega`` (rad/s, the armature's speed referred to the crank): 0 before ``engage_time``
    and above the free speed, ramped in over ``ramp_time``."""
    time, omega = np.broadcast_arrays(np.asarray(time, float), np.asarray(omega, float))
    line = np.clip(starter.crank_stall_torque * (1.0 - omega / starter.crank_free_speed),
                   0.0, None)
    since = time - starter.engage_time
    ramp = (np.clip(since / starter.ramp_time, 0.0, 1.0) if starter.ramp_time > 0.0
            else (since >= 0.0).astype(float))
    return np.where(since >= 0.0, line * ramp, 0.0)
