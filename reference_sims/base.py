"""The interface every reference simulator implements (CONVENTIONS.md), and its results.

A reference builds from the generated model file of an engine (``models/urdf``,
``models/mjcf``; see docs/models.md), never from fpem's equations.  It may use
:mod:`fpem.definition` (geometry to build consistent states) and :mod:`fpem.forcelaw`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine
from fpem.forcelaw import ForceLaw
from fpem.trajectory import Trajectory

__all__ = ["ReferenceEngine", "ReferenceReactions", "Trajectory", "ReferenceError"]


class ReferenceError(RuntimeError):
    """A reference simulation failed: NaN, a loop gap above tolerance, a solver warning."""


@dataclass(frozen=True)
class ReferenceReactions:
    """Joint reactions from a reference, same names, frames and signs as
    :class:`fpem.mechanism.JointReactions` (N; cylinder frames; main bearing in world)."""

    piston_pin: np.ndarray      # (..., N, 2) force of rod on piston
    crank_pin: np.ndarray       # (..., N, 2) force of crank on rod
    side_thrust: np.ndarray     # (..., N)
    rod_tension: np.ndarray     # (..., N) thesis translational tension, m_rod |a_CoM|
    main_bearing: np.ndarray | None = None   # (..., 2) world, when the reference gives it


class ReferenceEngine(abc.ABC):
    """A rigid-body engine built from a generated model file of ``engine``."""

    #: short name used in reports ("pinocchio-urdf", "mujoco-soft", ...)
    name: str = "reference"

    def __init__(self, engine: Engine):
        self.engine = engine

    @abc.abstractmethod
    def crank_acceleration(self, theta, omega, crank_torque, piston_forces) -> np.ndarray:
        """Crank acceleration at consistent states built from (theta, omega), rad/s^2.

        Arguments broadcast as in :func:`fpem.crank_acceleration`."""

    @abc.abstractmethod
    def joint_reactions(self, theta, omega, crank_torque, piston_forces) -> ReferenceReactions:
        """Joint reactions at consistent states, as :func:`fpem.joint_reactions`."""

    @abc.abstractmethod
    def simulate(self, law: ForceLaw, theta0: float, omega0: float, t_end: float,
                 dt: float = 1e-5, record_every: int = 1) -> Trajectory:
        """Integrate from (theta0, omega0) for ``t_end`` seconds with the force law
        evaluated at every integration stage."""
