"""Compiled (numba) kernels of the reduced mechanism: the formulas of :mod:`fpem.mechanism.closed_form`.

Every kernel here evaluates, state by state, exactly the expressions of
``tables.ratios`` / ``tables.inertia_from`` / ``joint_reactions`` in the same order of
operations; :mod:`fpem.mechanism.closed_form` calls them from its public functions (same
signatures, same results) and keeps its numpy path callable
(:func:`fpem.mechanism.tables.numpy_path`) so the two can be compared.

Two choices make the array kernels fast:

* ``sin`` and ``cos`` of the crank angle come from :func:`_sincos`, a branch-free port of
  fdlibm's kernels (Cody-Waite reduction by pi/2 in three parts, the degree-13/14 minimax
  polynomials of ``__kernel_sin`` / ``__kernel_cos``) that the compiler vectorizes; it is
  within 1 ulp of the C library for ``|x| <= 8e5`` rad (about 10^5 revolutions) and hands
  larger angles to ``math.sin``/``math.cos``.  libm's scalar calls alone cost 20 ns a state.
* States are processed in blocks of :data:`BLOCK`; per block every loop runs over the states
  (innermost, contiguous), once per group of identical cylinders, as the numpy path does.

No ``fastmath``: IEEE semantics, no reassociation and no fused multiply-add.

Compiled code is cached on disk (``cache=True``): next to this file in ``__pycache__`` when
that folder is writable, else in ``$NUMBA_CACHE_DIR`` when set, else in the user's cache
folder (numba's own order).  When no location is writable the kernels compile in memory
at the first call of each process (:data:`CACHED` is False then).
"""

from __future__ import annotations

import math

import numba
import numba.core.event
import numpy as np

from fpem.mechanism.kernel_cache import KERNEL_MODULES, drop_stale_caches

__all__ = ["BLOCK", "CACHED", "LIMIT", "sincos", "acceleration", "acceleration_one",
           "inertia_terms", "reactions", "cylinder_ratios", "compile_notice",
           "COMPILE_NOTICE", "KERNEL_MODULES", "drop_stale_caches"]

#: States per block: the block's buffers stay in the L1/L2 cache (measured flat from 128 to
#: 4096 on the I4).
BLOCK = 512

CACHED = True

drop_stale_caches()               # before any kernel loads from the disk cache


def _jit(fn, **options):
    """``numba.njit(cache=True)``, or without the disk cache when no location is writable
    (``options``: numba's others)."""
    global CACHED
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy", **options)(fn)
    except RuntimeError:          # numba: "cannot cache function ...: no locator available"
        CACHED = False
        return numba.njit(cache=False, nogil=True, error_model="numpy", **options)(fn)


#: numba's option to compile without its runtime (``_nrt``): a function that allocates
#: nothing then counts no references either.  Private in numba (0.60-0.68 have it); where it
#: is missing the runtime stays on (:func:`_jit_without_refcounts`: the same numbers).
NO_REFCOUNTS = hasattr(numba.core.cpu.CPUTargetOptions, "_nrt")


def _jit_without_refcounts(fn):
    """:func:`_jit` without numba's runtime, for a long loop that allocates nothing: every
    array an inlined helper takes is otherwise counted in and out at each call
    (``NRT_incref``/``NRT_decref``, a call and an atomic add each), which in the step
    march's node loop (:mod:`fpem.engine.march.kernels.step_kernel`) was a fifth of its time.
    The function must allocate no array (its scratch comes from the caller) and may call
    compiled functions that do."""
    return _jit(fn, _nrt=False) if NO_REFCOUNTS else _jit(fn)


#: The line :func:`compile_notice` prints: the kernels compile on a first run (measured
#: 15.6 s for ``fpem steady``, 18.7 s CPU on a loaded 2-core machine) and load from the
#: disk cache after.
COMPILE_NOTICE = "fpem: compiling the engine kernels (first run only, 15-20 s) ..."


class _CompileNotice(numba.core.event.Listener):
    """Prints :data:`COMPILE_NOTICE` once, at the first real compilation of an fpem kernel.

    numba sends ``numba:compile`` only when it compiles: a kernel found in the disk cache
    is loaded without the event (``Dispatcher.compile``), so the line appears exactly when
    the cache is cold (first run, a new numba, changed sources) and never otherwise.
    """

    def __init__(self, stream):
        self.stream, self.said = stream, False

    def on_start(self, event):
        disp = (event.data or {}).get("dispatcher")
        module = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
        if not self.said and module.startswith("fpem."):
            self.said = True
            print(COMPILE_NOTICE, file=self.stream, flush=True)

    def on_end(self, event):
        pass


class compile_notice:
    """``with compile_notice(sys.stderr): ...``: :data:`COMPILE_NOTICE` on ``stream`` when
    fpem's kernels compile inside the block (the command line wraps every command)."""

    def __init__(self, stream):
        self.listener = _CompileNotice(stream)

    def __enter__(self):
        numba.core.event.register("numba:compile", self.listener)
        return self.listener

    def __exit__(self, *exc):
        numba.core.event.unregister("numba:compile", self.listener)
        return False


# --------------------------------------------------------------------------- sin, cos

_INV_PIO2 = 6.36619772367581382433e-01      # 2/pi
_PIO2_1 = 1.57079632673412561417e+00        # first 33 bits of pi/2
_PIO2_2 = 6.07710050630396597660e-11        # next 33 bits
_PIO2_3 = 2.02226624871116645580e-21        # next 33 bits
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, \
    -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, \
    1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, \
    2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, \
    -1.13596475577881948265e-11
#: Largest |angle| (rad) of the vectorized reduction: n * _PIO2_1 stays exact below 2^19 pi/2.
LIMIT = 8.0e5


@numba.njit(inline="always")
def _sincos(x):
    """``(sin x, cos x)`` within 1 ulp of libm for ``|x| <= LIMIT``, branch-free."""
    fn = math.floor(x * _INV_PIO2 + 0.5)
    r = ((x - fn * _PIO2_1) - fn * _PIO2_2) - fn * _PIO2_3
    q = np.int64(fn)
    z = r * r
    s = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz)
             + z * (z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))))
    if q & 1:
        s, c = c, -s
    if q & 2:
        s, c = -s, -c
    return s, c


@numba.njit(inline="always")
def _sincos_view(x, m, ct, st):
    """sin and cos of ``x[:m]`` (a block's view) into ``st``, ``ct``."""
    big = 0
    for i in range(m):
        xi = x[i]
        s, c = _sincos(xi)
        st[i] = s
        ct[i] = c
        big += not (abs(xi) <= LIMIT)
    if big:                       # rare: very large angles (and NaN) through libm
        for i in range(m):
            xi = x[i]
            if not (abs(xi) <= LIMIT):
                st[i] = math.sin(xi)
                ct[i] = math.cos(xi)


@numba.njit(inline="always")
def _sincos_block(theta, start, m, ct, st):
    _sincos_view(theta[start:start + m], m, ct, st)


@_jit
def sincos(x, c, s):
    """``cos`` and ``sin`` of a flat array (the kernels' own), written into ``c`` and ``s``."""
    n = x.size
    ct, st = np.empty(BLOCK), np.empty(BLOCK)
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        _sincos_block(x, start, m, ct, st)
        for i in range(m):
            c[start + i] = ct[i]
            s[start + i] = st[i]


# --------------------------------------------------------------------------- ratios

# columns of the group table G, shape (n_groups, _NCOL + n_cylinders); per-group values,
# masses summed over the group; FORCE_SHIFT the group's summed gravity force shift and
# GRAVITY_COS/SIN the gravity torque's coefficients (tables.Gravity; 0 without gravity);
# the last columns are the incidence (1 when a cylinder belongs to the group), as
# tables.Groups.incidence.T
R_COS, R_SIN, LENGTH_SQ, OFFSET, COM, COM_REST, PISTON_MASS, ROD_MASS, ROD_INERTIA, \
    CRANK_INERTIA, FORCE_SHIFT, GRAVITY_COS, GRAVITY_SIN = range(13)
NCOL = 13


@numba.njit(inline="always")
def _ratios_from(ct, st, rcp, rsp, k, kr, u, c, inv_c):
    """tables.ratios for one state and one group with ``u``, ``c`` and ``1/c`` given (by
    :func:`_ratios`, or an earlier pass of the reactions): the same expressions for the
    rest, in the same order."""
    rca = ct * rcp - st * rsp
    rsa = st * rcp + ct * rsp
    p1 = -rca * inv_c
    c1 = -u * p1
    c2 = -(rca * rca + u * rsa + c1 * c1) * inv_c
    p2 = (rsa - p1 * c1) * inv_c
    s1 = c1 - rsa
    s2 = c2 - rca
    gx1 = k * c1 - rsa
    gx2 = k * c2 - rca
    gy1 = kr * rca
    gy2 = -kr * rsa
    return s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c


@numba.njit(inline="always")
def _ratios(ct, st, rcp, rsp, l2, e, k, kr):
    """tables.ratios for one state and one group (same expressions, same order)."""
    rsa = st * rcp + ct * rsp
    u = e - rsa
    c = math.sqrt(l2 - u * u)
    return _ratios_from(ct, st, rcp, rsp, k, kr, u, c, 1.0 / c)


@numba.njit(inline="always")
def _block_sums(theta, forces, G, start, m, ct, st, js, hs, wk, fg):
    """sin/cos, then ``sum_g J_g``, ``sum_g J'_g/2`` and ``sum_g s'_g F_g`` for one block."""
    _sincos_block(theta, start, m, ct, st)
    ncyl = forces.shape[1]
    for i in range(m):
        js[i] = 0.0
        hs[i] = 0.0
        wk[i] = 0.0
    for g in range(G.shape[0]):
        shift = G[g, FORCE_SHIFT]            # gravity (0.0 without: the same sums)
        for i in range(m):
            fg[i] = shift
        for b in range(ncyl):
            if G[g, NCOL + b] != 0.0:
                for i in range(m):
                    fg[i] += forces[start + i, b]
        rcp, rsp, l2, e = G[g, R_COS], G[g, R_SIN], G[g, LENGTH_SQ], G[g, OFFSET]
        k, kr = G[g, COM], G[g, COM_REST]
        mp, mr, ir = G[g, PISTON_MASS], G[g, ROD_MASS], G[g, ROD_INERTIA]
        for i in range(m):
            s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = _ratios(
                ct[i], st[i], rcp, rsp, l2, e, k, kr)
            js[i] += mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1) + ir * p1 * p1
            hs[i] += mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2
            wk[i] += s1 * fg[i]


# --------------------------------------------------------------------------- kernels

@_jit
def acceleration(theta, omega, tau, forces, G, out):
    """Crank acceleration, rad/s^2, of ``size`` states (flat arrays; forces (size, n))."""
    n = theta.size
    ct, st, js, hs = np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK)
    wk, fg = np.empty(BLOCK), np.empty(BLOCK)
    inertia = G[0, CRANK_INERTIA]
    tc, ts = G[0, GRAVITY_COS], G[0, GRAVITY_SIN]
    grav = tc != 0.0 or ts != 0.0
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        _block_sums(theta, forces, G, start, m, ct, st, js, hs, wk, fg)
        if grav:
            for i in range(m):
                w = omega[start + i]
                out[start + i] = (tau[start + i] + (tc * ct[i] + ts * st[i]) - wk[i]
                                  - hs[i] * w * w) / (inertia + js[i])
        else:
            for i in range(m):
                w = omega[start + i]
                out[start + i] = (tau[start + i] - wk[i] - hs[i] * w * w) / (inertia + js[i])


@_jit
def acceleration_one(theta, omega, tau, forces, G):
    """Crank acceleration of one state, rad/s^2; ``forces`` an array or a tuple of floats."""
    s0, c0 = _sincos(theta)
    if not (abs(theta) <= LIMIT):
        s0, c0 = math.sin(theta), math.cos(theta)
    js = 0.0
    hs = 0.0
    wk = 0.0
    tc, ts = G[0, GRAVITY_COS], G[0, GRAVITY_SIN]
    if tc != 0.0 or ts != 0.0:
        tau = tau + (tc * c0 + ts * s0)
    for g in range(G.shape[0]):
        fg = G[g, FORCE_SHIFT]
        for b in range(len(forces)):
            fg += G[g, NCOL + b] * forces[b]
        s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = _ratios(
            c0, s0, G[g, R_COS], G[g, R_SIN], G[g, LENGTH_SQ], G[g, OFFSET], G[g, COM],
            G[g, COM_REST])
        mp, mr, ir = G[g, PISTON_MASS], G[g, ROD_MASS], G[g, ROD_INERTIA]
        js += mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1) + ir * p1 * p1
        hs += mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2
        wk += s1 * fg
    return (tau - wk - hs * omega * omega) / (G[0, CRANK_INERTIA] + js)


@_jit
def inertia_terms(theta, G, index, j, half_dj, s1_cyl):
    """``J`` and ``J'/2`` (size,) and each cylinder's ``s'`` (size, n) at flat angles."""
    n = theta.size
    ng = G.shape[0]
    ncyl = index.size
    ct, st = np.empty(BLOCK), np.empty(BLOCK)
    s1g = np.empty((ng, BLOCK))
    inertia = G[0, CRANK_INERTIA]
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        _sincos_block(theta, start, m, ct, st)
        for i in range(m):
            j[start + i] = 0.0
            half_dj[start + i] = 0.0
        for g in range(ng):
            rcp, rsp, l2, e = G[g, R_COS], G[g, R_SIN], G[g, LENGTH_SQ], G[g, OFFSET]
            k, kr = G[g, COM], G[g, COM_REST]
            mp, mr, ir = G[g, PISTON_MASS], G[g, ROD_MASS], G[g, ROD_INERTIA]
            for i in range(m):
                s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = _ratios(
                    ct[i], st[i], rcp, rsp, l2, e, k, kr)
                j[start + i] += mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1) + ir * p1 * p1
                half_dj[start + i] += mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2
                s1g[g, i] = s1
        for i in range(m):
            j[start + i] = inertia + j[start + i]
            for b in range(ncyl):
                s1_cyl[start + i, b] = s1g[index[b], i]


@numba.njit(inline="always")
def _reaction_sums(th, fb, G, m, ct, st, js, hs, wk, fg, ft, ub, cb_, ib):
    """:func:`_block_sums` on a block's views ``th`` (m,), ``fb`` (m, n), keeping the forces
    transposed in ``ft`` (n, BLOCK) and each group's ``u``, ``c``, ``1/c`` in ``ub``,
    ``cb_``, ``ib`` (n_groups, BLOCK)."""
    ncyl = fb.shape[1]
    _sincos_view(th, m, ct, st)
    for i in range(m):
        for b in range(ncyl):
            ft[b, i] = fb[i, b]
    for i in range(m):
        js[i] = 0.0
        hs[i] = 0.0
        wk[i] = 0.0
    for g in range(G.shape[0]):
        shift = G[g, FORCE_SHIFT]
        for i in range(m):
            fg[i] = shift
        for b in range(ncyl):
            if G[g, NCOL + b] != 0.0:
                fr = ft[b]
                for i in range(m):
                    fg[i] += fr[i]
        rcp, rsp, l2, e = G[g, R_COS], G[g, R_SIN], G[g, LENGTH_SQ], G[g, OFFSET]
        k, kr = G[g, COM], G[g, COM_REST]
        mp, mr, ir = G[g, PISTON_MASS], G[g, ROD_MASS], G[g, ROD_INERTIA]
        ug, cg, ig = ub[g], cb_[g], ib[g]
        for i in range(m):
            s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = _ratios(
                ct[i], st[i], rcp, rsp, l2, e, k, kr)
            ug[i] = u
            cg[i] = c
            ig[i] = inv_c
            js[i] += mp * s1 * s1 + mr * (gx1 * gx1 + gy1 * gy1) + ir * p1 * p1
            hs[i] += mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2
            wk[i] += s1 * fg[i]


@numba.njit(inline="always")
def _group_parts(G, U, g, m, ct, st, alpha, w2, ug, cg, ig, gbuf):
    """Group ``g``'s inertial parts of the reactions (cylinders of a group share them) into
    ``gbuf`` (8, BLOCK): rx0, ry0, m_r a_x, m_r a_y, u/c, -l/c, (c rx0 + u ry0)/l and the
    rod's m_r |a_CoM|."""
    rcp, rsp = G[g, R_COS], G[g, R_SIN]
    k, kr = G[g, COM], G[g, COM_REST]
    mp, mr, ir, length = U[g, 0], U[g, 1], U[g, 2], U[g, 3]
    for i in range(m):
        s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = _ratios_from(
            ct[i], st[i], rcp, rsp, k, kr, ug[i], cg[i], ig[i])
        a = alpha[i]
        ww = w2[i]
        axx = gx1 * a + gx2 * ww
        ayy = gy1 * a + gy2 * ww
        rx0 = mp * (s1 * a + s2 * ww)
        ry0 = (u * rx0 - ir * (p1 * a + p2 * ww) - k * mr * (c * ayy - u * axx)) * inv_c
        gbuf[0, i] = rx0
        gbuf[1, i] = ry0
        gbuf[2, i] = mr * axx
        gbuf[3, i] = mr * ayy
        gbuf[4, i] = u * inv_c
        gbuf[5, i] = -length * inv_c            # axial: tension > 0
        gbuf[6, i] = (c * rx0 + u * ry0) / length
        gbuf[7, i] = mr * math.sqrt(axx * axx + ayy * ayy)


@numba.njit(inline="always")
def _cylinder_outputs(m, f, gbuf, cb, sb, rx, ry, cx, cy, sd, te, ax, bx, by):
    """One cylinder's outputs of a block from its group's parts and its force ``f``; its
    crank-pin force rotated by the bank (cos ``cb``, sin ``sb``) added to ``bx``, ``by``.
    Loops of at most three output rows, which the compiler vectorizes."""
    g0, g1, g2, g3 = gbuf[0], gbuf[1], gbuf[2], gbuf[3]
    g4, g5, g6, g7 = gbuf[4], gbuf[5], gbuf[6], gbuf[7]
    for i in range(m):
        x = g0[i] + f[i]
        y = g4[i] * f[i] + g1[i]
        rx[i] = x
        ry[i] = y
        sd[i] = -y
    for i in range(m):
        cx[i] = g2[i] + rx[i]
        cy[i] = g3[i] + ry[i]
    for i in range(m):
        te[i] = g7[i]
        ax[i] = g5[i] * f[i] - g6[i]
    for i in range(m):
        x = cx[i]
        y = cy[i]
        bx[i] += cb * x - sb * y
        by[i] += sb * x + cb * y


@numba.njit(inline="always")
def _cylinder_gravity(m, gbuf, gx, gy, mp, mr, k, cb, sb, rx, ry, cx, cy, sd, ax, bx, by):
    """The weights' part of one cylinder's outputs (``gx``, ``gy``: gravity along and
    across its axis): every Newton equation with ``a - g`` for ``a`` (the piston's, the
    rod's), the rod's moment equation unchanged; added to what :func:`_cylinder_outputs`
    wrote, its crank-pin part rotated into ``bx``, ``by``."""
    g4, g5 = gbuf[4], gbuf[5]
    drx = -mp * gx
    for i in range(m):
        dry = -(mp + k * mr) * gx * g4[i] + k * mr * gy
        rx[i] += drx
        ry[i] += dry
        sd[i] -= dry + mp * gy
        dcx = drx - mr * gx
        dcy = dry - mr * gy
        cx[i] += dcx
        cy[i] += dcy
        ax[i] += (drx + g4[i] * dry) / g5[i]     # -(c drx + u dry)/l
        bx[i] += cb * dcx - sb * dcy
        by[i] += sb * dcx + cb * dcy


@_jit
def reactions(theta, omega, tau, forces, G, U, index, bank, m_c, grav, weight, grav_on,
              pin, cpin, side, tension, axial, bearing, alpha_out):
    """Joint reactions of ``size`` states (closed_form.joint_reactions, state-major outputs).

    ``U`` (n_groups, 4): one cylinder's piston mass, rod mass and rod inertia, and the rod
    length; ``bank`` (2, n): cos and sin of each bank angle; ``m_c`` the crank's mass times
    its CoM radius.  ``grav`` (2, n): gravity along and across each cylinder's axis;
    ``weight`` (2,): the crank's weight, world; ``grav_on``: whether there is gravity
    (``m_c`` (2,) is the crank's mass moment, crank frame).  Outputs in (component, cylinder, state) layout, the long axis innermost:
    pin, cpin (2, n, size), side, tension, axial (n, size), bearing (2, size), alpha_out
    (size,).

    Per block of states: the sums of the crank acceleration (:func:`_reaction_sums`), the
    acceleration, then per group its inertial parts (:func:`_group_parts`) and per cylinder
    the outputs (:func:`_cylinder_outputs`).  Every loop indexes block views from 0 and
    writes few rows, so that the compiler vectorizes it (a loop over ``start + i``, or
    storing nine rows at once, stays scalar).
    """
    n = theta.size
    ncyl = index.size
    ng = G.shape[0]
    ct, st, js, hs = np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK)
    wk, fg, alpha, w2 = np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK)
    gbuf, ft = np.empty((8, BLOCK)), np.empty((ncyl, BLOCK))
    bx, by = np.empty(BLOCK), np.empty(BLOCK)
    ub, cb_, ib = np.empty((ng, BLOCK)), np.empty((ng, BLOCK)), np.empty((ng, BLOCK))
    inertia = G[0, CRANK_INERTIA]
    tc, ts = G[0, GRAVITY_COS], G[0, GRAVITY_SIN]
    mcx, mcy = m_c[0], m_c[1]
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        stop = start + m
        _reaction_sums(theta[start:stop], forces[start:stop], G, m, ct, st, js, hs, wk, fg,
                       ft, ub, cb_, ib)
        om, ta, ao = omega[start:stop], tau[start:stop], alpha_out[start:stop]
        for i in range(m):
            w = om[i]
            ww = w * w
            if grav_on:
                a = (ta[i] + (tc * ct[i] + ts * st[i]) - wk[i] - hs[i] * ww) / (inertia + js[i])
            else:
                a = (ta[i] - wk[i] - hs[i] * ww) / (inertia + js[i])
            alpha[i] = a
            w2[i] = ww
            ao[i] = a
            bx[i] = 0.0
            by[i] = 0.0
        for g in range(ng):
            _group_parts(G, U, g, m, ct, st, alpha, w2, ub[g], cb_[g], ib[g], gbuf)
            for b in range(ncyl):
                if index[b] == g:
                    _cylinder_outputs(
                        m, ft[b], gbuf, bank[0, b], bank[1, b],
                        pin[0, b, start:stop], pin[1, b, start:stop],
                        cpin[0, b, start:stop], cpin[1, b, start:stop],
                        side[b, start:stop], tension[b, start:stop], axial[b, start:stop],
                        bx, by)
                    if grav_on:
                        _cylinder_gravity(
                            m, gbuf, grav[0, b], grav[1, b], U[g, 0], U[g, 1], G[g, COM],
                            bank[0, b], bank[1, b],
                            pin[0, b, start:stop], pin[1, b, start:stop],
                            cpin[0, b, start:stop], cpin[1, b, start:stop],
                            side[b, start:stop], axial[b, start:stop], bx, by)
        if mcx != 0.0 or mcy != 0.0:       # crank CoM off the axis: m_c (a of R(theta) com)
            for i in range(m):
                a = alpha[i]
                ww = w2[i]
                px = mcx * ct[i] - mcy * st[i]          # R(theta) (m c), world
                py = mcx * st[i] + mcy * ct[i]
                bx[i] += -a * py - ww * px
                by[i] += a * px - ww * py
        if grav_on:                        # the crank's own weight
            for i in range(m):
                bx[i] -= weight[0]
                by[i] -= weight[1]
        b0, b1 = bearing[0, start:stop], bearing[1, start:stop]
        for i in range(m):
            b0[i] = bx[i]
            b1[i] = by[i]


@_jit
def cylinder_ratios(theta, C, phase, out):
    """tables.ratios per cylinder at flat angles, plus cos and sin of the pin angle.

    ``C`` is a group table with one row per cylinder; ``phase`` (n,) each cylinder's
    ``throw - bank``.  ``out`` (13, size, n): s', s'', phi', phi'', Gx', Gx'', Gy', Gy'',
    u, c, 1/c, cos a, sin a.
    """
    n = theta.size
    ncyl = C.shape[0]
    ct, st = np.empty(BLOCK), np.empty(BLOCK)
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        _sincos_block(theta, start, m, ct, st)
        for i in range(m):
            q = start + i
            for b in range(ncyl):
                r = _ratios(ct[i], st[i], C[b, R_COS], C[b, R_SIN], C[b, LENGTH_SQ],
                            C[b, OFFSET], C[b, COM], C[b, COM_REST])
                for kk in range(11):
                    out[kk, q, b] = r[kk]
                sa, ca = _sincos(theta[q] + phase[b])
                if not (abs(theta[q] + phase[b]) <= LIMIT):
                    sa, ca = math.sin(theta[q] + phase[b]), math.cos(theta[q] + phase[b])
                out[11, q, b] = ca
                out[12, q, b] = sa


# --------------------------------------------------------------------------- quadrature

@_jit
def cumint_rows(f, h, out):
    """Fourth-order cumulative integral along the last axis of ``f`` (rows, m + 1 >= 4).

    The rule of ``fpem.engine.march.crank_grid.cumint`` in its order of operations (interior
    ``13 (f_k + f_k+1) - (f_k-1 + f_k+2)``, one-sided ends ``9, 19, -5, 1``, a running
    sum, then ``* h / 24``), so the results are the same numbers.
    """
    m = f.shape[1] - 1
    scale = h / 24.0
    for r in range(f.shape[0]):
        acc = 0.0
        out[r, 0] = 0.0
        for k in range(1, m + 1):
            if k == 1:
                inc = 9.0 * f[r, 0] + 19.0 * f[r, 1] - 5.0 * f[r, 2] + f[r, 3]
            elif k == m:
                inc = f[r, m - 3] - 5.0 * f[r, m - 2] + 19.0 * f[r, m - 1] + 9.0 * f[r, m]
            else:
                inc = 13.0 * (f[r, k - 1] + f[r, k]) - (f[r, k - 2] + f[r, k + 1])
            acc += inc
            out[r, k] = acc
        for k in range(m + 1):
            out[r, k] *= scale
