"""The charge model's shared thermodynamic tables (fpem.engine.cylinder.charge_tables): the
vectorised work grid against the exact integrals, exact keys (each change that changes a
table changes its key; a mass, inertia, load or friction change keeps it), and a variant's
run on shared tables against the same run on tables built afresh."""

import copy

import numpy as np
import pytest

import fpem
from fpem.definition import EngineDefinitionError, engine_from_dict
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.cylinder import charge_tables
from fpem.engine.march import cycle_forcing
from fpem.engine.march.crank_grid import CrankGrid
from fpem.engine.march.cycle_forcing import GasForcing
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.march.run_tables import _PROCESS_STORE, build_run_tables, shared_key
from fpem.engine.operating import steady
from fpem.engine.params import EngineParams
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def base():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


def _variant(engine, path, factor=1.01):
    """The engine with the number at ``path`` (keys and list indices into ``to_dict()``)
    scaled by ``factor`` (a zero gets 0.01 * (factor - 1) * 100 added)."""
    data = copy.deepcopy(engine.to_dict())
    node = data
    for k in path[:-1]:
        node = node[k]
    old = node[path[-1]]
    node[path[-1]] = old * factor if old != 0 else (factor - 1.0)
    return engine_from_dict(data, source="variant")


def _numeric_paths(data, prefix=()):
    """Every number of an engine mapping (the first element of each list of numbers)."""
    if isinstance(data, dict):
        for k, v in data.items():
            if k in ("schema", "assumptions"):
                continue
            yield from _numeric_paths(v, prefix + (k,))
    elif isinstance(data, list):
        if data and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in data):
            yield prefix + (0,)
        else:
            for i, v in enumerate(data):
                yield from _numeric_paths(v, prefix + (i,))
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        yield prefix


def test_work_grid_equals_the_exact_integrals_at_each_spark(base):
    """The vectorised grid (node weights, x_b @ weights) against the per-spark trapezoid of
    _work_coefficients at grid sparks: 2e-12 of each coefficient's largest value (sums of
    2881 terms in another order, with the cancellation of the 720 deg cycle; measured
    4e-14)."""
    ch = EngineParams.from_engine(base).charge
    soc, grid, _ = ch._build_work_grid()
    scale = np.abs(grid).max(axis=0)
    for k in (0, 40, 77, 120, 200):
        exact = ch._build_work_coefficients(np.full(ch.n_cylinders, soc[k]), True)
        assert np.all(np.abs(grid[k] - exact) <= 2e-12 * scale), k


UNRELATED = [("crankshaft", "inertia"), ("crankshaft", "mass"), ("rod", "mass"),
             ("piston", "mass"), ("friction", "a0"), ("fuel", "film_fraction"),
             ("load", "torque_points", 0), ("intake", "manifold_volume"),
             ("intake", "throttle_diameter"), ("spark", "advance_deg", 0)]
RELATED = [("crankshaft", "radius"), ("rod", "length"), ("piston", "bore"),
           ("combustion", "ivc_deg"), ("combustion", "burn_duration_deg"),
           ("combustion", "exhaust_pressure"), ("combustion", "polytropic_expansion"),
           ("combustion", "compression_ratio")]
HEAT_ONLY = [("combustion", "woschni_multiplier"), ("combustion", "wall_temperature"),
             ("intake", "ambient_temperature"), ("intake", "volumetric_efficiency", 0)]


@pytest.mark.parametrize("path", UNRELATED, ids=lambda p: ".".join(map(str, p)))
def test_a_variant_that_changes_no_table_input_reuses_the_tables(base, path):
    """Masses, inertias, friction, fuel film, load, throttle and spark map read no table:
    same keys, the same table objects, no build."""
    ch0 = EngineParams.from_engine(base).charge
    work0, heat0 = ch0._work_grid, ch0._heat_arrays
    builds = charge_tables.stats()["builds"]
    ch = EngineParams.from_engine(_variant(base, path)).charge
    assert ch._table_keys == ch0._table_keys
    assert ch._work_grid is work0 and ch._heat_arrays is heat0
    assert charge_tables.stats()["builds"] == builds


@pytest.mark.parametrize("path", RELATED + HEAT_ONLY, ids=lambda p: ".".join(map(str, p)))
def test_a_change_of_a_table_input_rebuilds(base, path):
    """Geometry and [combustion] change both keys, the heat-transfer settings and the
    intake's steady charge only the heat table's; the rebuilt tables differ."""
    ch0 = EngineParams.from_engine(base).charge
    ch = EngineParams.from_engine(_variant(base, path)).charge
    assert ch._table_keys[1] != ch0._table_keys[1]
    assert not np.array_equal(ch._heat_table[1], ch0._heat_table[1])
    if path in HEAT_ONLY:
        assert ch._table_keys[0] == ch0._table_keys[0]
        assert ch._work_grid is ch0._work_grid
    else:
        assert ch._table_keys[0] != ch0._table_keys[0]
        assert not np.array_equal(ch._work_grid[1], ch0._work_grid[1])


def test_a_fresh_variant_runs_as_on_tables_built_afresh(base):
    """A crank-inertia variant on the shared tables, the run tables and the default start
    kept for the base against the same run after the stores are emptied (everything built
    again, by the same code): the same arrays bit for bit."""
    thr = ThrottleProfile.square_wave(12.8, 18.3, 0.4, 0.6)
    inputs = EngineInputs(throttle=thr)
    simulate_engine(base, inputs, 0.05)                  # the base fills the stores
    variant = base.with_changes(crankshaft={"inertia": 0.11})
    builds = charge_tables.stats()["builds"]
    run_tables = list(_PROCESS_STORE.values())
    shared = simulate_engine(variant, inputs, 0.6)
    assert charge_tables.stats()["builds"] == builds     # nothing was built for it
    # nor run tables: the variant ran on the very objects the base left in the store
    assert all(a is b for a, b in zip(_PROCESS_STORE.values(), run_tables))
    assert len(_PROCESS_STORE) == len(run_tables) > 0
    charge_tables.clear()
    steady._STARTS.clear()
    cycle_forcing.clear_run_tables()
    fresh = simulate_engine(variant, inputs, 0.6)
    assert charge_tables.stats()["builds"] > builds
    assert len(_PROCESS_STORE) == 1        # built afresh
    for name in ("time", "speed", "manifold_pressure", "cylinder_pressure", "cycle_imep"):
        np.testing.assert_array_equal(getattr(shared, name), getattr(fresh, name), name)


@pytest.mark.slow
def test_every_number_of_the_file_that_changes_a_table_changes_its_key(base):
    """Each number of thesis_i4's file in turn, scaled by 1.01: where the tables built
    afresh for the variant differ from the base's, the key differs (the key is complete);
    likewise for the mean-value steady state and its key (fpem.engine.operating.steady) and
    for the march's run tables and their key (fpem.engine.march.run_tables: shape tables,
    work ratios, burn window of the engine file's spark map on the 2 deg grid)."""
    p0 = EngineParams.from_engine(base)
    work0, heat0 = p0.charge._build_work_grid()[1], p0.charge._build_heat_table()[1]
    inputs = EngineInputs(throttle=15.0)
    ss0 = steady.steady_state(p0, inputs)
    run0 = _run_tables(p0)
    tried = changed = run_changed = 0
    for path in _numeric_paths(base.to_dict()):
        try:
            p = EngineParams.from_engine(_variant(base, path))
        except (EngineDefinitionError, ValueError):
            continue                     # the scaled value is not a valid engine
        tried += 1
        ch = p.charge
        if not np.array_equal(ch._build_work_grid()[1], work0):
            changed += 1
            assert ch._table_keys[0] != p0.charge._table_keys[0], path
        if not np.array_equal(ch._build_heat_table()[1], heat0):
            assert ch._table_keys[1] != p0.charge._table_keys[1], path
        try:
            ss = steady.steady_state(p, inputs)
        except ValueError:
            ss = None
        if ss != ss0:
            assert steady.steady_key(p) != steady.steady_key(p0), path
        run = _run_tables(p)
        if not _same(run[1], run0[1]):
            run_changed += 1
            assert run[0] != run0[0], path
    assert tried >= 60 and changed >= 10        # the file's numbers were really tried
    assert run_changed >= changed               # the run tables read the work grid's values


def _run_tables(params):
    """``(key, tables)`` of the march's run tables for ``params`` (the engine's spark, the 2
    deg grid from 0), the tables built afresh, not taken from a store."""
    grid = CrankGrid(params.engine, 0.0, 2.0)
    forcing = GasForcing(params, EngineInputs(throttle=15.0), grid, "conserved",
                         np.array([5.0e4, 0.0, 150.0, 0.0]))
    return shared_key(forcing, grid), build_run_tables(forcing, params, grid)


def _same(a, b) -> bool:
    """Equal values, bit for bit, through dicts, tuples and arrays."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) \
            and all(_same(x, y) for x, y in zip(a, b))
    if a is None or b is None:
        return a is b
    return np.array_equal(np.asarray(a), np.asarray(b))


def test_run_tables_key_tells_variants_apart(base):
    """The run tables' key (the tables a crank-inertia variant shares with its base) is the
    base's for an inertia or mass change and differs where the tables differ: a rod length,
    a burn, a polytrope, a spark of its own, another A/F; the tables are then different
    values (the key is not merely different)."""
    p0 = EngineParams.from_engine(base)
    key0, tab0 = _run_tables(p0)
    for change in ({"crankshaft": {"inertia": 0.11}},
                   {"piston": {"mass": 0.55}}):
        key, tab = _run_tables(EngineParams.from_engine(base.with_changes(**change)))
        assert key == key0 and _same(tab, tab0), change
    # a rod length (s' on the grid and the pressure shapes), a burn and a polytrope (the
    # shapes alone: the same s')
    for change in ({"rod": {"length": 0.1414}}, {"combustion": {"burn_duration_deg": 26.0}},
                   {"combustion": {"polytropic_expansion": 1.31}}):
        key, tab = _run_tables(EngineParams.from_engine(base.with_changes(**change)))
        assert key != key0 and not _same(tab, tab0), change
    grid = CrankGrid(base, 0.0, 2.0)
    x0 = np.array([5.0e4, 0.0, 150.0, 0.0])
    for inputs in (EngineInputs(throttle=15.0, spark_advance_deg=20.0),
                   EngineInputs(throttle=15.0, air_fuel_ratio=13.0)):
        f = GasForcing(p0, inputs, grid, "conserved", x0)
        assert shared_key(f, grid) != key0
        assert not _same(build_run_tables(f, p0, grid), tab0)
