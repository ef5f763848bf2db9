"""One force-law interface for the FPEM and both reference simulators.

A force law gives the piston forces ``F_b(t, theta, omega)`` (N, > 0 toward the crank) and
the crank torque ``tau(t, theta, omega)`` (N m).  The FPEM evaluates it inside its
right-hand side; Pinocchio applies it as joint forces on the piston slides and the crank at
every RK stage; MuJoCo through ``mjcb_control`` at every RK stage.

Until the cylinder-pressure model of :mod:`fpem.engine.combustion` drives a law,
:class:`SyntheticGasForce` gives a four-stroke-shaped pressure trace per cylinder, phased
by the firing order; :class:`TabulatedGasForce` is the same law tabulated over the cycle,
fast enough for the RK stages of the reference simulators.

A law that is a table over the cycle may also offer ``cycle_table()`` returning a
:class:`CycleTable` (or None when it cannot be written as one): the compiled RK4 of
:func:`fpem.mechanism.simulation.simulate_mechanism_rk4` then evaluates that same table
inside its loop instead of calling back into Python at every stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np

from fpem.definition import Engine
from fpem.interfaces import ForceLaw
from fpem.mechanism.closed_form import piston_position
from fpem.mechanism.phasing import FOUR_PI, cycle_angle

__all__ = ["ForceLaw", "ConstantInputs", "SyntheticGasForce", "TabulatedGasForce",
           "CallableLaw", "CycleTable"]


@dataclass(frozen=True)
class CycleTable:
    """A force law as data: piston forces tabulated over the 720 deg cycle, torque a polynomial.

    Attributes
    ----------
    table : ndarray, shape (n, 4, n_cylinders)
        Interval ``i`` covers ``theta mod 4 pi`` in ``[i h, (i + 1) h)``, ``h = 4 pi / n``;
        its rows are the force at the left node, ``h`` times the slope dF/dtheta there, the
        force at the right node and ``h`` times the slope there (cubic Hermite), N.
    torque_poly : ndarray, shape (m,)
        Speed-dependent braking torque ``P(|omega|) = c_0 |omega|^(m-1) + ... + c_(m-1)``,
        N m, highest power first (Horner order).
    load : float
        Constant braking torque, N m.
    sign_speed : float
        When > 0, ``P`` acts against the motion through ``tanh(omega / sign_speed)``.
        The crank torque is ``-(s P(|omega|) + load)`` with ``s`` that factor (or 1).
    """

    table: np.ndarray
    torque_poly: np.ndarray
    load: float = 0.0
    sign_speed: float = 0.0

    @classmethod
    def linear(cls, nodes: np.ndarray, torque: float) -> "CycleTable":
        """Linear interpolation of ``nodes`` (n + 1, N) (slopes = the secants), constant torque."""
        nodes = np.asarray(nodes, dtype=float)
        step = np.diff(nodes, axis=0)
        table = np.stack([nodes[:-1], step, nodes[1:], step], axis=1)
        return cls(np.ascontiguousarray(table), np.array([0.0]), load=-float(torque))


@dataclass(frozen=True)
class ConstantInputs:
    """Constant crank torque and piston forces (zero by default)."""

    #: the inputs depend on none of (t, theta, omega) (fpem.interfaces.ForceLaw)
    state_independent: ClassVar[bool] = True

    n_cylinders: int
    torque: float = 0.0
    forces: tuple[float, ...] | None = None

    def piston_forces(self, t, theta, omega):
        if self.forces is None:
            return np.zeros(self.n_cylinders)
        return np.array(self.forces, dtype=float)

    def crank_torque(self, t, theta, omega):
        return float(self.torque)

    def cycle_table(self) -> CycleTable:
        """The law as a one-interval table (constant forces, zero slopes)."""
        f = np.zeros(self.n_cylinders) if self.forces is None else np.array(self.forces, float)
        return CycleTable.linear(np.stack([f, f]), self.torque)


@dataclass(frozen=True)
class CallableLaw:
    """A law from two callables ``forces(t, theta, omega)`` and ``torque(t, theta, omega)``."""

    forces: Callable[[float, float, float], np.ndarray]
    torque: Callable[[float, float, float], float]

    def piston_forces(self, t, theta, omega):
        return np.asarray(self.forces(t, theta, omega), dtype=float)

    def crank_torque(self, t, theta, omega):
        return float(self.torque(t, theta, omega))


class SyntheticGasForce:
    """A four-stroke-shaped gas force per cylinder, phased by the firing order.

    Not a combustion model: a smooth stand-in with the right shape for cross-validation.
    Per cylinder, with ``psi`` the angle after its firing TDC and ``V`` its volume from the
    real piston position: intake at ``intake_pressure``; compression and expansion on the
    polytrope ``p_in (V_max / V)^kappa``; a combustion bump
    ``(peak_pressure / p_motored_tdc - 1) exp(-((psi - psi_peak)/width)^2)`` multiplying the
    polytrope; exhaust at ``exhaust_pressure``.  ``F = (p - crankcase_pressure) A_p``.

    Parameters
    ----------
    engine : Engine
    peak_pressure : float
        Peak cylinder pressure, Pa.
    compression_ratio : float
    intake_pressure, exhaust_pressure, crankcase_pressure : float
        Pa.
    kappa : float
        Polytropic exponent.
    peak_angle_deg, width_deg : float
        Position after TDC and width of the combustion bump, deg CA.
    torque : float
        Constant crank torque, N m (a load is negative).
    """

    def __init__(self, engine: Engine, peak_pressure: float = 5.0e6,
                 compression_ratio: float = 10.0, intake_pressure: float = 0.6e5,
                 exhaust_pressure: float = 1.1e5, crankcase_pressure: float = 1.0e5,
                 kappa: float = 1.3, peak_angle_deg: float = 15.0, width_deg: float = 20.0,
                 torque: float = 0.0):
        self.engine = engine
        a = engine.arrays
        stroke = piston_position(engine, np.linspace(0, 2 * np.pi, 721))
        stroke_max, stroke_min = stroke.max(axis=0), stroke.min(axis=0)
        self.area = a.piston_area
        swept = self.area * (stroke_max - stroke_min)
        self.clearance = swept / (compression_ratio - 1.0)
        self.s_top = stroke_max
        self.v_max = swept + self.clearance
        self.p_in = intake_pressure
        self.p_exh = exhaust_pressure
        self.p_ck = crankcase_pressure
        self.kappa = kappa
        self.psi_peak = np.radians(peak_angle_deg)
        self.width = np.radians(width_deg)
        p_tdc = intake_pressure * compression_ratio ** kappa
        self.bump = max(peak_pressure / p_tdc - 1.0, 0.0)
        self.torque = float(torque)

    def pressure(self, theta) -> np.ndarray:
        """Cylinder pressures, Pa, shape (..., n_cylinders)."""
        theta = np.asarray(theta, dtype=float)
        psi = cycle_angle(self.engine, theta)
        vol = self.clearance + self.area * (self.s_top - piston_position(self.engine, theta))
        poly = self.p_in * (self.v_max / vol) ** self.kappa
        burn = 1.0 + self.bump * np.exp(-((psi - self.psi_peak) / self.width) ** 2)
        closed = np.abs(psi) < np.pi
        return np.where(closed, poly * burn, np.where(psi >= np.pi, self.p_exh, self.p_in))

    def piston_forces(self, t, theta, omega):
        return (self.pressure(theta) - self.p_ck) * self.area

    def crank_torque(self, t, theta, omega):
        return self.torque

    def peak_force(self) -> float:
        """Largest piston force over a cycle, N."""
        th = np.linspace(0, 4 * np.pi, 2881)
        return float(np.abs(self.piston_forces(0.0, th, 0.0)).max())


class TabulatedGasForce:
    """:class:`SyntheticGasForce` tabulated over the 720 deg cycle.

    The analytic law costs ~0.2 ms per call in Python, which would make the 1e5-step
    reference integrations take minutes each.  The table holds the forces every
    ``step_deg`` of crank angle and interpolates linearly (~5 us per call).  The FPEM and
    every reference integrate this same law, so the comparison stays like for like; the
    table's largest deviation from the analytic law at the mid-points, away from the law's
    jumps at the ends of the strokes (which the table spreads over one interval), is
    :attr:`table_error` (N).  :attr:`pulse_width` is the width of the law's combustion
    bump, rad.

    Parameters
    ----------
    engine : Engine
    law : SyntheticGasForce
    torque : float
        Constant crank torque, N m (a load is negative).
    step_deg : float
        Table spacing, deg CA.
    """

    def __init__(self, engine: Engine, law: SyntheticGasForce, torque: float = 0.0,
                 step_deg: float = 0.01):
        self.n_cylinders = engine.n_cylinders
        self._n = int(round(720.0 / step_deg))
        self._h = FOUR_PI / self._n
        grid = np.arange(self._n + 1) * self._h
        self._table = np.ascontiguousarray(law.piston_forces(0.0, grid, 0.0))
        self._slope = np.diff(self._table, axis=0)        # interval i: table[i] .. table[i+1]
        mid = grid[:-1] + self._h / 2
        dev = np.abs(law.piston_forces(0.0, mid, 0.0)
                     - 0.5 * (self._table[:-1] + self._table[1:]))
        # the analytic law jumps where a stroke ends (intake/exhaust pressure): those
        # intervals are smeared over 0.01 deg and are left out of the interpolation error
        stroke = np.digitize(cycle_angle(engine, grid), [-np.pi, np.pi])
        smooth = stroke[:-1] == stroke[1:]
        self.table_error = float(dev[smooth].max())
        self.torque = float(torque)
        self.step_deg = step_deg
        self.pulse_width = float(law.width)

    def piston_forces(self, t, theta, omega):
        """Forces on the pistons, N, shape ``theta.shape + (n_cylinders,)``."""
        if np.ndim(theta) == 0:
            x = (float(theta) % FOUR_PI) / self._h
            i = int(x)
            if i >= self._n:
                i = self._n - 1
            return self._table[i] + (x - i) * self._slope[i]
        x = np.mod(np.asarray(theta, float), FOUR_PI) / self._h
        i = np.minimum(x.astype(int), self._n - 1)
        return self._table[i] + (x - i)[..., None] * self._slope[i]

    def crank_torque(self, t, theta, omega):
        """The constant crank torque, N m."""
        return self.torque

    def cycle_table(self) -> CycleTable:
        """The same linear table, for the compiled RK4."""
        return CycleTable.linear(self._table, self.torque)

    def peak_force(self) -> float:
        """Largest |force| of the table, N."""
        return float(np.abs(self._table).max())
