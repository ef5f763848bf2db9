"""Symbolic derivation of the reduced FPEM with sympy, by the thesis's own procedure.

This module repeats, for any planar layout the engine format describes, what the thesis
did in Mathematica for the lumped single cylinder (section 3.1, eqs. 3.1-3.17, Appendix B)
and for the inline four (section 4.1, eqs. 4.1-4.17, Appendix C):

1. **Generalized coordinates** (Tables 3.1 and 4.1).  The crank has one coordinate, its
   angle ``theta_c``, when its centre of mass stays on the axis (chapter 4), and three,
   ``(x_c, y_c, theta_c)``, when it does not (``crankshaft.com_radius > 0`` or a
   ``com_offset``, chapter 3, eq. 3.4).  With ``[world] gravity`` every body's weight is an
   effort on its centre-of-mass coordinates (the thesis has none, section 3.2).  Each rod has three: its centre of mass ``(x_i, y_i)`` and its angle
   ``theta_i``, written in its own cylinder frame (x along the cylinder axis toward the
   head); each piston one, ``x_si``, the distance of its pin from the crank axis.
2. **Kinetic energy** (eqs. 3.3, 4.3-4.6): ``T = T_c + sum_i (T_i + T_si)``.
3. **Holonomic constraints** (eqs. 3.6, 4.7-4.10), generalised to crank-pin phases
   ``delta_i = throw_i - bank_i``, pin offsets ``e_i`` and rod centres of mass at
   ``l_gi`` from the big end (the thesis has ``delta_i`` in {0, pi}, ``e_i = 0``,
   ``l_gi = l_i / 2``).
4. **Constrained Lagrange equations** (eqs. 3.1, 4.1) with the thesis's sign,
   ``d/dt dT/dq' - dT/dq + sum_j lambda_j dphi_j/dq = e_q``, and the efforts of
   Tables 3.2 and 4.2: ``tau_N`` on ``theta_c``, ``f_in,i`` on ``x_si``.
5. **Elimination** (section 3.1.2 steps 1-9, section 4.1.2 steps 1-8): the constraints
   give every dependent coordinate and its time derivatives as functions of
   ``theta_c, omega_c, alpha_c``; the rod and piston equations, taken in the thesis's
   order, each give one multiplier; the multipliers are put into the crank equation,
   which is then solved for ``alpha_c = theta_c''`` and separated into
   ``f + g_tau tau_N + sum_b g_b F_b`` (eqs. 3.16, 4.17).

Sign mapping to docs/conventions.md.  The thesis's piston force ``f_in`` acts along ``+x_s``
(eq. 3.14c, ``m_3 x_3'' - lambda_5 = F``, with ``x_3`` measured from the crank axis toward
the head).  docs/conventions.md's ``F > 0`` pushes the piston toward the crank, so the
generalized effort on ``x_si`` is ``f_in,i = -F_i``; ``g_b`` here multiplies ``F_b``.

The derivation is done once per layout *structure* (number of cylinders, whether the crank's
centre of mass moves) with every length, mass, inertia, offset and phase a symbol; an
engine's numbers enter only as arguments of the lambdified functions, so random geometries
cost no new derivation.  Both the derivation and the lambdified functions are cached.

The numeric runtime path (:mod:`fpem.mechanism`) never imports this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import sympy as sp
from sympy.physics.mechanics import dynamicsymbols

from fpem.definition import Engine

__all__ = [
    "Layout", "GenericDerivation", "derive_layout", "layout_of",
]


# --------------------------------------------------------------------------- symbols

#: Time: sympy.physics.mechanics' own ``t``, so its printers show q' and \dot{q}.
TIME = dynamicsymbols._t


#: Crank angle, speed and acceleration as plain symbols (the reduced state and its rate).
THETA = sp.Symbol("theta_c", real=True)


OMEGA = sp.Symbol("omega_c", real=True)


ALPHA = sp.Symbol("alpha_c", real=True)


#: Net crank torque (thesis ``tau_N``, Tables 3.2 and 4.2), N m.
TORQUE = sp.Symbol("tau_N", real=True)


@dataclass(frozen=True)
class Layout:
    """The structure of a derivation: what decides the coordinates and constraints.

    Attributes
    ----------
    n_cylinders : int
        Number of cylinders, each with one rod and one piston.
    crank_moves : bool
        True when the crank's centre of mass is off the axis (``crankshaft.com_radius > 0``):
        the crank then has three coordinates ``(x_c, y_c, theta_c)`` and two constraints
        (thesis eq. 3.6a-b); otherwise one coordinate ``theta_c`` (thesis eq. 4.4).
    gravity : bool
        True with ``[world] gravity`` in the plane: every body's weight is a generalized
        effort on its centre-of-mass coordinates (``m g`` along them), with the gravity
        components ``G_x, G_y`` (engine frame) and each cylinder's bank ``beta_i`` as
        symbols.  False: the thesis's model (no potential energy).
    crank_across : bool
        True when the crank's centre of mass has a component across cylinder 1's crank pin
        (``crankshaft.com_offset = [x, y]`` with ``y != 0``): its offset is then
        ``(rho_c, rho_cy)`` in the crank frame, else ``(rho_c, 0)`` as in eq. 3.4.
    """

    n_cylinders: int
    crank_moves: bool
    gravity: bool = False
    crank_across: bool = False

    @property
    def n_coordinates(self) -> int:
        """``(3 if crank_moves else 1) + 4 n_cylinders`` (7 for chapter 3, 17 for chapter 4)."""
        return (3 if self.crank_moves else 1) + 4 * self.n_cylinders

    @property
    def n_constraints(self) -> int:
        """``(2 if crank_moves else 0) + 4 n_cylinders`` (6 for chapter 3, 16 for chapter 4)."""
        return (2 if self.crank_moves else 0) + 4 * self.n_cylinders

    @property
    def thesis_chapter(self) -> int | None:
        """3 or 4 when the layout is exactly the thesis's (lumped single / four), else None."""
        if self.crank_moves and self.n_cylinders == 1:
            return 3
        if not self.crank_moves and self.n_cylinders == 4:
            return 4
        return None


def layout_of(engine: Engine) -> Layout:
    """The :class:`Layout` of an engine definition."""
    com = engine.crankshaft.com
    return Layout(engine.n_cylinders, engine.crankshaft.com_distance > 0.0,
                  gravity=engine.has_gravity, crank_across=com[1] != 0.0)


@dataclass(frozen=True)
class _CylinderSymbols:
    """Parameter, coordinate and effort symbols of cylinder ``i`` (thesis chapter-4 names)."""

    index: int
    phase: sp.Symbol          # delta_i = throw_i - bank_i, rad
    rod_length: sp.Symbol     # l_i, m
    rod_com: sp.Symbol        # l_gi, m, CoM distance from the big end
    rod_mass: sp.Symbol       # m_i, kg
    rod_inertia: sp.Symbol    # J_i, kg m^2 about the CoM
    piston_mass: sp.Symbol    # m_si, kg
    pin_offset: sp.Symbol     # e_i, m
    bank: sp.Symbol           # beta_i, rad, direction of the cylinder axis (gravity only)
    force: sp.Symbol          # F_i, N, > 0 toward the crank (docs/conventions.md)
    rod_x: sp.Function        # x_i(t)
    rod_y: sp.Function        # y_i(t)
    rod_angle: sp.Function    # theta_i(t)
    piston: sp.Function       # x_si(t)


def _cylinder_symbols(i: int) -> _CylinderSymbols:
    pos = dict(positive=True)
    return _CylinderSymbols(
        index=i,
        phase=sp.Symbol(f"delta_{i}", real=True),
        rod_length=sp.Symbol(f"l_{i}", **pos),
        rod_com=sp.Symbol(f"l_g{i}", **pos),
        rod_mass=sp.Symbol(f"m_{i}", **pos),
        rod_inertia=sp.Symbol(f"J_{i}", **pos),
        piston_mass=sp.Symbol(f"m_s{i}", **pos),
        pin_offset=sp.Symbol(f"e_{i}", real=True),
        bank=sp.Symbol(f"beta_{i}", real=True),
        force=sp.Symbol(f"F_{i}", real=True),
        rod_x=sp.Function(f"x_{i}", real=True),
        rod_y=sp.Function(f"y_{i}", real=True),
        rod_angle=sp.Function(f"theta_{i}", real=True),
        piston=sp.Function(f"x_s{i}", real=True),
    )


#: Crank parameters: throw, inertia about its CoM, mass, CoM distance from the axis.
CRANK_RADIUS = sp.Symbol("l_c", positive=True)


CRANK_INERTIA = sp.Symbol("J_c", positive=True)


CRANK_MASS = sp.Symbol("m_c", positive=True)


CRANK_COM_RADIUS = sp.Symbol("rho_c", real=True)


#: The crank's centre of mass across cylinder 1's crank pin (``Layout.crank_across``), m.
CRANK_COM_ACROSS = sp.Symbol("rho_cy", real=True)


#: Gravity in the engine frame (``Layout.gravity``), m/s^2.
GRAVITY_X = sp.Symbol("G_x", real=True)


GRAVITY_Y = sp.Symbol("G_y", real=True)


_CRANK_ANGLE = sp.Function("theta_c", real=True)


_CRANK_X = sp.Function("x_c", real=True)


_CRANK_Y = sp.Function("y_c", real=True)


# --------------------------------------------------------------------------- records

@dataclass(frozen=True)
class Coordinate:
    """One generalized coordinate (a row of Table 3.1 / 4.1).

    Attributes
    ----------
    function : sympy expression
        The coordinate as a function of time, e.g. ``x_s1(t)``.
    description : str
    effort : sympy expression
        Generalized effort along it (Tables 3.2 / 4.2), in docs/conventions.md's symbols.
    solution : sympy expression or None
        The coordinate as a function of ``theta_c`` from the constraints; None for
        ``theta_c`` itself.
    """

    function: sp.Expr
    description: str
    effort: sp.Expr
    solution: sp.Expr | None


@dataclass(frozen=True)
class Constraint:
    """One holonomic constraint ``phi_j = 0`` with its multiplier and thesis equation."""

    expression: sp.Expr
    multiplier: sp.Symbol
    description: str
    equation: str


@dataclass(frozen=True)
class EliminationStep:
    """One step of the elimination: which equation gave which unknown."""

    unknown: sp.Symbol
    equation_of: sp.Expr      # the coordinate whose Lagrange equation was used
    label: str                # thesis equation number of that Lagrange equation
    solution: sp.Expr


# --------------------------------------------------------------------------- derivation

@dataclass(frozen=True)
class GenericDerivation:
    """The derivation for one :class:`Layout`, every parameter symbolic.

    Attributes
    ----------
    layout : Layout
    coordinates : tuple of Coordinate
        Table 3.1 / 4.1 order: crank ``(x_c, y_c,) theta_c``, then per rod
        ``x_i, y_i, theta_i``, then the pistons ``x_s1 ... x_sN``.
    constraints : tuple of Constraint
        Crank (eq. 3.6a-b) first when it moves, then per cylinder rod CoM x, rod CoM y,
        piston pin along the axis, piston pin across the axis (eq. 4.7a-d pattern).
    kinetic_energy : sympy expression
        ``T`` of eqs. 3.3 / 4.3-4.6 in the coordinates and their time derivatives, J.
    lagrange_equations : tuple of sympy expressions
        ``d/dt dT/dq' - dT/dq + sum_j lambda_j dphi_j/dq - e_q`` per coordinate (= 0),
        before any elimination (eqs. 3.15a-g, 4.11-4.16).
    lagrange_labels : tuple of str
        Thesis equation number of each Lagrange equation.
    steps : tuple of EliminationStep
        Multipliers in the order they were solved, then ``alpha_c``.
    multipliers_given_acceleration : tuple of sympy expressions
        Each ``lambda_j`` as a function of ``theta_c, omega_c, alpha_c`` and the forces
        (eq. 3.17d), constraint order.
    effective_inertia : sympy expression
        Coefficient of ``alpha_c`` in the reduced crank equation, kg m^2.
    f, g_tau : sympy expressions
        Drift (rad/s^2) and torque gain (1/(kg m^2)) of eq. 4.17.
    g_b : tuple of sympy expressions
        Gain of each ``F_b`` (1/(kg m)), docs/conventions.md sign (``F_b > 0`` toward the crank).
    parameters : tuple of sympy.Symbol
        Argument order of the lambdified functions after the state and inputs.
    forces : tuple of sympy.Symbol
        ``F_1 ... F_N``, N, > 0 toward the crank.
    cylinders : tuple
        The symbols of each cylinder (parameters, coordinates, force).
    seconds : float
        Wall time the derivation took, s.
    """

    layout: Layout
    coordinates: tuple[Coordinate, ...]
    constraints: tuple[Constraint, ...]
    kinetic_energy: sp.Expr
    lagrange_equations: tuple[sp.Expr, ...]
    lagrange_labels: tuple[str, ...]
    steps: tuple[EliminationStep, ...]
    multipliers_given_acceleration: tuple[sp.Expr, ...]
    effective_inertia: sp.Expr
    f: sp.Expr
    g_tau: sp.Expr
    g_b: tuple[sp.Expr, ...]
    parameters: tuple[sp.Symbol, ...]
    forces: tuple[sp.Symbol, ...]
    cylinders: tuple[_CylinderSymbols, ...] = field(repr=False)
    seconds: float = 0.0

    @property
    def multiplier_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(c.multiplier for c in self.constraints)

    @property
    def acceleration(self) -> sp.Expr:
        """``theta_c'' = f + g_tau tau_N + sum_b g_b F_b``."""
        return self.f + self.g_tau * TORQUE + sum(g * F for g, F in zip(self.g_b, self.forces))

    @property
    def multipliers(self) -> tuple[sp.Expr, ...]:
        """Each ``lambda_j`` in ``theta_c, omega_c, tau_N, F`` (``alpha_c`` substituted)."""
        acc = self.acceleration
        return tuple(m.xreplace({ALPHA: acc}) for m in self.multipliers_given_acceleration)


def _labels(layout: Layout):
    """Thesis equation numbers for constraints and Lagrange equations of a layout.

    Exact numbers for the thesis's own layouts (chapter 3: eqs. 3.6, 3.15; chapter 4:
    eqs. 4.7-4.10, 4.11-4.16); otherwise ``cf.`` the pattern they generalise.
    """
    ch = layout.thesis_chapter
    letters = "abcdefg"
    if ch == 3:
        constraint = lambda kind, i: f"3.6{letters[kind]}" if i == 0 else f"3.6{letters[2 + kind]}"
        crank_eq = {"x": "3.15a", "y": "3.15b", "theta": "3.15c"}
        rod_eq = lambda kind, i: f"3.15{letters[3 + kind]}"
        piston_eq = lambda i: "3.15g"
        return constraint, crank_eq, rod_eq, piston_eq
    if ch == 4:
        constraint = lambda kind, i: f"4.{6 + i}{letters[kind]}"
        crank_eq = {"theta": "4.11"}
        rod_eq = lambda kind, i: f"4.{11 + i}{letters[kind]}"
        piston_eq = lambda i: f"4.16{letters[i - 1]}"
        return constraint, crank_eq, rod_eq, piston_eq
    constraint = lambda kind, i: (f"cf. 3.6{letters[kind]}" if i == 0
                                  else f"cf. 4.7{letters[kind]}")
    crank_eq = {"x": "cf. 3.15a", "y": "cf. 3.15b",
                "theta": "cf. 4.11" if not layout.crank_moves else "cf. 3.15c"}
    rod_eq = lambda kind, i: f"cf. 4.12{letters[kind]}"
    piston_eq = lambda i: "cf. 4.16a"
    return constraint, crank_eq, rod_eq, piston_eq


def _solve_linear(expr: sp.Expr, unknown: sp.Expr) -> sp.Expr:
    """The root of ``expr = 0`` in ``unknown``, which it must contain linearly.

    Equivalent to ``sympy.solve`` for a linear equation, without its simplification
    (which costs seconds on these expressions and changes nothing).
    """
    placeholder = sp.Dummy("u")
    e = expr.xreplace({unknown: placeholder})
    coefficient = sp.diff(e, placeholder)
    if placeholder in coefficient.free_symbols or coefficient == 0:
        raise AssertionError(f"{expr} = 0 is not linear in {unknown}")
    return -e.xreplace({placeholder: 0}) / coefficient


def _d(q):
    """The time derivative ``dq/dt`` (unevaluated)."""
    return sp.Derivative(q, TIME)


def _coordinates_and_energy(layout: Layout, cyl, crank_label, rod_label, piston_label):
    """Coordinates with their efforts (Tables 3.1, 4.1), Lagrange labels, kinetic energy
    (eqs. 3.3, 4.3-4.6)."""
    t, d = TIME, _d
    theta_t = _CRANK_ANGLE(t)
    coords: list[tuple[sp.Expr, str, sp.Expr]] = []
    labels: list[str] = []
    if layout.crank_moves:
        xc, yc = _CRANK_X(t), _CRANK_Y(t)
        gx, gy = (GRAVITY_X, GRAVITY_Y) if layout.gravity else (sp.S.Zero, sp.S.Zero)
        coords += [(xc, "crank centre of mass, x (world)", CRANK_MASS * gx),
                   (yc, "crank centre of mass, y (world)", CRANK_MASS * gy)]
        labels += [crank_label["x"], crank_label["y"]]
        kinetic = (CRANK_MASS * (d(xc) ** 2 + d(yc) ** 2) + CRANK_INERTIA * d(theta_t) ** 2) / 2
    else:
        kinetic = CRANK_INERTIA * d(theta_t) ** 2 / 2
    coords.append((theta_t, "crank angle", TORQUE))
    labels.append(crank_label["theta"])
    for c in cyl:
        x, y, phi = c.rod_x(t), c.rod_y(t), c.rod_angle(t)
        g_along, g_across = _cylinder_gravity(layout, c)
        coords += [(x, f"rod {c.index} centre of mass, along cylinder {c.index}'s axis",
                    c.rod_mass * g_along),
                   (y, f"rod {c.index} centre of mass, across cylinder {c.index}'s axis",
                    c.rod_mass * g_across),
                   (phi, f"rod {c.index} angle from cylinder {c.index}'s axis", sp.S.Zero)]
        labels += [rod_label(k, c.index) for k in range(3)]
        kinetic += (c.rod_mass * (d(x) ** 2 + d(y) ** 2) + c.rod_inertia * d(phi) ** 2) / 2
    for c in cyl:
        s = c.piston(t)
        # thesis f_in acts along +x_s; docs/conventions.md's F > 0 pushes toward the crank: f_in = -F
        coords.append((s, f"piston {c.index} pin, distance from the crank axis",
                       -c.force + c.piston_mass * _cylinder_gravity(layout, c)[0]))
        labels.append(piston_label(c.index))
        kinetic += c.piston_mass * d(s) ** 2 / 2
    return coords, labels, kinetic


def _cylinder_gravity(layout: Layout, c) -> tuple[sp.Expr, sp.Expr]:
    """Gravity along and across cylinder ``c``'s axis (0, 0 without gravity): the engine
    frame's ``(G_x, G_y)`` rotated by ``-beta_i``."""
    if not layout.gravity:
        return sp.S.Zero, sp.S.Zero
    cb, sb = sp.cos(c.bank), sp.sin(c.bank)
    return GRAVITY_X * cb + GRAVITY_Y * sb, -GRAVITY_X * sb + GRAVITY_Y * cb


def _holonomic_constraints(layout: Layout, cyl, constraint_label):
    """Constraints (eqs. 3.6, 4.7-4.10) as ``(phi_j, description, label)``, in the order of
    the thesis's multipliers."""
    t = TIME
    theta_t = _CRANK_ANGLE(t)
    constraints: list[tuple[sp.Expr, str, str]] = []
    if layout.crank_moves:
        xc, yc = _CRANK_X(t), _CRANK_Y(t)
        across = CRANK_COM_ACROSS if layout.crank_across else sp.S.Zero
        constraints += [
            (xc - (CRANK_COM_RADIUS * sp.cos(theta_t) - across * sp.sin(theta_t)),
             "crank CoM on its circle, x", constraint_label(0, 0)),
            (yc - (CRANK_COM_RADIUS * sp.sin(theta_t) + across * sp.cos(theta_t)),
             "crank CoM on its circle, y", constraint_label(1, 0)),
        ]
    for c in cyl:
        a = theta_t + c.phase
        x, y, phi, s = c.rod_x(t), c.rod_y(t), c.rod_angle(t), c.piston(t)
        r = CRANK_RADIUS
        constraints += [
            (x - (r * sp.cos(a) + c.rod_com * sp.cos(phi)), f"rod {c.index} CoM, x",
             constraint_label(0, c.index)),
            (y - (r * sp.sin(a) + c.rod_com * sp.sin(phi)), f"rod {c.index} CoM, y",
             constraint_label(1, c.index)),
            (r * sp.cos(a) + c.rod_length * sp.cos(phi) - s, f"piston {c.index} pin on the rod, x",
             constraint_label(2, c.index)),
            (r * sp.sin(a) + c.rod_length * sp.sin(phi) - c.pin_offset,
             f"piston {c.index} pin on its axis, y", constraint_label(3, c.index)),
        ]
    return constraints


def _lagrange_equations(coords, kinetic, constraints, lambdas):
    """Constrained Lagrange equations (eqs. 3.1, 4.1) with the thesis's sign."""
    t = TIME
    equations = []
    for q, _, effort in coords:
        qd = _d(q)
        eq = sp.diff(sp.diff(kinetic, qd), t) - sp.diff(kinetic, q)
        for lam, (phi_j, _, _) in zip(lambdas, constraints):
            eq += lam * sp.diff(phi_j, q)
        equations.append(eq - effort)
    return equations


def _dependent_coordinates(layout: Layout, cyl, constraints) -> dict[sp.Expr, sp.Expr]:
    """Every dependent coordinate from the constraints (steps 1a, 1b, 1d, 1f / 1-6)."""
    t = TIME
    theta_s = sp.Symbol("theta_dummy", real=True)
    solutions: dict[sp.Expr, sp.Expr] = {}
    if layout.crank_moves:
        xc, yc = _CRANK_X(t), _CRANK_Y(t)
        solutions[xc] = _solve_linear(constraints[0][0], xc)
        solutions[yc] = _solve_linear(constraints[1][0], yc)
    base = 2 if layout.crank_moves else 0
    for k, c in enumerate(cyl):
        phi_x, phi_y, pin_x, pin_y = (constraints[base + 4 * k + m][0] for m in range(4))
        phi = c.rod_angle(t)
        # pin_y is r sin a + l sin(theta_i) - e = 0: the branch with cos(theta_i) > 0, the
        # rod pointing from the crank pin toward the head (eq. 3.28: cos = +sqrt(...)/l)
        sin_phi = _solve_linear(pin_y.xreplace({sp.sin(phi): theta_s}), theta_s)
        solutions[phi] = sp.asin(sin_phi)
        for q, con in ((c.rod_x(t), phi_x), (c.rod_y(t), phi_y), (c.piston(t), pin_x)):
            solutions[q] = _solve_linear(con.xreplace({phi: solutions[phi]}), q)
    return solutions


def _reduce(equations, solutions):
    """The equations in ``theta_c, omega_c, alpha_c``: q, q', q'' substituted (xreplace
    matches derivatives before their arguments); also the solved coordinates."""
    t = TIME
    theta_t = _CRANK_ANGLE(t)
    replace: dict[sp.Expr, sp.Expr] = {}
    for q, expr in solutions.items():
        first = sp.diff(expr, t)
        replace[sp.Derivative(q, (t, 2))] = sp.diff(first, t)
        replace[sp.Derivative(q, t)] = first
        replace[q] = expr
    state = {sp.Derivative(theta_t, (t, 2)): ALPHA, sp.Derivative(theta_t, t): OMEGA,
             theta_t: THETA}
    reduced = [eq.xreplace(replace).xreplace(state) for eq in equations]
    solved_coordinates = {q: expr.xreplace(state) for q, expr in solutions.items()}
    return reduced, solved_coordinates


def _eliminate_multipliers(layout: Layout, cyl, coords, labels, reduced, lambdas):
    """Each multiplier from one equation, in the thesis's order (steps 1c-1h, 3c-3h / 1-7)."""
    t = TIME
    index_of = {coords[m][0]: m for m in range(len(coords))}
    order: list[tuple[sp.Expr, sp.Symbol]] = []
    if layout.crank_moves:
        order += [(_CRANK_X(t), lambdas[0]), (_CRANK_Y(t), lambdas[1])]
    base = 2 if layout.crank_moves else 0
    for k, c in enumerate(cyl):
        lam = lambdas[base + 4 * k: base + 4 * k + 4]
        order += [(c.rod_x(t), lam[0]), (c.rod_y(t), lam[1]), (c.piston(t), lam[2]),
                  (c.rod_angle(t), lam[3])]
    known: dict[sp.Symbol, sp.Expr] = {}
    steps: list[EliminationStep] = []
    for q, lam in order:
        m = index_of[q]
        eq = reduced[m].xreplace(known)
        unknown = eq.free_symbols & set(lambdas)
        if unknown != {lam}:
            raise AssertionError(f"equation of {q} has unknown multipliers {unknown}, "
                                 f"expected only {lam}")
        solution = _solve_linear(eq, lam)
        known[lam] = solution
        steps.append(EliminationStep(lam, q, labels[m], solution))
    return known, steps


def _solve_crank_equation(crank_eq, lambdas, forces):
    """The crank equation with every multiplier in it, solved for alpha (step 8 / 9):
    the effective inertia and ``f, g_tau, g_b``."""
    if crank_eq.free_symbols & set(lambdas):
        raise AssertionError("multipliers left in the crank equation")
    inertia = sp.diff(crank_eq, ALPHA)
    rest = crank_eq.xreplace({ALPHA: 0})
    zero_inputs = {TORQUE: 0, **{F: 0 for F in forces}}
    f = -rest.xreplace(zero_inputs) / inertia
    g_tau = -sp.diff(rest, TORQUE) / inertia
    g_b = tuple(-sp.diff(rest, F) / inertia for F in forces)
    return inertia, f, g_tau, g_b


def _parameter_symbols(layout: Layout, cyl) -> tuple[sp.Symbol, ...]:
    """The symbols an engine's numbers bind, in the order of the lambdified arguments."""
    parameters: list[sp.Symbol] = [CRANK_RADIUS, CRANK_INERTIA]
    if layout.crank_moves:
        parameters += [CRANK_MASS, CRANK_COM_RADIUS]
        if layout.crank_across:
            parameters.append(CRANK_COM_ACROSS)
    for c in cyl:
        parameters += [c.phase, c.rod_length, c.rod_com, c.rod_mass, c.rod_inertia,
                       c.piston_mass, c.pin_offset]
    if layout.gravity:
        parameters += [GRAVITY_X, GRAVITY_Y] + [c.bank for c in cyl]
    return tuple(parameters)


@lru_cache(maxsize=None)
def derive_layout(layout: Layout) -> GenericDerivation:
    """Derive the reduced dynamics of a layout with every parameter symbolic (cached).

    Parameters
    ----------
    layout : Layout

    Returns
    -------
    GenericDerivation
    """
    start = time.perf_counter()
    cyl = tuple(_cylinder_symbols(i) for i in range(1, layout.n_cylinders + 1))
    constraint_label, crank_label, rod_label, piston_label = _labels(layout)
    theta_t = _CRANK_ANGLE(TIME)
    coords, labels, kinetic = _coordinates_and_energy(layout, cyl, crank_label, rod_label,
                                                      piston_label)
    constraints = _holonomic_constraints(layout, cyl, constraint_label)
    lambdas = [sp.Symbol(f"lambda_{j}", real=True) for j in range(1, len(constraints) + 1)]
    equations = _lagrange_equations(coords, kinetic, constraints, lambdas)
    solutions = _dependent_coordinates(layout, cyl, constraints)
    reduced, solved_coordinates = _reduce(equations, solutions)
    known, steps = _eliminate_multipliers(layout, cyl, coords, labels, reduced, lambdas)
    crank_index = [q for q, _, _ in coords].index(theta_t)
    forces = tuple(c.force for c in cyl)
    inertia, f, g_tau, g_b = _solve_crank_equation(reduced[crank_index].xreplace(known),
                                                   lambdas, forces)
    steps.append(EliminationStep(ALPHA, theta_t, labels[crank_index], f + g_tau * TORQUE
                                 + sum(g * F for g, F in zip(g_b, forces))))
    return GenericDerivation(
        layout=layout,
        coordinates=tuple(Coordinate(q, desc, effort, solved_coordinates.get(q))
                          for q, desc, effort in coords),
        constraints=tuple(Constraint(phi_j, lam, desc, label)
                          for lam, (phi_j, desc, label) in zip(lambdas, constraints)),
        kinetic_energy=kinetic,
        lagrange_equations=tuple(equations),
        lagrange_labels=tuple(labels),
        steps=tuple(steps),
        multipliers_given_acceleration=tuple(known[lam] for lam in lambdas),
        effective_inertia=inertia,
        f=f, g_tau=g_tau, g_b=g_b,
        parameters=_parameter_symbols(layout, cyl),
        forces=forces,
        cylinders=cyl,
        seconds=time.perf_counter() - start,
    )
