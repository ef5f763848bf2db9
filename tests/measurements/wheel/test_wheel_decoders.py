"""Both decoders against edges whose true angles are known: a crank that slows to a quarter
of its speed once a revolution (as compression does while cranking), a lost tooth, a stop."""

import math

import numpy as np
import pytest

from fpem.measurements.wheel.controller import decode_controller
from fpem.measurements.wheel.pattern import PRESETS, resolve_wheel
from fpem.measurements.wheel.readers import Capture
from fpem.measurements.wheel.robust import decode_robust


def _trace(amp, revs=12.0, omega=30.0, phase=1.0):
    """theta(t) with d theta / dt = omega (1 + amp sin(theta + phase)), from theta = 0.2."""
    theta = np.linspace(0.2, 0.2 + revs * 2 * math.pi, 40001)
    dtd = 1.0 / (omega * (1.0 + amp * np.sin(theta + phase)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (dtd[1:] + dtd[:-1]) * np.diff(theta))])
    return t, theta


def _capture(t):
    return Capture(time=t, row=np.arange(1, t.size + 1), cam=None, rejected_pulses=0,
                   source="<test>", channel="crank")


def _true_teeth(wheel, t_edge, t, theta):
    """0-based tooth of each edge from the trace (tooth 1 at wheel angle 0 = theta 0)."""
    a = np.degrees(np.interp(t_edge, t, theta)) % 360.0
    teeth = np.asarray(wheel.teeth_deg)
    return np.argmin(np.abs((a[:, None] - teeth[None, :] + 180.0) % 360.0 - 180.0), axis=1)


@pytest.mark.parametrize("name", ["8-1", "36-2-1", "honda-k-12+1", "60-2"])
def test_strong_compression(name):
    """Speed ratio (1 + 0.6) / (1 - 0.6) = 4 within a revolution: the gap ratio leaves the
    window, the controller loses the wheel; the robust decoder assigns every tooth."""
    wheel = PRESETS[name]
    t, theta = _trace(0.6)
    edges = _edges_at(wheel, t, theta)
    truth = _true_teeth(wheel, edges, t, theta)
    robust = decode_robust(_capture(edges), wheel)
    assert np.array_equal(robust.tooth, truth) and robust.errors == []
    # the decoded angle advances exactly as theta does (same wheel, no tooth lost)
    d = np.diff(robust.angle_deg) - np.diff(np.degrees(np.interp(edges, t, theta)))
    assert np.max(np.abs(d)) < 1e-6            # edges placed by interpolation of theta(t)


def _edges_at(wheel, t, theta):
    """Edge times of ``wheel`` (tooth 1 at theta = 0) on the trace."""
    teeth = np.radians(np.asarray(wheel.teeth_deg))
    k0, k1 = 0, int(theta[-1] // (2 * math.pi)) + 1
    ang = (2 * math.pi * np.arange(k0, k1)[:, None] + teeth[None, :]).ravel()
    ang = np.sort(ang[(ang > theta[0]) & (ang < theta[-1])])
    return np.interp(ang, theta, t)


def test_controller_fails_where_the_robust_decoder_holds():
    wheel = PRESETS["8-1"]
    t, theta = _trace(0.6)
    edges = _edges_at(wheel, t, theta)
    ctrl = decode_controller(_capture(edges), wheel)
    # the compression stretches the gap's ratio past 2.5 (or the one before it past 1.25)
    assert ctrl.accepted.mean() < 0.5
    t, theta = _trace(0.05)
    edges = _edges_at(wheel, t, theta)
    ctrl = decode_controller(_capture(edges), wheel)
    truth = _true_teeth(wheel, edges, t, theta)
    ok = ctrl.accepted
    assert ok.mean() > 0.8 and np.array_equal(ctrl.tooth[ok], truth[ok])


def test_lost_tooth_is_a_decode_error_in_both():
    wheel = resolve_wheel("36-2-1")
    t, theta = _trace(0.1)
    edges = _edges_at(wheel, t, theta)
    lost = np.delete(edges, 150)
    ctrl = decode_controller(_capture(lost), wheel)
    assert [e["kind"] for e in ctrl.errors] == ["not enough teeth"]
    robust = decode_robust(_capture(lost), wheel)
    assert [e["kind"] for e in robust.errors] == ["phase jump"]
    # after the lost tooth the robust decoder is back on the true teeth
    truth = _true_teeth(wheel, lost, t, theta)
    assert np.array_equal(robust.tooth[-60:], truth[-60:])


def test_a_stop_drops_the_controllers_sync():
    wheel = PRESETS["60-2"]
    t, theta = _trace(0.05)
    edges = _edges_at(wheel, t, theta)
    edges[300:] += 2.0                         # the engine stands for 2 s
    ctrl = decode_controller(_capture(edges), wheel)
    assert not ctrl.accepted[300] and ctrl.accepted[-1] and ctrl.errors == []


def test_learned_tooth_errors_are_the_wheels():
    """Edges of a 60-2 wheel with known tooth errors at a steady speed: the learning finds
    them, and moving the teeth by them restores the true angles."""
    from fpem.measurements.sensor import Wheel as NMWheel, from_decoded, tooth_edges
    from fpem.measurements.wheel.analysis import learn_tooth_errors
    rng = np.random.default_rng(4)
    position = np.concatenate([[0.0], rng.normal(0.0, 0.3, 57)])    # deg, tooth 1 fixed
    nm = NMWheel(60, 2, 0.0)
    theta = np.linspace(0.0, 20 * 2 * math.pi, 20001)
    t = theta / 150.0                                               # 150 rad/s, steady
    edges = tooth_edges(nm, t, theta, tooth_error_deg=position)
    wheel = resolve_wheel("60-2", tdc_deg=0.0)
    robust = decode_robust(_capture(edges.time), wheel)
    learned = np.asarray(learn_tooth_errors(robust)["error_deg"])
    true_interval = position - np.roll(position, 1)         # interval ending at each tooth
    # 20 revolutions at constant speed: the learning's floor is the edge-time interpolation
    # of the trace (1e-9 s on 70 us intervals) and the renormalisation: 1e-3 deg
    assert np.max(np.abs(learned - true_interval)) < 1e-3
    sync = from_decoded(robust, tooth_error_deg=learned)
    true_theta = np.interp(sync.time, t, theta)
    d = sync.angle - true_theta
    assert np.max(np.abs(d - np.round(d / (4 * math.pi)) * 4 * math.pi)) < 1e-4   # rad
