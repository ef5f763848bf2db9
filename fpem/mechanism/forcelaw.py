"""One force-law interface for the FPEM and both reference simulators.

A force law gives the piston forces ``F_b(t, theta, omega)`` (N, > 0 toward the crank) and
the crank torque ``tau(t, theta, omega)`` (N m).  The FPEM evaluates it inside its
right-hand side; Pinocchio applies it as joint forces on the piston slides and the crank at
every RK stage; MuJoCo through ``mjcb_control`` at every RK stage.

Until the cylinder-pressure model of :mod:`fpem.engine.cylinder.combustion` drives a law,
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
    """A force law as data: piston forces tabulated over the 720 deg cycle, torque a polynomial
    in the speed and a load constant or tabulated over the speed.

    Attributes
    ----------
    table : ndarray, shape (n, 4, n_cylinders)
        Interval ``i`` covers ``theta mod 4 pi`` in ``[i h, (i + 1) h)``, ``h = 4 pi / n``;
        its rows are the force at the left node, ``h`` times the slope dF/dtheta there, the
        force at the right node and ``h`` times the slope there (cubic Hermite), N.
    torque_poly : ndarray, shape (m,)
        Speed-dependent braking torque ``P(|omega|) = c_0 |omega|^(m-1) + ... + c_(m-1)``,
        highest power first (Horner order), N m (divided by ``torque_scale``).
    load : float
        Constant braking torque, N m (when there is no load table).
    sign_speed : float
        When > 0, ``P`` acts against the motion through ``s = tanh(omega / sign_speed)``
        (else ``s = 1``).  The crank torque is ``-(s * torque_scale * P(|omega|)) - L(omega)``,
        evaluated in that order, with ``L`` the load.
    torque_scale : float
        Factor of ``P`` (a displacement over 4 pi turning a mean effective pressure into a
        torque, say).
    load_speeds, load_torques : ndarray, shape (k,), optional
        A braking torque tabulated over the (signed) speed, rad/s -> N m: linear between
        the points, constant beyond the ends (as :func:`numpy.interp`); ``load`` must then
        be 0.  Speeds strictly increasing.
    motored_table : ndarray, shape (n, 4, n_cylinders), optional
        The forces of a cylinder whose current cycle does not burn; with it, cylinder ``b``
        (1-based) burns in its cycle ``k = floor((theta - phi_b + 2 pi) / (4 pi) + 1e-12)``
        unless ``b`` is in ``never_fires`` or ``(b, k)`` in ``misfire_events``
        (:class:`fpem.engine.commands.inputs.MisfirePattern`).
    firing_angles : ndarray, shape (n_cylinders,), optional
        ``phi_b``, rad (required with ``motored_table``).
    never_fires : tuple of int
    misfire_events : tuple of (int, int)
    """

    table: np.ndarray
    torque_poly: np.ndarray
    load: float = 0.0
    sign_speed: float = 0.0
    torque_scale: float = 1.0
    load_speeds: np.ndarray | None = None
    load_torques: np.ndarray | None = None
    motored_table: np.ndarray | None = None
    firing_angles: np.ndarray | None = None
    never_fires: tuple[int, ...] = ()
    misfire_events: tuple[tuple[int, int], ...] = ()

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)
        table = np.ascontiguousarray(self.table, dtype=float)
        if table.ndim != 3 or table.shape[1] != 4 or table.shape[0] < 1:
            raise ValueError(f"CycleTable: table must have shape (n, 4, n_cylinders), got "
                             f"{table.shape}")
        put("table", table)
        put("torque_poly", np.ascontiguousarray(self.torque_poly, dtype=float).ravel())
        if (self.load_speeds is None) != (self.load_torques is None):
            raise ValueError("CycleTable: load_speeds and load_torques go together")
        if self.load_speeds is not None:
            xp = np.ascontiguousarray(self.load_speeds, dtype=float)
            fp = np.ascontiguousarray(self.load_torques, dtype=float)
            if xp.ndim != 1 or xp.shape != fp.shape or xp.size < 1 \
                    or np.any(np.diff(xp) <= 0):
                raise ValueError("CycleTable: load_speeds must be strictly increasing and as "
                                 "long as load_torques (1-d)")
            if self.load != 0.0:
                raise ValueError("CycleTable: a load table and a constant load exclude "
                                 "each other")
            put("load_speeds", xp)
            put("load_torques", fp)
        if self.motored_table is not None:
            motored = np.ascontiguousarray(self.motored_table, dtype=float)
            if motored.shape != table.shape:
                raise ValueError(f"CycleTable: motored_table must have the table's shape "
                                 f"{table.shape}, got {motored.shape}")
            phi = np.ascontiguousarray(self.firing_angles, dtype=float) \
                if self.firing_angles is not None else None
            if phi is None or phi.shape != (table.shape[2],):
                raise ValueError(f"CycleTable: firing_angles must have shape "
                                 f"({table.shape[2]},) with a motored_table")
            put("motored_table", motored)
            put("firing_angles", phi)
        put("never_fires", tuple(int(c) for c in self.never_fires))
        put("misfire_events", tuple((int(c), int(k)) for c, k in self.misfire_events))
        if (self.never_fires or self.misfire_events) and self.motored_table is None:
            raise ValueError("CycleTable: a misfire pattern needs the motored_table")
        n_cyl = table.shape[2]
        for c in self.never_fires + tuple(c for c, _ in self.misfire_events):
            if not 1 <= c <= n_cyl:
                raise ValueError(f"CycleTable: misfire of cylinder {c}: the table has "
                                 f"cylinders 1..{n_cyl}")

    @classmethod
    def linear(cls, nodes: np.ndarray, torque: float) -> "CycleTable":
        """Linear interpolation of ``nodes`` (n + 1, N) (slopes = the secants), constant torque."""
        nodes = np.asarray(nodes, dtype=float)
        step = np.diff(nodes, axis=0)
        table = np.stack([nodes[:-1], step, nodes[1:], step], axis=1)
        return cls(np.ascontiguousarray(table), np.array([0.0]), load=-float(torque))

    def torque(self, omega):
        """The crank torque at speeds ``omega`` (rad/s), N m (numpy; the kernel's formula)."""
        w = np.asarray(omega, dtype=float)
        s = np.tanh(w / self.sign_speed) if self.sign_speed > 0 else 1.0
        load = self.load if self.load_speeds is None \
            else np.interp(w, self.load_speeds, self.load_torques)
        return -(s * self.torque_scale * np.polyval(self.torque_poly, np.abs(w))) - load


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
