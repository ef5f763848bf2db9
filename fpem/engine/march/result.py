"""The result of a whole-engine simulation: named arrays at the nodes of the crank-angle grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from fpem.definition import Engine
from fpem.engine.commands.inputs import MisfirePattern
from fpem.mechanism.closed_form import joint_reactions, kinematics
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["EngineResult"]


@dataclass(frozen=True, eq=False)
class EngineResult:
    """A whole-engine simulation: named arrays at the nodes of the crank-angle grid.

    Attributes
    ----------
    realization : str
    engine : Engine
    time : ndarray, shape (n,)
        s.
    crank_angle : ndarray, shape (n,)
        rad (unwrapped).
    speed : ndarray, shape (n,)
        rad/s.
    manifold_pressure : ndarray, shape (n,)
        Pa.
    fuel_film : ndarray, shape (n,)
        kg.
    throttle_deg : ndarray, shape (n,)
        deg.
    delivered_air_fuel_ratio : ndarray, shape (n,)
        ``m_ao / m_fo`` (what the fuel path delivers; :mod:`fpem.engine.params`).
    crank_torque : ndarray, shape (n,)
        ``tau_N`` on the crank, N m (b: ``-tau_fr - tau_L``; a and MVEM: with
        ``tau_i - tau_p``).
    indicated_torque, pumping_torque : ndarray, shape (n,) or None
        ``tau_i``, ``tau_p``, N m (realizations a and MVEM).
    cylinder_pressure : ndarray, shape (n, N) or None
        Pa (realization b).
    piston_force : ndarray, shape (n, N) or None
        N, > 0 toward the crank (b: gas forces; a: zeros; MVEM: None).  Computed on first
        access from ``cylinder_pressure`` (``(p - p_crankcase) A_piston``), so a result
        that is never asked for it does not hold it (a fifth of realization b's arrays).
    fired : ndarray of bool, shape (n, N)
        Burn state of each cylinder's current cycle (False in a misfire and in a cycle the
        overrun fuel cut-off left without fuel).
    firing_angles : ndarray, shape (N,)
        ``phi_b``, rad: cylinder b fires at ``phi_b + 4 pi k``.
    cycle_imep : ndarray, shape (K, N) or None
        Net IMEP of every complete cycle of each cylinder, Pa (b only), from
        ``oint p dV`` on the grid.
    cycle_firing_time : ndarray, shape (K, N) or None
        Time of the firing TDC of those cycles, s.
    info : dict
        Grid, sweeps, wall time.
    port_air_mass_flow : ndarray, shape (n,) or None
        ``m_ao`` (eq. 3.23), kg/s.
    cycles : dict or None
        Realization b with the conserved charge: every cylinder cycle whose inlet valve
        closed, by IVC angle (:meth:`fpem.engine.march.cycle_forcing.GasForcing.cycle_table`):
        ``cylinder``, ``cycle``, ``ivc_angle``, ``ivc_time``, ``trapped_air`` (kg),
        ``ivc_pressure``, ``pressure_rise`` (Pa), ``spark_advance_deg``,
        ``heat_release_efficiency``, ``fuel_cut`` (bool: the overrun fuel cut-off,
        :mod:`fpem.engine.air.fuel_cutoff`, gave the cycle no fuel), ``ivc_speed``,
        ``gas_rise`` and ``wall_loss_amplitude`` (the ``Y`` and ``Z`` its pressure takes,
        :mod:`fpem.engine.cylinder.wall_loss`).
    start : str
        How the run started: ``"mean-value"`` (the mean-value steady state at the initial
        inputs, the default), ``"settled"`` (the periodic state of those inputs,
        :mod:`fpem.engine.march.periodic`) or ``"given"`` (the caller's ``x0``).

    Properties computed on first access (vectorized over all nodes): ``piston_position``
    (n, N) m; ``reactions`` (:class:`fpem.JointReactions`); ``rod_tension`` (n, N) N, the
    thesis's translational tension; ``piston_pin_force``, ``crank_pin_force`` (n, N, 2) N.
    """

    realization: str
    engine: Engine
    time: np.ndarray
    crank_angle: np.ndarray
    speed: np.ndarray
    manifold_pressure: np.ndarray
    fuel_film: np.ndarray
    throttle_deg: np.ndarray
    delivered_air_fuel_ratio: np.ndarray
    crank_torque: np.ndarray
    indicated_torque: np.ndarray | None
    pumping_torque: np.ndarray | None
    cylinder_pressure: np.ndarray | None
    fired: np.ndarray
    firing_angles: np.ndarray
    cycle_imep: np.ndarray | None
    cycle_firing_time: np.ndarray | None
    info: dict = field(default_factory=dict)
    port_air_mass_flow: np.ndarray | None = None
    cycles: dict | None = None
    start: str = "mean-value"
    #: realization b: ``(crankcase pressure Pa, piston areas m^2)`` of the piston force
    force_scale: tuple | None = field(default=None, repr=False)

    @cached_property
    def piston_force(self) -> np.ndarray | None:
        """Gas force on each piston, N, > 0 toward the crank, shape (n, N): realization b's
        ``(p - p_crankcase) A_piston``; zeros for realization a; None for the MVEM."""
        if self.realization == "b":
            p_ck, area = self.force_scale
            return (self.cylinder_pressure - p_ck) * area
        if self.realization == "a":
            return np.zeros((self.time.size, self.firing_angles.size))
        return None

    @property
    def state(self) -> np.ndarray:
        """States ``[P_man, theta, omega, m_ff]`` at every node, shape (4, n)."""
        return np.stack([self.manifold_pressure, self.crank_angle, self.speed, self.fuel_film])

    @cached_property
    def piston_position(self) -> np.ndarray:
        """Piston-pin distance from the crank axis, m, shape (n, N) (eq. 3.28)."""
        return kinematics(self.engine, self.crank_angle).piston_position

    @cached_property
    def reactions(self):
        """Joint reactions of the reduced mechanism on the solution (not for MVEM)."""
        if self.realization == "mvem":
            raise AttributeError("the MVEM has no mechanism: no joint reactions")
        return joint_reactions(self.engine, self.crank_angle, self.speed, self.crank_torque,
                               self.piston_force)

    @property
    def rod_tension(self) -> np.ndarray:
        """Thesis translational tension of each rod (eq. 3.27), N, shape (n, N)."""
        return self.reactions.rod_tension

    @property
    def piston_pin_force(self) -> np.ndarray:
        """Force of the rod on each piston, cylinder frame, N, shape (n, N, 2)."""
        return self.reactions.piston_pin

    @property
    def crank_pin_force(self) -> np.ndarray:
        """Force of the crank on each rod, cylinder frame, N, shape (n, N, 2)."""
        return self.reactions.crank_pin

    def mean_speed(self, t_from: float = 0.0, t_to: float | None = None) -> float:
        """Time-mean crank speed over ``[t_from, t_to]``, rad/s (= swept angle / time)."""
        t_to = self.time[-1] if t_to is None else t_to
        th = np.interp([t_from, t_to], self.time, self.crank_angle)
        return float((th[1] - th[0]) / (t_to - t_from))

    def firing_events(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every firing TDC passed: ``(time s, cylinder 1-based, burnt bool)``, by time."""
        phi = self.firing_angles
        th0, th1 = self.crank_angle[0], self.crank_angle[-1]
        times, cyls, burnt = [], [], []
        fired_fn = self.info.get("misfire", MisfirePattern())
        for b, p in enumerate(phi):
            k = np.arange(math.ceil((th0 - p) / FOUR_PI), math.floor((th1 - p) / FOUR_PI) + 1)
            ang = p + FOUR_PI * k
            times.append(np.interp(ang, self.crank_angle, self.time))
            cyls.append(np.full(k.size, b + 1))
            burnt.append(fired_fn.fired(self.engine, ang)[:, b] if k.size else
                         np.zeros(0, bool))
        t = np.concatenate(times)
        order = np.argsort(t)
        return t[order], np.concatenate(cyls)[order], np.concatenate(burnt)[order]
