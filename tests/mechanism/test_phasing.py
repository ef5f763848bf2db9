"""fpem.mechanism.phasing: TDCs, firing angles and the firing table users read."""

from __future__ import annotations

import fpem
import pytest

from fpem.mechanism.phasing import describe_firing, firing_table
from shipped_paths import ENGINES_DIR


def _twin(throw_deg: float):
    """A parallel (inline) twin whose second crank pin is ``throw_deg`` ahead of the first."""
    return fpem.engine_from_dict({
        "schema": 1, "name": "twin", "title": "parallel twin", "firing_order": [1, 2],
        "crankshaft": {"radius": 0.035, "inertia": 0.05},
        "rod": {"length": 0.125, "mass": 0.45},
        "piston": {"mass": 0.45, "bore": 0.08},
        "cylinder": [{"throw_deg": 0.0}, {"throw_deg": throw_deg}]})


@pytest.mark.parametrize("throw, intervals", [(90.0, [270.0, 450.0]), (270.0, [90.0, 630.0]),
                                              (-270.0, [270.0, 450.0]), (180.0, [180.0, 540.0]),
                                              (0.0, [360.0, 360.0])])
def test_a_twins_firing_intervals(throw, intervals):
    """Cylinder i reaches TDC where its pin is on its axis, theta = bank - throw: the
    "270 deg twin" (firing 270 deg after cylinder 1) has its second pin 90 deg ahead
    (throw_deg = 90, or -270); throw_deg = 270 fires it 90 deg after (docs)."""
    rows = firing_table(_twin(throw))
    # the angles are sums and differences of degrees converted to radians and back:
    # a few ulp of 720
    assert [r["interval_deg"] for r in rows] == pytest.approx(intervals, abs=1e-9)
    assert sum(r["interval_deg"] for r in rows) == pytest.approx(720.0, abs=1e-9)


def test_the_i4_fires_every_180_deg_in_its_firing_order():
    rows = firing_table(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))
    assert [r["cylinder"] for r in rows] == [1, 3, 4, 2]
    assert [r["firing_deg"] for r in rows] == pytest.approx([0.0, 180.0, 360.0, 540.0],
                                                             abs=1e-9)
    text = describe_firing(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))
    assert "firing order 1-3-4-2; intervals 180 / 180 / 180 / 180 deg CA (even)" in text


def test_an_offset_pin_moves_tdc():
    """single_offset: 1.5 mm pin offset; TDC at asin(e / (l + r)) after theta = 0."""
    import math
    e = fpem.load_engine(ENGINES_DIR / "single_offset.toml")
    row = firing_table(e)[0]
    a = e.arrays
    want = math.degrees(math.asin(float(a.pin_offset[0]) / float(a.rod_length[0] + a.radius)))
    assert want > 0.1 and row["tdc_deg"][0] == pytest.approx(want, abs=1e-12)


def test_firing_angles_are_kept_per_engine_and_each_call_gets_its_own_copy():
    """The angles are computed once per engine (a variant computes its own: its throws
    may differ), and writing into one call's array does not reach the next call's."""
    import numpy as np
    from fpem.mechanism.phasing import _firing_angles, firing_angles
    e = _twin(90.0)
    first = firing_angles(e)
    want = np.array(first)
    np.testing.assert_array_equal(first, _firing_angles(e))
    first[:] = -1.0
    np.testing.assert_array_equal(firing_angles(e), want)
    other = e.with_changes(cylinder=[{"throw_deg": 0.0}, {"throw_deg": 270.0}])
    np.testing.assert_array_equal(firing_angles(other), _firing_angles(other))
    assert not np.array_equal(firing_angles(other), firing_angles(e))
