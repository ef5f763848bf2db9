"""What the FPEM and the reference simulators exchange: the force-law protocol and the
result of a mechanism time simulation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["ForceLaw", "Trajectory", "is_state_independent"]


class ForceLaw(Protocol):
    """Inputs of the mechanism as functions of time and state.

    A law whose inputs depend on none of ``(t, theta, omega)`` may say so with a class
    attribute ``state_independent = True`` (:func:`is_state_independent`); a simulator may
    then evaluate it once instead of at every stage, with the same result.
    """

    def piston_forces(self, t: float, theta: float, omega: float) -> np.ndarray:
        """Force on each piston, N, shape (n_cylinders,) (> 0 pushes toward the crank)."""

    def crank_torque(self, t: float, theta: float, omega: float) -> float:
        """Torque on the crank, N m (> 0 accelerates it)."""


def is_state_independent(law) -> bool:
    """Whether ``law`` declares inputs independent of time and state (:class:`ForceLaw`)."""
    return getattr(type(law), "state_independent", False) is True


@dataclass(frozen=True)
class Trajectory:
    """A time simulation: crank angle and speed at every step, plus diagnostics.

    Attributes
    ----------
    time, theta, omega : ndarray, shape (n,)
        s, rad, rad/s.
    loop_gap : ndarray, shape (n,)
        Largest loop-closure gap over the cylinders at each sample, m (0 for the FPEM).
    energy : ndarray, shape (n,)
        Mechanical energy of the mechanism, J: kinetic, plus the potential energy of its
        weights with ``[world] gravity`` (``fpem.mechanism.potential_energy``).
    info : dict
        Integrator, step, settings, wall time.
    """

    time: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    loop_gap: np.ndarray
    energy: np.ndarray
    info: dict = field(default_factory=dict)
