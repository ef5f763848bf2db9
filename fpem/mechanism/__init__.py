"""The crank-rod-piston mechanism: closed-form kinematics and reduced dynamics (eq. 4.17),
four-stroke phasing, force laws, mechanism simulation, the symbolic derivation and the
thesis's printed expressions. May import fpem.definition and fpem.interfaces only."""

from fpem.mechanism.closed_form import (
    ControlAffine,
    JointReactions,
    Kinematics,
    control_affine,
    crank_acceleration,
    dead_centre_positions,
    effective_inertia,
    joint_reactions,
    kinematics,
    kinetic_energy,
    piston_position,
    potential_energy,
)

# [gas_force2] and [drive] register their keys with the definition format on import
from fpem.mechanism import drive  # noqa: E402,F401

__all__ = [
    "ControlAffine", "JointReactions", "Kinematics", "control_affine", "crank_acceleration",
    "dead_centre_positions", "effective_inertia", "joint_reactions", "kinematics",
    "kinetic_energy", "piston_position", "potential_energy",
]
