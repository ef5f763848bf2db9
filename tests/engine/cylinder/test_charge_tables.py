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
from fpem.engine.march.integrator import simulate_engine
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
    """A crank-inertia variant on the shared tables and the default start kept for the base
    against the same run after both stores are emptied (everything built again, by the same
    code): the same arrays bit for bit."""
    thr = ThrottleProfile.square_wave(12.8, 18.3, 0.4, 0.6)
    inputs = EngineInputs(throttle=thr)
    simulate_engine(base, inputs, 0.05)                  # the base fills the stores
    variant = base.with_changes(crankshaft={"inertia": 0.11})
    builds = charge_tables.stats()["builds"]
    shared = simulate_engine(variant, inputs, 0.6)
    assert charge_tables.stats()["builds"] == builds     # nothing was built for it
    charge_tables.clear()
    steady._STARTS.clear()
    fresh = simulate_engine(variant, inputs, 0.6)
    assert charge_tables.stats()["builds"] > builds
    for name in ("time", "speed", "manifold_pressure", "cylinder_pressure", "cycle_imep"):
        np.testing.assert_array_equal(getattr(shared, name), getattr(fresh, name), name)


@pytest.mark.slow
def test_every_number_of_the_file_that_changes_a_table_changes_its_key(base):
    """Each number of thesis_i4's file in turn, scaled by 1.01: where the tables built
    afresh for the variant differ from the base's, the key differs (the key is complete);
    likewise for the mean-value steady state and its key (fpem.engine.operating.steady)."""
    p0 = EngineParams.from_engine(base)
    work0, heat0 = p0.charge._build_work_grid()[1], p0.charge._build_heat_table()[1]
    inputs = EngineInputs(throttle=15.0)
    ss0 = steady.steady_state(p0, inputs)
    tried = changed = 0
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
    assert tried >= 60 and changed >= 10        # the file's numbers were really tried
