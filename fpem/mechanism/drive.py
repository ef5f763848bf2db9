"""A mechanism driven by force laws the engine file names: the Modelica Standard Library's
``GasForce2`` piston pressure, a load torque quadratic in speed on a load inertia, a
critically damped filter of the torque into the load, from a given angle and speed.

Two optional sections of the engine file (docs/engine_sections.md):

``[gas_force2]``
    The piston pressure of MSL's ``Modelica.Mechanics.MultiBody.Examples.Loops.Utilities.
    GasForce2``: with the normalised position ``x = 1 - (top_position - s) / cylinder_length``
    (``s`` the piston-pin distance from the crank axis, so ``x = 1`` where the flange
    distance ``s_rel`` of the model is 0), the pressure is a quartic in ``x`` on the
    compression branch while the piston moves toward the head and on the expansion branch
    otherwise (MSL: ``v_rel < 0``, the flange distance shrinking), times 1e5 Pa; each branch
    has a second quartic beyond ``x = 0.986061`` (compression) and ``x > 0.933``
    (expansion).  The force ``p pi d^2 / 4`` pushes the piston toward the crank (absolute
    pressure: no crankcase pressure).
``[drive]``
    The share of ``crankshaft.inertia`` that sits behind a torque sensor (``load_inertia``:
    MSL's ``Rotational.Components.Inertia`` rigidly on the crank, which is part of
    everything that turns with it, so ``crankshaft.inertia`` includes it), the load
    torque ``tau = load_torque_nominal (omega / load_speed_nominal)^2`` accelerating it (MSL
    ``QuadraticSpeedDependentTorque``, ``TorqueDirection = true``; negative brakes), the
    initial angle and speed, and optionally an n-th order critically damped filter (MSL
    ``Blocks.Continuous.CriticalDamping``, normalised, steady-state start) of the torque the
    crank passes to the load (MSL ``TorqueSensor`` between them:
    ``J_load alpha - tau``).

The branch of each cylinder changes at its dead centres, which for ``omega > 0`` are fixed
crank angles: :func:`simulate_drive` integrates from one dead centre to the next and stops
each piece at the exact angle (a terminal event of ``solve_ivp``), so no step straddles a
switch.  The stroke must not reach the second quartics (``x`` below 0.933 at top dead
centre): that is checked, since those switches are not events here.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from fpem.definition import Engine, EngineDefinitionError, Key, float_key, register_section
from fpem.mechanism.closed_form import crank_acceleration

__all__ = ["GAS_FORCE2_KEYS", "DRIVE_KEYS", "GasForce2", "DriveLoad", "DriveResult",
           "simulate_drive", "dead_centre_angles", "gas_force2_pressure"]

GAS_FORCE2_KEYS = {
    "cylinder_length": float_key("m, L of GasForce2: x = 1 - (top_position - s)/L",
                                 positive=True, bounds=(1e-4, 10.0)),
    "top_position": float_key("m, piston-pin distance from the crank axis where x = 1",
                              positive=True, bounds=(1e-4, 10.0)),
    "diameter": float_key("m, d of GasForce2; default the piston bore", positive=True,
                          bounds=(1e-4, 10.0)),
}
DRIVE_KEYS = {
    "load_inertia": float_key("kg m^2, the share of crankshaft.inertia behind the torque "
                              "sensor (the filtered torque is load_inertia alpha - tau)",
                              default=0.0, nonnegative=True, bounds=(0.0, 1e8)),
    "load_torque_nominal": float_key("N m, quadratic load torque at load_speed_nominal "
                                     "(accelerating; negative brakes)", default=0.0),
    "load_speed_nominal": float_key("rad/s, speed of load_torque_nominal", default=1.0,
                                    positive=True),
    "initial_angle": float_key("rad, crank angle at t = 0", default=0.0,
                               bounds=(-1e4, 1e4)),
    "initial_speed": float_key("rad/s, crank speed at t = 0 (> 0)", default=10.0,
                               positive=True, bounds=(1e-6, 1e5)),
    "filter_order": Key("int", default=0, doc="order n of the critically damped filter of "
                        "the torque into the load; 0: none", nonnegative=True),
    "filter_cutoff_hz": float_key("Hz, cut-off frequency f of that filter", default=1.0,
                                  positive=True),
    "stop_time": float_key("s, length of the example's run", default=1.0, positive=True,
                           bounds=(1e-6, 1e5)),
    "reference": Key("str", default="", doc="published result of this example: a folder "
                     "of models/published/msl/ (e.g. \"EngineV6\"); empty: none"),
}

#: MSL GasForce2's quartics (highest power first), times 1e5 Pa, and where they switch.
_COMPRESSION = ((177.4132, -287.2189, 151.8252, -24.9973, 2.4),
                (2836360.0, -10569296.0, 14761814.0, -9158505.0, 2129670.0))
_EXPANSION = ((145.930, -131.707, 17.3438, 17.9272, 2.4),
              (-3929704.0, 14748765.0, -20747000.0, 12964477.0, -3036495.0))
_X_COMPRESSION, _X_EXPANSION = 0.986061, 0.933


def gas_force2_pressure(x: float, compressing: bool) -> float:
    """MSL GasForce2's cylinder pressure at normalised position ``x``, Pa."""
    if compressing:
        c = _COMPRESSION[0] if x < _X_COMPRESSION else _COMPRESSION[1]
    else:
        c = _EXPANSION[1] if x > _X_EXPANSION else _EXPANSION[0]
    return 1e5 * ((((c[0] * x + c[1]) * x + c[2]) * x + c[3]) * x + c[4])


def _validate_drive(source: str, values) -> None:
    if values.get("filter_order", 0) > 8:
        raise EngineDefinitionError(source, "drive.filter_order", "at most 8")


def _check_drive(engine: Engine) -> None:
    crank = engine.crankshaft
    share = float(engine.section("drive").get("load_inertia", 0.0))
    if share > crank.inertia_about_com:
        raise EngineDefinitionError(
            engine.source, "drive.load_inertia",
            f"{share:g} kg m^2 is more than crankshaft.inertia about the crank's centre of "
            f"mass, {crank.inertia_about_com:g} kg m^2 (it is a share of it)")


register_section("gas_force2", GAS_FORCE2_KEYS)
register_section("drive", DRIVE_KEYS, _validate_drive, engine_check=_check_drive)


@dataclass(frozen=True)
class GasForce2:
    """``[gas_force2]`` of an engine: the law's parameters, checked against the stroke."""

    cylinder_length: float
    top_position: float
    area: float

    @classmethod
    def from_engine(cls, engine: Engine) -> "GasForce2":
        sec = engine.section("gas_force2")
        if not sec:
            raise EngineDefinitionError(engine.source, "gas_force2", "missing: the drive "
                                        "simulation needs the [gas_force2] section")
        d = sec.get("diameter") or engine.cylinders[0].piston.bore
        law = cls(float(sec["cylinder_length"]), float(sec["top_position"]),
                  math.pi * d * d / 4.0)
        a = engine.arrays
        e2 = a.pin_offset ** 2
        s_tdc = np.sqrt((a.rod_length + a.radius) ** 2 - e2)
        s_bdc = np.sqrt((a.rod_length - a.radius) ** 2 - e2)
        x_tdc, x_bdc = law.x(s_tdc), law.x(s_bdc)
        if np.any(x_tdc >= _X_EXPANSION) or np.any(x_bdc < -1e-12) or np.any(x_tdc > 1.0):
            raise EngineDefinitionError(
                engine.source, "gas_force2.top_position",
                f"the stroke spans x = {float(x_bdc.min()):.4g} .. {float(x_tdc.max()):.4g}; "
                f"it must lie in [0, {_X_EXPANSION}) (the second quartics' switches are not "
                "events of the drive simulation)")
        return law

    def x(self, s):
        """Normalised position of piston-pin distance ``s`` (m)."""
        return 1.0 - (self.top_position - s) / self.cylinder_length


@dataclass(frozen=True)
class DriveLoad:
    """``[drive]`` of an engine (defaults: no load, no filter)."""

    load_inertia: float
    torque_nominal: float
    speed_nominal: float
    initial_angle: float
    initial_speed: float
    filter_order: int
    filter_cutoff_hz: float
    stop_time: float
    reference: str

    @classmethod
    def from_engine(cls, engine: Engine) -> "DriveLoad":
        s = dict(engine.section("drive"))
        for k, spec in DRIVE_KEYS.items():
            s.setdefault(k, spec.default)
        return cls(float(s["load_inertia"]), float(s["load_torque_nominal"]),
                   float(s["load_speed_nominal"]), float(s["initial_angle"]),
                   float(s["initial_speed"]), int(s["filter_order"]),
                   float(s["filter_cutoff_hz"]), float(s["stop_time"]), str(s["reference"]))

    def torque(self, omega: float) -> float:
        """The load's accelerating torque, N m."""
        q = omega / self.speed_nominal
        return self.torque_nominal * q * q

    @property
    def filter_rate(self) -> float:
        """``w = 2 pi f / alpha``, ``alpha = sqrt(2^(1/n) - 1)`` (MSL, normalised), 1/s."""
        n = self.filter_order
        return 2.0 * math.pi * self.filter_cutoff_hz / math.sqrt(2.0 ** (1.0 / n) - 1.0)


@dataclass
class DriveResult:
    """A drive run: ``time`` (m,), ``theta``, ``omega`` (m,), ``filter`` (n, m) the filter
    states ``x[1..n]``, ``sensor_torque`` (m,) the torque into the load, N m; ``info``."""

    time: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    filter: np.ndarray
    sensor_torque: np.ndarray
    info: dict = field(default_factory=dict)


def dead_centre_angles(engine: Engine) -> np.ndarray:
    """Crank angles in [0, 2 pi) of every cylinder's dead centres, sorted, rad.

    Crank and rod in line: top at ``a = asin(e/(l + r))``, bottom at
    ``a = pi + asin(e/(l - r))`` (``a = theta + throw - bank``, ``e`` the pin offset).
    """
    a = engine.arrays
    top = np.arcsin(a.pin_offset / (a.rod_length + a.radius))
    bottom = np.pi + np.arcsin(a.pin_offset / (a.rod_length - a.radius))
    angles = np.mod(np.concatenate([top, bottom]) - np.concatenate([a.pin_phase] * 2),
                    2.0 * np.pi)
    angles[np.isclose(angles, 2.0 * np.pi, rtol=0.0, atol=1e-9)] = 0.0
    angles = np.sort(angles)
    # cylinders that share a dead centre (a V6's pairs): one event
    return angles[np.concatenate([[True], np.diff(angles) > 1e-9])]


def _slider(engine: Engine, theta: float):
    """Per cylinder ``(s, ds/dtheta)`` at ``theta`` (plain floats: the event loop's scalar
    path), from ``u = e - r sin a``, ``c = sqrt(l^2 - u^2)``, ``s = r cos a + c``."""
    a = engine.arrays
    r = a.radius
    for b in range(engine.n_cylinders):
        ang = theta + a.pin_phase[b]
        u = a.pin_offset[b] - r * math.sin(ang)
        c = math.sqrt(a.rod_length[b] ** 2 - u * u)
        yield r * math.cos(ang) + c, -r * math.sin(ang) + u * r * math.cos(ang) / c


def _forces(engine: Engine, law: GasForce2, theta: float, compressing) -> list[float]:
    return [gas_force2_pressure(law.x(s), compressing[b]) * law.area
            for b, (s, _) in enumerate(_slider(engine, theta))]


def _branches(engine: Engine, theta: float) -> list[bool]:
    """Compressing (piston toward the head, ``s' > 0`` at ``omega > 0``) per cylinder."""
    return [ds > 0.0 for _, ds in _slider(engine, theta)]


def simulate_drive(engine: Engine, t_eval, *, method: str = "DOP853", rtol: float = 1e-12,
                   atol: float = 1e-12) -> DriveResult:
    """Integrate ``[gas_force2]`` and ``[drive]`` of ``engine`` from its initial state to
    ``t_eval[-1]``, recording at ``t_eval`` (s, increasing, from 0).

    Parameters
    ----------
    engine : Engine
        With ``[gas_force2]`` (and ``[drive]``, whose defaults are no load and no filter).
    t_eval : array_like
        Record times, s (a time repeated, as at an event row of a published result, gets
        the same value twice).
    method, rtol, atol
        Of ``scipy.integrate.solve_ivp`` on each piece between dead centres.

    Raises
    ------
    RuntimeError
        The integration failed, or the crank stopped turning forward (the branches need
        ``omega > 0``).
    """
    law = GasForce2.from_engine(engine)
    load = DriveLoad.from_engine(engine)
    full = engine           # crankshaft.inertia includes the load inertia
    t_eval = np.asarray(t_eval, dtype=float)
    t_end = float(t_eval[-1])
    n_f = load.filter_order
    w_f = load.filter_rate if n_f else 0.0
    dead = dead_centre_angles(engine)

    def alpha(th, w, branch):
        return crank_acceleration(full, th, w, load.torque(w), _forces(engine, law, th, branch))

    def rhs(t, y, branch):
        th, w = y[0], y[1]
        acc = alpha(th, w, branch)
        out = [w, acc]
        if n_f:
            u = load.load_inertia * acc - load.torque(w)
            out.append((u - y[2]) * w_f)
            out += [(y[1 + i] - y[2 + i]) * w_f for i in range(1, n_f)]
        return out

    th0, w0 = load.initial_angle, load.initial_speed
    y = [th0, w0]
    if n_f:
        u0 = load.load_inertia * alpha(th0, w0, _branches(engine, th0 + 1e-9)) - load.torque(w0)
        y += [u0] * n_f                                # steady-state start: der(x) = 0
    t0, pieces, events, nfev = 0.0, [], 0, 0
    start = _time.perf_counter()
    while t0 < t_end:
        turn = math.floor(y[0] / (2 * math.pi))
        ahead = np.concatenate([dead + k * 2 * math.pi for k in (turn - 1, turn, turn + 1)])
        nxt = float(ahead[ahead > y[0] + 1e-9][0])     # the next dead centre of any cylinder
        branch = _branches(engine, 0.5 * (y[0] + nxt))

        def event(t, yy, branch=None, nxt=nxt):
            return yy[0] - nxt
        event.terminal, event.direction = True, 1
        sol = solve_ivp(rhs, (t0, t_end), y, method=method, rtol=rtol, atol=atol,
                        args=(branch,), events=event, dense_output=True)
        nfev += int(sol.nfev)
        if sol.status < 0:
            raise RuntimeError(f"simulate_drive: {sol.message} at t = {t0:.6g} s")
        if np.any(sol.y[1] <= 0.0):
            raise RuntimeError("simulate_drive: the crank stopped turning forward")
        pieces.append((t0, float(sol.t[-1]), sol.sol))
        y = list(sol.y[:, -1])
        if sol.status == 1:                # at the dead centre: exactly there
            y[0] = nxt
            events += 1
        t0 = float(sol.t[-1])
    wall = _time.perf_counter() - start
    values = np.empty((2 + n_f, t_eval.size))
    k = 0
    for i, t in enumerate(t_eval):
        while k < len(pieces) - 1 and t > pieces[k][1]:
            k += 1
        values[:, i] = pieces[k][2](t)
    theta, omega = values[0], values[1]
    filt = values[2:]
    sensor = np.array([load.load_inertia * alpha(th, w, _branches(engine, th))
                       - load.torque(w) for th, w in zip(theta, omega)]) \
        if load.load_inertia > 0 else np.zeros(theta.size)
    return DriveResult(time=t_eval, theta=theta, omega=omega, filter=filt,
                       sensor_torque=sensor,
                       info=dict(method=method, rtol=rtol, atol=atol, events=events,
                                 evaluations=nfev, wall_time_s=wall, pieces=len(pieces)))
