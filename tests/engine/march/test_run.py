"""One run of the whole-engine integrator (fpem.engine.march.run): the segment rows kept on
the run's grid."""

import numpy as np
import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.crank_grid import CrankGrid
from fpem.engine.march.run import Run
from fpem.engine.params import EngineParams

from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def params():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))


def _run(params, grid, min_speed=2.0, realization="b"):
    p = params.with_realization(realization)
    return Run(p, EngineInputs(throttle=15.0), grid, None, 1.0, 1e-7, 40, min_speed)


def test_segment_rows_are_kept_on_the_grid_and_read_only(params):
    """Two runs on one grid share a segment's rows (the same arrays), which are the grid's
    rows, ``J`` and ``J min_speed^2 / 2`` there; another ``min_speed`` or the MVEM's mean
    ``J`` get their own; nothing can write into them."""
    grid = CrankGrid(params.engine, 0.0, 2.0)
    a, b = _run(params, grid), _run(params, grid)
    rows = a.rows(400, 730)
    assert all(x is y for x, y in zip(rows, b.rows(400, 730)))
    j, inertia, e_min = rows
    np.testing.assert_array_equal(j, (400 + np.arange(730)) % grid.n)
    np.testing.assert_array_equal(inertia, grid.inertia[j])
    np.testing.assert_array_equal(e_min, 0.5 * grid.inertia[j] * 2.0 ** 2)
    assert all(not v.flags.writeable for v in rows)
    slow = _run(params, grid, min_speed=5.0).rows(400, 730)
    np.testing.assert_array_equal(slow[2], 0.5 * grid.inertia[j] * 5.0 ** 2)
    mvem = _run(params, grid, realization="mvem").rows(400, 730)
    np.testing.assert_array_equal(mvem[1], np.full(730, params.mean_inertia))

