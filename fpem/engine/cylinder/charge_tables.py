"""The charge model's thermodynamic tables, built once per process for each set of the
values they depend on, and shared by every :class:`fpem.engine.cylinder.charge.ChargeModel`
that needs the same ones.

Two tables cost most of a fresh :class:`fpem.engine.params.EngineParams`' first run (docs/
performance.md, "Where a fresh call goes"):

* the work grid, ``oint (A, B, C, D) dV`` of fired cycles on a 0.5 deg spark grid
  (:meth:`ChargeModel._work_grid`), which reads only the cylinder-pressure model
  (geometry, valve events, Wiebe burn, polytropes, exhaust pressure);
* the heat-release table, ``eta_hr`` by Woschni's integral on a grid over IVC pressure,
  speed and spark (:meth:`ChargeModel._heat_table`), which reads the pressure model, the
  heat-transfer and residual-gas settings, and the steady charge of the intake (the
  volumetric-efficiency fit, ``R`` and ``T_man``).

Neither sees a mass, an inertia, the friction, the load, the fuel film or the throttle, so
an engine variant that changes only those (a crank-inertia or a load variant) finds its
tables here.  The keys are exact: every attribute of the pressure model (all of its state
but the engine object it was read from, whose values the attributes carry), the settings,
and the intake values named above, arrays by dtype, shape and bytes, floats by value.
``tests/engine/cylinder/test_charge_tables.py`` changes every numeric key of an engine
file in turn and checks that each change that changes a table changes its key.

The store keeps the :data:`MAX_ENTRIES` most recently used tables (tens of kB each) and,
apart, the :data:`MAX_SMALL` most recently used work coefficients of single sparks; nothing
writes into a stored table.
"""

from __future__ import annotations

from collections import OrderedDict
import numpy as np

__all__ = ["MAX_ENTRIES", "MAX_SMALL", "frozen", "model_key", "work_key", "heat_key", "shared",
           "lookup_value", "clear", "stats"]

#: tables kept (the least recently used one goes first): the work grids and heat tables
MAX_ENTRIES = 64
#: small entries kept (the work coefficients of one spark, 32 numbers each), apart from the
#: tables so that many sparks cannot push a table out
MAX_SMALL = 1024

#: attributes of the pressure model left out of its key: the engine it was read from (its
#: values that the model uses are in the other attributes) and the scalar fast path's
#: tuple (the same numbers as the arrays it was made from)
_MODEL_SKIP = ("engine", "_scalar")

_STORES: "dict[bool, OrderedDict[tuple, object]]" = {False: OrderedDict(), True: OrderedDict()}
_STATS = {"hits": 0, "builds": 0}


def frozen(value):
    """``value`` as a hashable, exact key part."""
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (int, np.integer, bool, np.bool_)):
        return int(value)
    if isinstance(value, (tuple, list)):
        if all(type(v) is float for v in value):
            return tuple(value)              # (the same key, without a call a number)
        return tuple(frozen(v) for v in value)
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, dict):
        return tuple(sorted((k, frozen(v)) for k, v in value.items()))
    if hasattr(value, "__dataclass_fields__"):
        return (type(value).__name__,) + tuple(
            frozen(getattr(value, name)) for name in value.__dataclass_fields__)
    raise TypeError(f"no table key for {type(value).__name__}")


def model_key(model) -> tuple:
    """Every attribute of a :class:`fpem.engine.cylinder.combustion.CylinderPressureModel`
    that its methods read, exactly (the combustion parameters among them)."""
    return tuple((name, frozen(v)) for name, v in sorted(vars(model).items())
                 if name not in _MODEL_SKIP)


def work_key(charge, model_part=None) -> tuple:
    """Key of the work grid of a ChargeModel: the pressure model alone (``model_part``:
    its :func:`model_key`, if known)."""
    return ("work grid", model_key(charge.model) if model_part is None else model_part)


def heat_key(charge, model_part=None) -> tuple:
    """Key of the heat-release table: the pressure model, the settings, and what the steady
    charge reads of the intake (``eta_v`` fit, ``R``, ``T_man``)."""
    ia = charge.intake
    return ("heat table", model_key(charge.model) if model_part is None else model_part,
            frozen(charge.settings),
            frozen(tuple(ia.volumetric_efficiency)), float(ia.gas_constant),
            float(ia.manifold_temperature))


def shared(key: tuple, build, small: bool = False):
    """The stored value for ``key``, or ``build()`` stored under it (``small``: in the
    store of small entries)."""
    store = _STORES[small]
    hit = store.get(key)
    if hit is not None:
        store.move_to_end(key)
        _STATS["hits"] += 1
        return hit
    value = build()
    _STATS["builds"] += 1
    store[key] = value
    while len(store) > (MAX_SMALL if small else MAX_ENTRIES):
        store.popitem(last=False)
    return value


def lookup_value(lookup: dict, x, omega, soc, cylinder, shape):
    """A heat-grid table's value (:meth:`fpem.engine.cylinder.charge.ChargeModel.
    heat_release_efficiency`) at IVC pressures ``x`` (Pa), speeds ``omega`` (rad/s), sparks
    ``soc`` (rad) and cylinder indices ``cylinder``, broadcast to ``shape``: linear in ln X
    and ln omega, Catmull-Rom (C1) in the spark, so that the value has a slope in the spark
    at the grid nodes too; the spark axis is padded with its end values, and the 16 corner
    values are gathered in one flat index."""
    vals = []
    for val, (lo, step, n) in zip((np.log(np.asarray(x, dtype=float)),
                                   np.log(np.asarray(omega, dtype=float)),
                                   np.asarray(soc, dtype=float)), lookup["axes"]):
        pos = (np.clip(np.broadcast_to(val, shape), lo, lo + step * (n - 1)) - lo) / step
        k = np.minimum(pos.astype(np.intp), n - 2)
        vals.append((k, pos - k))
    (i, u), (j, v), (k, t) = vals
    nx, nw, ns = lookup["sizes"]
    base = ((cylinder * nx + i) * nw + j) * ns + k
    t2 = t * t
    t3 = t2 * t
    w_s = np.stack([0.5 * (-t3 + 2 * t2 - t), 0.5 * (3 * t3 - 5 * t2 + 2),
                    0.5 * (-3 * t3 + 4 * t2 + t), 0.5 * (t3 - t2)], axis=-1)
    w_xw = np.stack([(1 - u) * (1 - v), (1 - u) * v, u * (1 - v), u * v], axis=-1)
    wts = (w_xw[..., :, None] * w_s[..., None, :]).reshape(shape + (16,))
    return (lookup["flat"][base[..., None] + lookup["offsets"]] * wts).sum(-1)


def clear() -> None:
    """Forget every stored table (tests, and timing a cold build)."""
    for store in _STORES.values():
        store.clear()


def stats() -> dict:
    """``{"hits", "builds", "entries"}`` since the process started (entries: tables and
    small ones)."""
    return dict(_STATS, entries=sum(len(s) for s in _STORES.values()))
