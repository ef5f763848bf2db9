"""Numbers from the symbolic derivation: an engine's parameter values and the lambdified terms.

:func:`derive` binds a :class:`~fpem.mechanism.symbolic.derivation.GenericDerivation` to one
engine; :class:`NumericDerivation` evaluates its ``f, g_tau, g_b`` (and the dependent
coordinates) through :func:`sympy.lambdify` as vectorized numpy functions, cached per layout.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import cached_property, lru_cache
from typing import Callable

import numpy as np
import sympy as sp

from fpem.definition import Engine
from fpem.mechanism.closed_form import ControlAffine
from fpem.mechanism.symbolic.derivation import (
    ALPHA, GenericDerivation, Layout, OMEGA, THETA, derive_layout, layout_of,
)

__all__ = [
    "Derivation", "NumericDerivation", "derive", "parameter_values",
]


# --------------------------------------------------------------------------- parameters

def parameter_values(engine: Engine) -> tuple[float, ...]:
    """The engine's numbers in the order of :attr:`GenericDerivation.parameters`.

    Crank: ``l_c`` (radius, m), ``J_c`` (inertia about its CoM, kg m^2), and when its CoM
    moves ``m_c`` (kg) and ``rho_c`` (m).  Per cylinder: ``delta_i`` (rad), ``l_i``,
    ``l_gi`` (m), ``m_i`` (kg), ``J_i`` (kg m^2), ``m_si`` (kg), ``e_i`` (m); with
    ``rho_cy`` after ``rho_c`` for a crank centre of mass across the pin, and ``G_x, G_y``
    (m/s^2) and every ``beta_i`` (rad) last with gravity.
    """
    crank = engine.crankshaft
    layout = layout_of(engine)
    values = [crank.radius, crank.inertia_about_com]
    if layout.crank_moves:
        values += [crank.mass, crank.com[0]]
        if layout.crank_across:
            values.append(crank.com[1])
    for c in engine.cylinders:
        values += [c.pin_phase, c.rod.length, c.rod.com_from_big_end, c.rod.mass,
                   c.rod.inertia, c.piston.mass, c.piston.pin_offset]
    if layout.gravity:
        values += [engine.gravity[0], engine.gravity[1]] + [c.bank for c in engine.cylinders]
    return tuple(float(v) for v in values)


def _exact_phase(degrees: float) -> sp.Expr:
    """``degrees`` as an exact multiple of pi when it is a simple fraction, else a float."""
    frac = Fraction(degrees).limit_denominator(3600)
    if math.isclose(float(frac), degrees, rel_tol=0, abs_tol=1e-12):
        return sp.Rational(frac.numerator, frac.denominator) * sp.pi / 180
    return sp.Float(math.radians(degrees))


# --------------------------------------------------------------------------- numeric

class NumericDerivation:
    """Vectorized numpy functions lambdified from a derivation, for one engine.

    Every method broadcasts its arguments over leading dimensions like
    :func:`fpem.crank_acceleration`; ``piston_forces`` has a trailing axis of length
    ``n_cylinders``.
    """

    def __init__(self, engine: Engine, generic: GenericDerivation):
        self.engine = engine
        self.generic = generic
        self._parameters = parameter_values(engine)
        self._functions = _lambdified(generic.layout)

    # -- helpers
    def _split(self, theta, omega, crank_torque, piston_forces):
        n = self.engine.n_cylinders
        forces = np.asarray(piston_forces, dtype=float)
        if forces.ndim == 0 or forces.shape[-1] != n:
            raise ValueError(f"piston_forces must have a trailing axis of length "
                             f"n_cylinders = {n}, got shape {forces.shape}")
        theta, omega, crank_torque = (np.asarray(x, dtype=float)
                                      for x in (theta, omega, crank_torque))
        shape = np.broadcast_shapes(theta.shape, omega.shape, crank_torque.shape,
                                    forces.shape[:-1])
        b = lambda x: np.broadcast_to(x, shape)
        return shape, b(theta), b(omega), b(crank_torque), \
            [b(forces[..., i]) for i in range(n)]

    @staticmethod
    def _stack(values, shape):
        return np.stack([np.broadcast_to(np.asarray(v, float), shape) for v in values], axis=-1)

    # -- reduced dynamics
    def crank_acceleration(self, theta, omega, crank_torque, piston_forces):
        """``f + g_tau tau + sum_b g_b F_b``, rad/s^2, shape (...)."""
        shape, th, om, tau, forces = self._split(theta, omega, crank_torque, piston_forces)
        ca = self.control_affine(th, om)
        return ca.f + ca.g_tau * tau + sum(ca.g_b[..., i] * F for i, F in enumerate(forces))

    def control_affine(self, theta, omega):
        """``(f, g_tau, g_b)`` as :class:`fpem.mechanism.ControlAffine`."""
        theta, omega = np.broadcast_arrays(np.asarray(theta, float), np.asarray(omega, float))
        out = self._functions["control_affine"](theta, omega, *self._parameters)
        shape = theta.shape
        b = lambda v: np.broadcast_to(np.asarray(v, float), shape).copy()
        return ControlAffine(f=b(out[0]), g_tau=b(out[1]), g_b=self._stack(out[2:], shape))

    def effective_inertia(self, theta):
        """``J(theta_c)``, the coefficient of ``alpha_c`` in the reduced crank equation, kg m^2."""
        theta = np.asarray(theta, float)
        return np.broadcast_to(self._functions["inertia"](theta, *self._parameters),
                               theta.shape).copy()

    # -- coordinates and constraints
    def coordinates(self, theta):
        """Every generalized coordinate solved from the constraints, shape (..., n_coordinates).

        Order of :attr:`GenericDerivation.coordinates` (m and rad).
        """
        theta = np.asarray(theta, float)
        return self._stack(self._functions["coordinates"](theta, *self._parameters), theta.shape)

    def constraint_residuals(self, theta, coordinates=None):
        """``phi_j`` at the given coordinates (default: those solved at ``theta``), m."""
        theta = np.asarray(theta, float)
        q = self.coordinates(theta) if coordinates is None else np.asarray(coordinates, float)
        args = [q[..., m] for m in range(q.shape[-1])]
        return self._stack(self._functions["constraints"](*args, *self._parameters),
                           q.shape[:-1])

    # -- multipliers
    def multipliers(self, theta, omega, crank_torque, piston_forces):
        """Every ``lambda_j`` (constraint order), shape (..., n_constraints).

        The crank acceleration is solved first, then the algebraic expressions of eq. 3.17d
        are evaluated (the thesis, after eq. 3.26: "evaluation of these Lagrange multipliers
        needs evaluation of algebraic expressions once speed dynamics are solved").
        Every constraint is a length, so every multiplier is a force, N.
        """
        shape, th, om, tau, forces = self._split(theta, omega, crank_torque, piston_forces)
        alpha = self.crank_acceleration(th, om, tau, np.stack(forces, axis=-1))
        out = self._functions["multipliers"](th, om, alpha, *forces, *self._parameters)
        return self._stack(out, shape)

    def _cylinder_multipliers(self, theta, omega, crank_torque, piston_forces):
        """All multipliers and, per cylinder, ``lambda_a .. lambda_d`` of its four
        constraints (rod CoM x, y; piston pin x, y), each shape (..., n_cylinders)."""
        lam = self.multipliers(theta, omega, crank_torque, piston_forces)
        base = 2 if self.generic.layout.crank_moves else 0
        return lam, tuple(lam[..., base + m::4] for m in range(4))

    def rod_tension(self, theta, omega, crank_torque, piston_forces):
        """The thesis's translational tension ``sqrt(lambda_a^2 + lambda_b^2)`` per rod, N.

        ``lambda_a, lambda_b`` are the multipliers of rod i's centre-of-mass constraints
        (eq. 3.27 with lambda_3, lambda_4; eq. 4.25 with the squares the print lacks); with
        ``[world] gravity`` they carry the rod's weight too, which is taken out so that the
        tension stays the kinematic ``m_rod |a_CoM|`` of docs/conventions.md.
        Shape (..., n_cylinders).
        """
        return self.joint_reactions(theta, omega, crank_torque, piston_forces)["rod_tension"]

    def joint_reactions(self, theta, omega, crank_torque, piston_forces):
        """Pin and bearing forces from the multipliers, in docs/conventions.md's frames, N.

        Returns a dict with ``piston_pin`` (..., N, 2): force of the rod on the piston
        ``(lambda_c, lambda_d)``; ``crank_pin`` (..., N, 2): force of the crank on the rod
        ``(lambda_c - lambda_a, lambda_d - lambda_b)``; ``side_thrust`` (..., N):
        ``-lambda_d``; ``main_bearing`` (..., 2), world frame:
        ``-(lambda_1, lambda_2)`` of a moving crank plus the crank-pin forces rotated by
        each bank; ``rod_tension`` (..., N).
        """
        lam, (la, lb, lc, ld) = self._cylinder_multipliers(theta, omega, crank_torque,
                                                           piston_forces)
        eng = self.engine
        a = eng.arrays
        cx, cy = lc - la, ld - lb
        bearing_x = (a.cos_bank * cx - a.sin_bank * cy).sum(-1)
        bearing_y = (a.sin_bank * cx + a.cos_bank * cy).sum(-1)
        if self.generic.layout.crank_moves:
            bearing_x = bearing_x - lam[..., 0]
            bearing_y = bearing_y - lam[..., 1]
        side, ta, tb = -ld, la, lb
        if self.generic.layout.gravity:
            # the weights: the piston's across its axis is not an effort of the reduced
            # coordinates (the wall carries it); the rod multipliers are m (g - a), whose
            # kinematic part is the tension; a crank on its axis carries its weight there
            gx, gy = eng.gravity[0], eng.gravity[1]
            along = a.cos_bank * gx + a.sin_bank * gy
            across = -a.sin_bank * gx + a.cos_bank * gy
            side = side - a.piston_mass * across
            ta, tb = la - a.rod_mass * along, lb - a.rod_mass * across
            if not self.generic.layout.crank_moves:
                m = eng.crankshaft.mass or 0.0
                bearing_x, bearing_y = bearing_x - m * gx, bearing_y - m * gy
        return {
            "piston_pin": np.stack([lc, ld], axis=-1),
            "crank_pin": np.stack([cx, cy], axis=-1),
            "side_thrust": side,
            "main_bearing": np.stack([bearing_x, bearing_y], axis=-1),
            "rod_tension": np.sqrt(ta * ta + tb * tb),
        }


@lru_cache(maxsize=None)
def _lambdified(layout: Layout) -> dict[str, Callable]:
    """numpy functions of a layout's generic derivation (cached; ``cse`` shares subterms)."""
    g = derive_layout(layout)
    params = list(g.parameters)
    forces = list(g.forces)
    coordinate_functions = [c.function for c in g.coordinates]
    plain = [sp.Symbol(f"q_{m}", real=True) for m in range(len(coordinate_functions))]
    to_plain = dict(zip(coordinate_functions, plain))
    solved = [THETA if c.solution is None else c.solution for c in g.coordinates]
    lam = lambda args, exprs: sp.lambdify(args, list(exprs), modules="numpy", cse=True)
    return {
        "control_affine": lam([THETA, OMEGA] + params, [g.f, g.g_tau, *g.g_b]),
        "inertia": sp.lambdify([THETA] + params, g.effective_inertia, modules="numpy", cse=True),
        "coordinates": lam([THETA] + params, solved),
        "constraints": lam(plain + params,
                           [c.expression.xreplace(to_plain) for c in g.constraints]),
        "multipliers": lam([THETA, OMEGA, ALPHA] + forces + params,
                           g.multipliers_given_acceleration),
    }


# --------------------------------------------------------------------------- per engine

class Derivation:
    """The symbolic reduced dynamics of one engine (eq. 3.16 / 4.17).

    Expressions keep the lengths, masses and inertias as symbols (as Appendices B and C do)
    with the engine's crank-pin phases put in exactly (``cos(theta_c + pi) = -cos(theta_c)``
    for the inline four); :attr:`parameters` maps every symbol to the engine's value.

    Attributes
    ----------
    engine : Engine
    generic : GenericDerivation
        The layout's derivation with every parameter symbolic.
    """

    def __init__(self, engine: Engine, generic: GenericDerivation):
        self.engine = engine
        self.generic = generic

    @property
    def layout(self) -> Layout:
        return self.generic.layout

    @cached_property
    def parameters(self) -> dict[sp.Symbol, float]:
        """Every parameter symbol -> the engine's value (SI units, rad)."""
        return dict(zip(self.generic.parameters, parameter_values(self.engine)))

    @cached_property
    def phases(self) -> dict[sp.Symbol, sp.Expr]:
        """``delta_i`` -> the engine's ``throw_i - bank_i`` as an exact multiple of pi."""
        return {c.phase: _exact_phase(cyl.throw_deg - cyl.bank_deg)
                for c, cyl in zip(self.generic.cylinders, self.engine.cylinders)}

    def _specialise(self, expr: sp.Expr) -> sp.Expr:
        return expr.xreplace(self.phases)

    @property
    def coordinates(self) -> tuple[sp.Expr, ...]:
        """The generalized coordinates as functions of time (Table 3.1 / 4.1 order)."""
        return tuple(c.function for c in self.generic.coordinates)

    @property
    def constraints(self) -> tuple[sp.Expr, ...]:
        """The constraint functions ``phi_j`` (eqs. 3.6 / 4.7-4.10 generalised)."""
        return tuple(self._specialise(c.expression) for c in self.generic.constraints)

    @property
    def multiplier_symbols(self) -> tuple[sp.Symbol, ...]:
        return self.generic.multiplier_symbols

    @cached_property
    def f(self) -> sp.Expr:
        """Drift ``f(theta_c, omega_c)``, rad/s^2."""
        return self._specialise(self.generic.f)

    @cached_property
    def g_tau(self) -> sp.Expr:
        """Torque gain ``g_tau(theta_c) = 1/J(theta_c)``, 1/(kg m^2)."""
        return self._specialise(self.generic.g_tau)

    @cached_property
    def g_b(self) -> list[sp.Expr]:
        """Piston-force gains ``g_b(theta_c)``, 1/(kg m), for ``F_b > 0`` toward the crank."""
        return [self._specialise(g) for g in self.generic.g_b]

    @cached_property
    def multipliers(self) -> list[sp.Expr]:
        """``lambda_j`` as functions of ``theta_c, omega_c, tau_N, F_1..F_N``."""
        return [self._specialise(m) for m in self.generic.multipliers]

    @cached_property
    def multipliers_given_acceleration(self) -> list[sp.Expr]:
        """``lambda_j`` as functions of ``theta_c, omega_c, alpha_c, F_1..F_N`` (eq. 3.17d)."""
        return [self._specialise(m) for m in self.generic.multipliers_given_acceleration]

    def numeric(self) -> NumericDerivation:
        """Vectorized numpy functions of this derivation with the engine's numbers."""
        return NumericDerivation(self.engine, self.generic)


def derive(engine: Engine) -> Derivation:
    """The symbolic derivation of an engine's reduced crank dynamics.

    Parameters
    ----------
    engine : Engine

    Returns
    -------
    Derivation
        ``.f``, ``.g_tau``, ``.g_b``, ``.multipliers``, ``.coordinates``, ``.constraints``
        as sympy expressions; ``.numeric()`` for numpy functions.  The layout's derivation
        is cached, so engines of the same layout share it.
    """
    return Derivation(engine, derive_layout(layout_of(engine)))
