"""The result of a mechanism time simulation, shared by the FPEM and the references."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trajectory"]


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
        Kinetic energy of the mechanism, J.
    info : dict
        Integrator, step, settings, wall time.
    """

    time: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    loop_gap: np.ndarray
    energy: np.ndarray
    info: dict = field(default_factory=dict)
