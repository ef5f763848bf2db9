"""Shared machinery of the closed-form mechanism: cylinder groups, per-engine caches, the
velocity ratios of :mod:`fpem.mechanism.closed_form`, broadcasting, and the switch between
the compiled kernels (:mod:`fpem.mechanism.kernels`) and the numpy path.

Internal to :mod:`fpem.mechanism`: the public functions live in ``closed_form``; this
module holds what they (and the mechanism simulation and the crank-angle quadrature) share.
"""

from __future__ import annotations

import math
import os
from contextlib import contextmanager
import dataclasses
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine

__all__ = ["numpy_path", "compiled_enabled", "kernels", "Groups", "per_engine", "groups",
           "cylinder_groups", "ratios", "inertia_from", "inertia_terms", "prepare", "blocks"]


CHUNK = 8192   # states per block: keeps the temporaries in cache (measured best of 1024-16384)
SCALARS = (float, int, np.floating, np.integer)
F64 = np.dtype(np.float64)

# --------------------------------------------------------------------------- backends
# The public functions run the compiled kernels of fpem.mechanism.kernels (numba, imported
# at the first call so that ``import fpem`` does not pay for numba); the numpy path below
# stays callable (numpy_path()) and is the one the kernels are tested against.
# FPEM_COMPILED=0 in the environment selects the numpy path for a whole process.
COMPILED = os.environ.get("FPEM_COMPILED", "1") != "0"
_KERNELS = None


def kernels():
    global _KERNELS
    if _KERNELS is None:
        from fpem.mechanism import kernels
        _KERNELS = kernels
    return _KERNELS



def compiled_enabled() -> bool:
    """Whether the public functions run the compiled kernels (False inside numpy_path())."""
    return COMPILED


@contextmanager
def numpy_path():
    """Run the public functions on their numpy path inside a ``with`` block.

    For comparisons of the compiled and the numpy formulations (both are exact to rounding:
    the kernels evaluate the same expressions in the same order, with a vectorized sine and
    cosine within 1 ulp of the C library's).  Not thread-safe: it switches a module flag.
    """
    global COMPILED
    old, COMPILED = COMPILED, False
    try:
        yield
    finally:
        COMPILED = old


# --------------------------------------------------------------------------- grouping

@dataclass(frozen=True)
class Groups:
    """Cylinders with identical kinematics, computed once per group.

    Parameters are column vectors, shape (n_groups, 1), so that every temporary has the
    layout (n_groups, n_states) with the long axis innermost.  ``incidence`` (n_cylinders, n_groups) maps cylinder forces to group sums; ``index``
    maps each cylinder to its group.  An inline four has two groups (throws 0 and 180).
    """

    cos_phase: np.ndarray
    sin_phase: np.ndarray
    radius: float
    length_sq: np.ndarray
    offset: np.ndarray
    com: np.ndarray
    piston_mass: np.ndarray      # summed over the group
    rod_mass: np.ndarray         # summed
    rod_inertia: np.ndarray      # summed
    incidence: np.ndarray
    index: np.ndarray
    unit_piston_mass: np.ndarray | None = None   # one cylinder's values (all equal in a group)
    unit_rod_mass: np.ndarray | None = None
    unit_rod_inertia: np.ndarray | None = None

    def __post_init__(self):
        # constants of the hot loop, folded once
        object.__setattr__(self, "r_cos_phase", self.radius * self.cos_phase)
        object.__setattr__(self, "r_sin_phase", self.radius * self.sin_phase)
        object.__setattr__(self, "com_rest", 1.0 - self.com)
        object.__setattr__(self, "has_offset", bool(np.any(self.offset != 0.0)))


def per_engine(build):
    """Cache ``build(engine)`` on the engine instance itself.

    An lru_cache would hash the frozen Engine (all its nested fields) on every call, which
    costs more than the one-state dynamics; the instance dict is written directly, as
    ``functools.cached_property`` does on frozen dataclasses.
    """
    key = f"_cache_{build.__name__}"

    def cached(engine: Engine):
        store = engine.__dict__
        try:
            return store[key]
        except KeyError:
            value = store[key] = build(engine)
            return value
    cached.__doc__ = build.__doc__
    return cached


@per_engine
def groups(engine: Engine) -> Groups:
    a = engine.arrays
    phase = np.mod(a.pin_phase, 2 * np.pi)
    phase = np.where(np.isclose(phase, 2 * np.pi, rtol=0, atol=1e-12), 0.0, phase)
    mass_keys = np.stack([a.piston_mass, a.rod_mass, a.rod_inertia], axis=1)
    keys = np.concatenate([np.stack([np.round(phase, 12), a.rod_length, a.pin_offset,
                                     a.rod_com], axis=1), mass_keys], axis=1)
    # cylinders with equal kinematics and masses share every inertial term
    _, first, index = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    index = index.ravel()
    n_groups = len(first)
    inc = np.zeros((engine.n_cylinders, n_groups))
    inc[np.arange(engine.n_cylinders), index] = 1.0
    summed = inc.T @ mass_keys
    col = lambda x: np.ascontiguousarray(x)[:, None]
    return Groups(
        cos_phase=col(a.cos_phase[first]), sin_phase=col(a.sin_phase[first]), radius=a.radius,
        length_sq=col(a.rod_length[first] ** 2), offset=col(a.pin_offset[first]),
        com=col(a.rod_com[first]), piston_mass=col(summed[:, 0]), rod_mass=col(summed[:, 1]),
        rod_inertia=col(summed[:, 2]), incidence=inc, index=index,
        unit_piston_mass=col(a.piston_mass[first]), unit_rod_mass=col(a.rod_mass[first]),
        unit_rod_inertia=col(a.rod_inertia[first]),
    )


@dataclass(frozen=True)
class Gravity:
    """Gravity of ``[world] gravity`` as the reduced mechanism sees it.

    The potential energy of the mechanism is ``V(theta) = -sum_b w_b s_b(theta) -
    g . R(theta) M`` (plus a constant): a rod's centre of mass at ``k = com_from_big_end /
    length`` is ``k`` times the piston pin plus ``1 - k`` times the crank pin, so the
    weight of each piston and the share ``k`` of its rod act along the cylinder axis like a
    constant piston force, and the rest turns with the crank like a mass moment at the pin.
    Hence, exactly, gravity is

    * ``force_shift[b] = -(m_piston + k m_rod) g_along[b]`` added to each piston force
      (``F > 0`` toward the crank; ``g_along`` the component along cylinder b's axis), and
    * ``tau_g = torque_cos cos(theta) + torque_sin sin(theta)`` added to the crank torque,
      the moment about the axis of the weight of the crank's mass moment ``M = m_c com +
      sum_b (1 - k_b) m_rod,b r (cos throw_b, sin throw_b)`` (``R(theta) M x g``).

    Attributes
    ----------
    on : bool
        Whether the engine has gravity in the plane.
    force_shift : ndarray, shape (n,)
        N.
    torque_cos, torque_sin : float
        N m.
    along, across : ndarray, shape (n,)
        Gravity in each cylinder's frame (x along the axis, y across), m/s^2.
    world : ndarray, shape (2,)
        Gravity in the engine frame (x, y), m/s^2.
    crank_weight : ndarray, shape (2,)
        ``m_crank (gx, gy)``, N (0 without a crank mass).
    mass_moment : ndarray, shape (2,)
        ``M`` above, crank frame, kg m.
    """

    on: bool
    force_shift: np.ndarray
    torque_cos: float
    torque_sin: float
    along: np.ndarray
    across: np.ndarray
    world: np.ndarray
    crank_weight: np.ndarray
    mass_moment: np.ndarray

    def torque(self, theta):
        """``tau_g(theta)``, N m (broadcasts)."""
        return self.torque_cos * np.cos(theta) + self.torque_sin * np.sin(theta)


@per_engine
def gravity(engine: Engine) -> Gravity:
    """The engine's :class:`Gravity` (cached on the engine)."""
    a = engine.arrays
    gx, gy = float(engine.gravity[0]), float(engine.gravity[1])
    along = a.cos_bank * gx + a.sin_bank * gy
    across = -a.sin_bank * gx + a.cos_bank * gy
    k = a.rod_com
    shift = -(a.piston_mass + k * a.rod_mass) * along
    crank = engine.crankshaft
    mcx, mcy = crank.mass_moment
    rest = (1.0 - k) * a.rod_mass * a.radius
    mx = mcx + float(np.sum(rest * np.cos(a.throw)))
    my = mcy + float(np.sum(rest * np.sin(a.throw)))
    m = crank.mass or 0.0
    return Gravity(on=engine.has_gravity, force_shift=shift,
                   torque_cos=mx * gy - my * gx, torque_sin=-(mx * gx + my * gy),
                   along=along, across=across, world=np.array([gx, gy]),
                   crank_weight=np.array([m * gx, m * gy]), mass_moment=np.array([mx, my]))


def group_table(g: Groups, inertia: float, incidence: np.ndarray,
                grav: Gravity | None = None) -> np.ndarray:
    """The group table of fpem.mechanism.kernels (columns kernels.R_COS ... GRAVITY_SIN,
    then the incidence), C-contiguous float64.  ``grav``: each group's summed force shift
    and the gravity torque's two coefficients (every row), zero without it."""
    if grav is None:
        shift = np.zeros(g.com.shape)
        tc = ts = 0.0
    else:
        shift = (incidence @ grav.force_shift)[:, None]
        tc, ts = grav.torque_cos, grav.torque_sin
    cols = [g.r_cos_phase, g.r_sin_phase, g.length_sq, g.offset, g.com, g.com_rest,
            g.piston_mass, g.rod_mass, g.rod_inertia, np.full_like(g.com, inertia),
            shift, np.full_like(g.com, tc), np.full_like(g.com, ts)]
    return np.ascontiguousarray(np.hstack([np.broadcast_to(c, g.com.shape) for c in cols]
                                          + [incidence]), dtype=float)


#: The compiled tables of recent engines by their mechanism without the crank inertia
#: (:func:`mechanism_key`): a variant that changes only ``crankshaft.inertia`` (a design
#: sweep, identification, a batch of inertias) takes them with that one column set.
_SHARED_TABLES: dict = {}
_SHARED_TABLES_MAX = 32


@per_engine
def mechanism_key(engine: Engine) -> bytes:
    """Every value :func:`compiled_tables` reads but the crank inertia, as bytes (kept on
    the engine)."""
    a = engine.arrays
    crank = engine.crankshaft
    parts = [np.ascontiguousarray(getattr(a, f.name), dtype=float).tobytes()
             for f in dataclasses.fields(a)]
    parts.append(np.array([*crank.mass_moment, crank.mass if crank.mass is not None
                           else np.nan, *engine.gravity, float(engine.has_gravity)],
                          dtype=float).tobytes())
    return b"|".join(parts)


#: the inertia's column of the group table (``group_table``'s tenth)
_INERTIA_COLUMN = 9


@per_engine
def compiled_tables(engine: Engine):
    """What the kernels need for this engine: the group table, one cylinder's masses and
    the rod length per group, the group of each cylinder, the banks' cos/sin, m_c, and
    the per-cylinder table and pin phases of the kinematics.  An engine whose mechanism
    equals a recent one's but for the crank inertia takes that engine's tables with the
    inertia's column set (the same numbers as building them)."""
    key = mechanism_key(engine)
    inertia = float(engine.crankshaft.inertia)
    known = _SHARED_TABLES.get(key)
    if known is not None:
        out = dict(known)
        for name in ("table", "cylinders"):
            out[name] = known[name].copy()
            out[name][:, _INERTIA_COLUMN] = inertia
        return out
    out = _build_compiled_tables(engine)
    if len(_SHARED_TABLES) >= _SHARED_TABLES_MAX:
        del _SHARED_TABLES[next(iter(_SHARED_TABLES))]       # the oldest
    _SHARED_TABLES[key] = out
    return out


def _build_compiled_tables(engine: Engine):
    g = groups(engine)
    a = engine.arrays
    crank = engine.crankshaft
    grav = gravity(engine)
    table = group_table(g, crank.inertia, g.incidence.T, grav)
    unit = np.ascontiguousarray(np.hstack([g.unit_piston_mass, g.unit_rod_mass,
                                           g.unit_rod_inertia, np.sqrt(g.length_sq)]))
    per_cyl = cylinder_groups(engine)
    return dict(
        table=table, unit=unit, index=np.ascontiguousarray(g.index, dtype=np.int64),
        bank=np.ascontiguousarray(np.stack([a.cos_bank, a.sin_bank])),
        m_c=np.ascontiguousarray(crank.mass_moment, dtype=float),
        grav=np.ascontiguousarray(np.stack([grav.along, grav.across]), dtype=float),
        weight=np.ascontiguousarray(grav.crank_weight, dtype=float), grav_on=grav.on,
        cylinders=group_table(per_cyl, crank.inertia, np.eye(engine.n_cylinders)),
        phase=np.ascontiguousarray(a.pin_phase, dtype=float),
        one=kernels().acceleration_one,
    )


def ratios(g: Groups, ct: np.ndarray, st: np.ndarray):
    """Velocity ratios and their derivatives per group; ct, st = cos, sin theta, shape (n,).

    Returns ``s', s'', phi', phi'', Gx', Gx'', Gy', Gy''`` (derivatives with respect to the
    crank angle) and ``u, c, 1/c``, each of shape (n_groups, n).  With ``a`` the crank-pin
    angle from the cylinder axis: ``u = e - r sin a``, ``u' = -r cos a``, ``u'' = r sin a``,
    ``c = sqrt(l^2 - u^2)``, ``c' = -u u'/c``, ``c'' = -(u'^2 + u u'' + c'^2)/c``,
    ``s = r cos a + c``, ``phi = asin(u/l)``, ``phi' = u'/c``, ``phi'' = (u'' - phi' c')/c``,
    CoM ``G = (r cos a + k c, r sin a + k u)`` with ``k = com_from_big_end / l``.
    """
    rca = ct * g.r_cos_phase - st * g.r_sin_phase       # r cos a = -u'
    rsa = st * g.r_cos_phase + ct * g.r_sin_phase       # r sin a = u''
    u = g.offset - rsa if g.has_offset else -rsa
    c = np.sqrt(g.length_sq - u * u)
    inv_c = 1.0 / c
    p1 = -rca * inv_c                  # dphi/da = u'/c
    c1 = -u * p1                       # dc/da = -u u'/c
    c2 = -(rca * rca + u * rsa + c1 * c1) * inv_c
    p2 = (rsa - p1 * c1) * inv_c
    s1 = c1 - rsa
    s2 = c2 - rca
    k = g.com
    gx1 = k * c1 - rsa
    gx2 = k * c2 - rca
    gy1 = g.com_rest * rca
    gy2 = -g.com_rest * rsa
    return s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c


def inertia_terms(engine: Engine, g: Groups, ct, st):
    """``J`` and ``J'/2`` per state (shape (n,)) plus the piston ratios per group."""
    return inertia_from(engine, g, ratios(g, ct, st))


def inertia_from(engine: Engine, g: Groups, ratios):
    """``J``, ``J'/2`` (shape (n,)) and ``s'`` per group from the ratios of :func:`ratios`."""
    s1, s2, p1, p2, gx1, gx2, gy1, gy2 = ratios[:8]
    mp, mr, ir = g.piston_mass, g.rod_mass, g.rod_inertia
    j = engine.crankshaft.inertia + (mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1)
                                     + ir * p1 * p1).sum(axis=0)
    half_dj = (mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2).sum(axis=0)
    return j, half_dj, s1


# --------------------------------------------------------------------------- broadcasting

def prepare(engine: Engine, theta, omega, crank_torque, piston_forces):
    theta = np.asarray(theta, dtype=float)
    omega = np.asarray(omega, dtype=float)
    tau = np.asarray(crank_torque, dtype=float)
    forces = np.asarray(piston_forces, dtype=float)
    n = engine.n_cylinders
    if forces.ndim == 0 or forces.shape[-1] != n:
        raise ValueError(f"piston_forces must have a trailing axis of length n_cylinders = {n}, "
                         f"got shape {forces.shape}")
    shape = np.broadcast_shapes(theta.shape, omega.shape, tau.shape, forces.shape[:-1])
    size = int(np.prod(shape))
    flat = lambda x: np.broadcast_to(x, shape).reshape(size)
    return shape, flat(theta), flat(omega), flat(tau), \
        np.broadcast_to(forces, shape + (n,)).reshape(size, n)


def blocks(size: int):
    for start in range(0, size, CHUNK):
        yield slice(start, min(start + CHUNK, size))


# --------------------------------------------------------------------------- public API

@per_engine
def scalar_groups(engine: Engine):
    """The group parameters as Python floats, for the one-state path of the ODE solvers."""
    g = groups(engine)
    rows = tuple(zip(*(x.ravel().tolist() for x in (g.cos_phase, g.sin_phase, g.length_sq, g.offset,
                                             g.com, g.piston_mass, g.rod_mass,
                                             g.rod_inertia))))
    members = tuple(tuple(np.flatnonzero(g.index == j).tolist()) for j in range(len(rows)))
    return g.radius, engine.crankshaft.inertia, rows, members


def acceleration_one(engine: Engine, theta: float, omega: float, tau: float, forces) -> float:
    """Same as :func:`crank_acceleration` for one state, in plain floats (no array overhead).

    The formulas of :func:`ratios` and :func:`inertia_from`, written out for floats on
    purpose: an ODE right-hand side calls this once per stage, where numpy's per-call cost
    (about 1 us per operation on tiny arrays) would be ten times the arithmetic.
    """
    r, j, rows, members = scalar_groups(engine)
    ct, st = math.cos(theta), math.sin(theta)
    half_dj = 0.0
    work = 0.0
    grav = gravity(engine)
    if grav.on:
        tau = tau + (grav.torque_cos * ct + grav.torque_sin * st)
        shift = grav.force_shift.tolist()
        forces = [f + d for f, d in zip(forces, shift)]
    for (cp, sp, l2, e, k, mp, mr, ir), mem in zip(rows, members):
        ca = ct * cp - st * sp
        sa = st * cp + ct * sp
        u = e - r * sa
        c = math.sqrt(l2 - u * u)
        u1 = -r * ca
        u2 = r * sa
        c1 = -u * u1 / c
        c2 = -(u1 * u1 + u * u2 + c1 * c1) / c
        s1 = -r * sa + c1
        s2 = -r * ca + c2
        p1 = u1 / c
        p2 = (u2 - p1 * c1) / c
        gx1 = -r * sa + k * c1
        gx2 = -r * ca + k * c2
        gy1 = (1.0 - k) * r * ca
        gy2 = -(1.0 - k) * r * sa
        j += mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1) + ir * p1 * p1
        half_dj += mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2
        for i in mem:
            work += s1 * forces[i]
    return (tau - work - half_dj * omega * omega) / j


def contiguous(*arrays):
    return tuple(np.ascontiguousarray(x, dtype=float) for x in arrays)


@per_engine
def one_state(engine: Engine):
    """(tuple kernel, group table, n_cylinders, forces shape, array kernel) of the one-state
    fast path of ``closed_form.crank_acceleration``.

    The kernels are the compiled entry points of ``kernels.acceleration_one`` for forces
    as a tuple of n float64 and as a 1-d float64 array: calling them skips numba's type
    dispatch (about half of a dispatched call).  Each converts its arguments as the
    dispatcher's compiled overload does (``float()`` of every force; a TypeError for
    anything else); when numba offers no entry point the dispatcher itself is used.
    """
    c = compiled_tables(engine)
    n = engine.n_cylinders
    disp = c["one"]
    return (_entry_point(disp, (0.0, 1.0, 0.0, (0.0,) * n, c["table"])), c["table"], n,
            (n,), _entry_point(disp, (0.0, 1.0, 0.0, np.zeros(n), c["table"])))


def _entry_point(dispatcher, args):
    """The compiled overload of ``dispatcher`` for ``args`` (compiled or loaded from the
    disk cache now), as a callable without type dispatch; the dispatcher if there is none."""
    dispatcher(*args)
    try:
        import numba
        sig = tuple(numba.typeof(a) for a in args)
        return dispatcher.overloads[sig].entry_point
    except (AttributeError, KeyError, TypeError):      # another numba's internals
        return dispatcher


@per_engine
def cylinder_groups(engine: Engine) -> Groups:
    """One "group" per cylinder: the parameters of :func:`ratios` for every cylinder."""
    a = engine.arrays
    col = lambda x: np.ascontiguousarray(x)[:, None]
    return Groups(cos_phase=col(a.cos_phase), sin_phase=col(a.sin_phase), radius=a.radius,
                   length_sq=col(a.rod_length ** 2), offset=col(a.pin_offset),
                   com=col(a.rod_com), piston_mass=col(a.piston_mass),
                   rod_mass=col(a.rod_mass), rod_inertia=col(a.rod_inertia),
                   incidence=np.eye(engine.n_cylinders), index=np.arange(engine.n_cylinders))
