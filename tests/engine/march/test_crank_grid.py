"""fpem.engine.march.crank_grid: the grid's s' is the mechanism's virtual-work ratio and does
not see masses or inertias."""

import numpy as np
import pytest

import fpem
from fpem.engine.march.crank_grid import CrankGrid
from fpem.mechanism.closed_form import control_affine
from shipped_paths import ENGINES_DIR

ENGINES = sorted(p.name for p in ENGINES_DIR.glob("*.toml"))


@pytest.mark.parametrize("name", ENGINES)
def test_ratio_is_the_control_affine_one(name):
    """``s'_b`` from the kinematics against ``-g_b / g_tau`` of the control-affine form
    (the piston force's generalized force per unit crank torque, which the dynamics derive
    from the masses): equal to 1e-14 of the largest |s'| (two routes through a few dozen
    roundings, measured <= 1.3e-15 on the shipped engines; a wrong sign, phase or cylinder
    order fails by order one)."""
    eng = fpem.load_engine(ENGINES_DIR / name)
    grid = CrankGrid(eng, 0.3, 2.0)
    ca = control_affine(eng, grid.theta_cycle, 0.0)
    ref = -ca.g_b / ca.g_tau[:, None]
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(grid.ratio, ref, rtol=0, atol=1e-14 * scale)


def test_ratio_is_the_same_for_mass_and_inertia_variants():
    """A crank-inertia or piston-mass variant has its own inertia on the grid but the very
    bits of the base's s' (what lets it share the march's run tables,
    fpem.engine.march.cycle_forcing)."""
    eng = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    base = CrankGrid(eng, 0.0, 2.0)
    for change in ({"crankshaft": {"inertia": 0.11}},
                   {"piston": {"mass": 0.55}}):
        grid = CrankGrid(eng.with_changes(**change), 0.0, 2.0)
        assert not np.array_equal(grid.inertia, base.inertia)
        np.testing.assert_array_equal(grid.ratio, base.ratio)


def test_kept_ratio_is_the_kinematics_of_its_own_engine():
    """The grids keep s' per mechanism (``crank_grid._piston_ratio``): an inertia variant
    takes the base's, a changed geometry gets its own, each the kinematics' very bits."""
    from fpem.mechanism.closed_form import kinematics
    eng = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    CrankGrid(eng, 0.0, 2.0)
    for change in ({"crankshaft": {"inertia": 0.11}}, {"rod": {"length": 0.15}}):
        variant = eng.with_changes(**change)
        grid = CrankGrid(variant, 0.0, 2.0)
        direct = kinematics(variant, grid.theta_cycle, 1.0).piston_velocity
        np.testing.assert_array_equal(grid.ratio, direct)
