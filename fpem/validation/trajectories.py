"""Trajectory check family: free spin, zero input and gas-force runs against the references.

Each reference's RK4 trajectory is compared with the tight FPEM integration (DOP853,
rtol = atol = :data:`TIGHT_RTOL`, just above SciPy's floor of 100 machine epsilons) on the
same recorded times; the FPEM's own integration error, estimated against the same run at
ten times that tolerance, is stated beside every figure (about 2e-11 rad over 1 s at
3000 rpm, against 2.6e-10 rad of Pinocchio's RK4: the figure is the reference's).  The
gas-force run compares with the FPEM under the same RK4 on the same steps instead.

Pinocchio's crank-angle tolerance is its stated bound (``ReferenceSpec.theta_abs``);
MuJoCo's soft loops get tolerances derived for every run from the run itself
(:mod:`fpem.validation.trajectory_tolerance`), and so does the fluctuation amplitude of the
free spin for every reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fpem.validation.checks import CheckResult
from fpem.mechanism.forcelaw import ConstantInputs
from fpem.mechanism.closed_form import kinetic_energy, potential_energy
from fpem.mechanism.phasing import FOUR_PI
from fpem.mechanism.simulation import simulate_mechanism, simulate_mechanism_rk4
from fpem.interfaces import Trajectory
from fpem.validation.references import ReferenceSpec
from fpem.validation.sampling import FREE_SPIN_OMEGA, OMEGA_3000_RPM, fluctuation_count
from fpem.validation.state import RunState
from fpem.validation.trajectory_tolerance import DerivedTolerance, derive_tolerance

__all__ = [
    "TrajectoryRecord", "free_spin_checks", "zero_input_checks", "gas_force_checks",
    "fluctuation_amplitudes", "TIGHT_RTOL",
]

#: Tolerance of the tight FPEM baseline (DOP853, rtol = atol): SciPy raises any rtol below
#: 100 eps = 2.2e-14.  At rtol 1e-12 the baseline itself erred by 9e-10 rad over 1 s at
#: 3000 rpm (thesis_i4), more than Pinocchio's own 2.6e-10 rad.
TIGHT_RTOL = 3e-14


# --------------------------------------------------------------------------- results

@dataclass
class TrajectoryRecord:
    """A trajectory kept for the plots (decimated), s, rad, rad/s, m, J."""

    time: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    loop_gap: np.ndarray
    energy: np.ndarray

    @classmethod
    def of(cls, traj, max_points: int = 4000) -> "TrajectoryRecord":
        step = max(1, len(traj.time) // max_points)
        sl = slice(None, None, step)
        return cls(*(np.asarray(getattr(traj, k), float)[sl].copy()
                     for k in ("time", "theta", "omega", "loop_gap", "energy")))


@dataclass(frozen=True)
class _Comparison:
    """A reference trajectory against the FPEM's on the same times (rad, rad/s, m)."""

    trajectory: Trajectory
    fpem: Trajectory
    max_theta_error: float
    max_omega_error: float
    travel: float
    loop_gap: float

    def theta_check(self, name: str, spec: ReferenceSpec, tol: "_Tolerance", setting: str,
                    fpem_error: float) -> CheckResult:
        """The crank-angle check against the tight FPEM with tolerance ``tol.theta``;
        ``fpem_error`` is the baseline's own integration error, rad."""
        return CheckResult.from_errors(
            name, spec.name, self.max_theta_error, self.travel, tol.theta / self.travel,
            "rad", tolerance_reason=tol.theta_reason,
            detail=f"max |theta_ref - theta_fpem| against DOP853 rtol = atol = "
                   f"{TIGHT_RTOL:g}, whose own error is {fpem_error:.1e} rad (against rtol "
                   f"{10 * TIGHT_RTOL:g}); max |d omega| {self.max_omega_error:.3e} rad/s; "
                   f"loop gap <= {self.loop_gap:.2e} m; {setting}",
            extra={"max_omega_error": self.max_omega_error, "max_loop_gap": self.loop_gap,
                   "fpem_integration_error": fpem_error,
                   "wall_time_s_reference": self.trajectory.info.get("wall_time_s"),
                   **tol.extra})


@dataclass(frozen=True)
class _Tolerance:
    """One reference's trajectory tolerances in one run: the crank angle's (``theta``,
    rad, with its reason) and the derived terms (``derived``, None where none were
    needed)."""

    theta: float
    theta_reason: str
    derived: DerivedTolerance | None

    @property
    def extra(self) -> dict:
        return self.derived.extra() if self.derived is not None else {}

    def of(self, measure: str, unit: str = "rad/s") -> tuple[float, str]:
        """The derived tolerance in ``measure`` and its sum as text (0 for the FPEM in a
        reference's place, whose error alone is used)."""
        if self.derived is None:
            return 0.0, "the FPEM in a reference's place: only its error is used"
        t = self.derived.terms[measure]
        return t.tolerance, t.text(unit)


def _tolerance(run: RunState, kind: str, spec: ReferenceSpec, law, omega0: float,
               c: _Comparison, fpem_loose: Trajectory | None = None,
               fpem_half: Trajectory | None = None, measures: dict | None = None
               ) -> _Tolerance:
    """The tolerances of ``spec``'s run ``c``: Pinocchio's stated crank-angle bound, MuJoCo's
    derived from the run (:func:`derive_tolerance`); the derived terms for every reference
    when ``measures`` asks for a further measure."""
    derived = None
    if spec.derived_tolerances and (spec.soft_loops or measures):
        derived = derive_tolerance(run, kind, spec, law, omega0, c.trajectory, c.fpem,
                                   fpem_loose=fpem_loose, fpem_half=fpem_half,
                                   measures=measures)
    if spec.soft_loops and derived is not None:
        return _Tolerance(derived.theta.tolerance,
                          f"{spec.theta_reason}: {derived.theta.text('rad')}", derived)
    return _Tolerance(spec.theta_abs, spec.theta_reason, derived)


# ---------------------------------------------------------------- trajectories
# every run starts at theta = 0; the references record every record_every-th RK4 step
def _record_times(run: RunState, duration: float) -> np.ndarray:
    """The times a reference records in a run of ``duration`` s."""
    sizes = run.sizes
    n_rec = int(round(duration / sizes.dt)) // sizes.record_every
    return np.arange(n_rec + 1) * sizes.dt * sizes.record_every


def _tight(run: RunState, law, omega0: float, times, rtol: float = TIGHT_RTOL) -> Trajectory:
    """The tight FPEM (DOP853, rtol = atol) of ``run.fpem_engine`` from theta = 0 sampled at
    ``times``."""
    return simulate_mechanism(run.fpem_engine, law, 0.0, omega0, float(times[-1]),
                              t_eval=times, rtol=rtol, atol=rtol)


def _loose(run: RunState, law, omega0: float, fp: Trajectory) -> tuple[Trajectory, float]:
    """The tight baseline at 10 x rtol and the baseline's own crank-angle error, rad, their
    difference (an error that scales with rtol to a power alpha with 10^alpha >= 2 makes
    that difference at least the error at rtol)."""
    loose = _tight(run, law, omega0, fp.time, rtol=10 * TIGHT_RTOL)
    return loose, float(np.abs(loose.theta - fp.theta).max())


def _compare(run: RunState, kind: str, spec: ReferenceSpec, law, omega0: float, fp,
             plot: dict, regrid: bool = True) -> _Comparison:
    """Simulate ``spec`` over ``fp``'s times (once per ``kind`` of run: the reference's
    trajectory is cached) and compare with the FPEM trajectory ``fp``.

    The reference's trajectory and crank-angle difference go into ``plot``.  When the
    reference records other times than ``fp``, the tight FPEM is integrated again on
    them (``regrid``), or the comparison raises.
    """
    tr = run.cached((kind, spec.name), lambda: run.ref(spec).simulate(
        law, 0.0, omega0, float(fp.time[-1]), dt=run.sizes.dt,
        record_every=run.sizes.record_every))
    for k in ("time", "theta", "omega"):
        if not np.all(np.isfinite(np.asarray(getattr(tr, k), float))):
            raise ValueError(f"non-finite {k} in the reference trajectory")
    if not _same_grid(tr.time, fp.time):
        if not regrid:
            raise ValueError("the reference recorded other times than "
                             "k * dt * record_every")
        fp = _tight(run, law, omega0, tr.time)
    dtheta = np.abs(tr.theta - fp.theta)
    plot["references"][spec.name] = TrajectoryRecord.of(tr)
    plot["dtheta"][spec.name] = _decimated(tr.time, dtheta)
    gap = float(np.max(np.abs(tr.loop_gap))) if len(tr.loop_gap) else 0.0
    return _Comparison(tr, fp, float(dtheta.max()), float(np.abs(tr.omega - fp.omega).max()),
                       float(fp.theta[-1] - fp.theta[0]), gap)


def fluctuation_amplitudes(fp: Trajectory, omega_ref) -> tuple[float, float]:
    """Peak-to-peak speed fluctuation of the FPEM's run ``fp`` and of ``omega_ref`` (the
    speed a reference recorded at the same times), rad/s.

    Both are detrended by the same line, the FPEM's least-squares line in crank angle, over
    the same window, the FPEM's 720 deg counting window (:func:`fluctuation_count`): then
    ``|A_ref - A_fpem| <= ptp(omega_ref - omega_fpem) <= 2 max|omega_ref - omega_fpem|``.
    """
    _, start, _ = fluctuation_count(fp.theta, fp.omega)
    theta, omega = np.asarray(fp.theta, float), np.asarray(fp.omega, float)
    line = np.polyval(np.polyfit(theta, omega, 1), theta)
    win = (theta >= start) & (theta <= start + FOUR_PI)
    return (float(np.ptp((omega - line)[win])),
            float(np.ptp((np.asarray(omega_ref, float) - line)[win])))


def free_spin_checks(run: RunState) -> None:
    """Thesis Figure 4.3: free spin from theta = 0, omega = 117 rad/s."""
    engine, sizes = run.engine, run.sizes
    e0 = float(kinetic_energy(engine, 0.0, FREE_SPIN_OMEGA))
    torque = 0.01 * e0 / FOUR_PI
    law = ConstantInputs(engine.n_cylinders, torque=torque)
    revs = sizes.free_spin_revolutions
    t0 = time.perf_counter()
    fp = _tight(run, law, FREE_SPIN_OMEGA,
                     _record_times(run, revs * 2 * np.pi / FREE_SPIN_OMEGA))
    loose, own = _loose(run, law, FREE_SPIN_OMEGA, fp)
    count, start, maxima = fluctuation_count(fp.theta, fp.omega)
    amplitude = fluctuation_amplitudes(fp, fp.omega)[0]
    plots = run.result.plots.setdefault("free_spin", {})
    plots.update(fpem=TrajectoryRecord.of(fp), count=count, start=start, maxima=maxima,
                 torque=torque, omega0=FREE_SPIN_OMEGA, references={}, counts={},
                 dtheta={}, amplitude=amplitude)
    run.log(f"free spin FPEM: {count} speed maxima per 4 pi, {amplitude:.4f} rad/s peak to "
            f"peak ({time.perf_counter() - t0:.1f} s)")
    setting = (f"{revs:g} rev from theta = 0, omega = {FREE_SPIN_OMEGA:g} rad/s, constant "
               f"torque {torque:.3g} N m (1 % of the initial kinetic energy per 4 pi)")
    if engine.name == "thesis-i4":
        run.add(CheckResult.from_errors(
            "fluctuation-count-figure-4.3", "thesis-figure-4.3", float(abs(count - 4)),
            4.0, 0.0, "count",
            tolerance_reason="thesis Figure 4.3: four speed fluctuations per 4 pi for the "
                             "inline four (second order); a count is exact; it states the "
                             "fluctuation's order and claims no small error",
            detail=f"FPEM counts {count}; {setting}",
            extra={"fpem_count": count, "published_count": 4}), t0)
    for spec in run.sim_specs:
        def checks_of(spec=spec):
            c = _compare(run, "free-spin", spec, law, FREE_SPIN_OMEGA, fp, plots)
            fpem_run = c.fpem

            def amplitude(traj):     # detrended by the FPEM's line, in its window
                return fluctuation_amplitudes(fpem_run, traj.omega)[1]
            tol = _tolerance(run, "free-spin", spec, law, FREE_SPIN_OMEGA, c,
                             fpem_loose=loose if c.fpem is fp else None,
                             measures={"amplitude": amplitude})
            n_ref, _, _ = fluctuation_count(c.trajectory.theta, c.trajectory.omega)
            plots["counts"][spec.name] = n_ref
            a_fp, a_ref = fluctuation_amplitudes(c.fpem, c.trajectory.omega)
            a_tol, a_text = tol.of("amplitude")
            return [
                c.theta_check("trajectory-free-spin", spec, tol, setting, own),
                CheckResult.from_errors(
                    "fluctuation-amplitude", spec.name, abs(a_ref - a_fp), a_fp,
                    a_tol / a_fp, "rad/s",
                    tolerance_reason=(
                        "peak-to-peak speed over the FPEM's 720 deg window, both detrended "
                        "by the FPEM's line; derived for this run in that measure: "
                        f"{a_text}"),
                    detail=f"reference {a_ref:.6f}, FPEM {a_fp:.6f} rad/s peak to peak "
                           f"(thesis Figure 4.3's fluctuation); {setting}",
                    extra={"reference_amplitude": a_ref, "fpem_amplitude": a_fp,
                           **tol.extra}),
                CheckResult.from_errors(
                    "fluctuation-count", spec.name, float(abs(n_ref - count)),
                    float(max(count, 1)), 0.0, "count", required=False,
                    tolerance_reason="informational: speed maxima per 4 pi counted by the "
                                     "same rule as for the FPEM (a count is exact); no error "
                                     "of 0.1 % changes a count (the sensitivity self-test "
                                     "never saw one), fluctuation-amplitude compares the "
                                     "fluctuation itself",
                    detail=f"reference {n_ref}, FPEM {count}; {setting}",
                    extra={"reference_count": n_ref, "fpem_count": count}),
            ]
        run.guarded("trajectory-free-spin", spec.name, "rad", spec.theta_reason, checks_of)


def zero_input_checks(run: RunState) -> None:
    """1 s at 3000 rpm with no input: crank angle and energy drift."""
    engine, sizes = run.engine, run.sizes
    law = ConstantInputs(engine.n_cylinders)
    T = sizes.zero_input_duration
    t0 = time.perf_counter()
    fp = _tight(run, law, OMEGA_3000_RPM, _record_times(run, T))
    loose, own = _loose(run, law, OMEGA_3000_RPM, fp)
    e0 = float(kinetic_energy(run.fpem_engine, 0.0, OMEGA_3000_RPM)
               + potential_energy(run.fpem_engine, 0.0))      # T + V (V = 0 without gravity)
    fp_drift = float(np.abs(fp.energy - e0).max() / e0)
    plots = run.result.plots.setdefault("zero_input", {})
    plots.update(fpem=TrajectoryRecord.of(fp), references={}, fpem_energy_drift=fp_drift,
                 dtheta={}, fpem_integration_error=own)
    run.log(f"zero input FPEM: relative energy drift {fp_drift:.2e} "
            f"({time.perf_counter() - t0:.1f} s)")
    setting = f"{T:g} s from theta = 0 at 3000 rpm, no torque, no piston force"
    for spec in run.sim_specs:
        def checks_of(spec=spec):
            c = _compare(run, "zero-input", spec, law, OMEGA_3000_RPM, fp, plots)
            tol = _tolerance(run, "zero-input", spec, law, OMEGA_3000_RPM, c,
                             fpem_loose=loose if c.fpem is fp else None)
            energy = np.asarray(c.trajectory.energy, float)
            e_ref0 = float(energy[0])
            drift = float(np.abs(energy - e_ref0).max())
            e_rel_tol = 4.0 * tol.theta / (OMEGA_3000_RPM * T)
            return [
                c.theta_check("trajectory-zero-input", spec, tol, setting, own),
                CheckResult.from_errors(
                    "energy-drift-zero-input", spec.name, drift, e_ref0, e_rel_tol, "J",
                    tolerance_reason=(
                        "follows from the crank-angle tolerance: a speed error growing "
                        "linearly to d omega moves theta by d omega T/2 and the energy "
                        f"by 2 d omega/omega, so |dE|/E <= 4 tol_theta/(omega T) = "
                        f"{e_rel_tol:.2e}"),
                    detail=f"max |E(t) - E(0)| of the reference's own energy (kinetic, plus "
                           f"the weights' potential with gravity); "
                           f"the tight FPEM drifts {fp_drift:.1e} (relative)",
                    extra={"fpem_relative_drift": fp_drift}),
            ]
        run.guarded("trajectory-zero-input", spec.name, "rad", spec.theta_reason, checks_of)


def _rk4(run: RunState, law, dt: float, record_every: int) -> Trajectory:
    """The FPEM of ``run.fpem_engine`` under ``law`` with the references' RK4 at ``dt``."""
    T = run.sizes.gas_duration
    return simulate_mechanism_rk4(run.fpem_engine, law, 0.0, OMEGA_3000_RPM,
                                  int(round(T / run.sizes.dt)) * run.sizes.dt, dt=dt,
                                  record_every=record_every)


def gas_force_checks(run: RunState) -> None:
    """1 s driven by the synthetic gas force against a matching load."""
    engine, sizes = run.engine, run.sizes
    law = run.gas_law
    T = sizes.gas_duration
    t0 = time.perf_counter()
    fp_rk4 = _rk4(run, law, sizes.dt, sizes.record_every)
    # the same at dt/2 on the same record times: the step error of a same-step comparison
    fp_half = _rk4(run, law, sizes.dt / 2, 2 * sizes.record_every)
    run.log(f"gas force FPEM RK4 at dt and dt/2 ({time.perf_counter() - t0:.1f} s)")
    rk4_step = float(np.abs(fp_rk4.theta - fp_half.theta).max())
    fp, rk4_vs_tight = None, float("nan")
    if run.informational:
        # informational (the check compares the same RK4 steps; a self-test rerun skips
        # it); the law's table has kinks, which make DOP853 below 1e-12 cost minutes
        t1 = time.perf_counter()
        fp = _tight(run, law, OMEGA_3000_RPM, fp_rk4.time, rtol=1e-12)
        rk4_vs_tight = float(np.abs(fp_rk4.theta - fp.theta).max())
        run.log(f"gas force FPEM DOP853 ({time.perf_counter() - t1:.1f} s, "
                f"{fp.info.get('evaluations')} evaluations)")
    plots = run.result.plots.setdefault("gas_force", {})
    plots.update(fpem=TrajectoryRecord.of(fp if fp is not None else fp_rk4), references={},
                 load_torque=law.torque, table_error=law.table_error,
                 rk4_vs_tight=rk4_vs_tight, dtheta={})
    run.log(f"gas force: braking load torque {-law.torque:.2f} N m (balances the mean "
            f"indicated torque of the gas force), FPEM RK4 against DOP853 {rk4_vs_tight:.2e} "
            f"rad, RK4 dt against dt/2 {rk4_step:.2e} rad, speed {fp_rk4.omega.min():.0f} to "
            f"{fp_rk4.omega.max():.0f} rad/s")
    setting = (f"{T:g} s from theta = 0 at 3000 rpm, synthetic gas force (tabulated every "
               f"{law.step_deg:g} deg CA) against a braking load torque of "
               f"{-law.torque:.2f} N m, the mean indicated torque")
    omega_max = float(np.abs(fp_rk4.omega).max())
    travel = float(fp_rk4.theta[-1] - fp_rk4.theta[0])
    # Pinocchio's speed tolerance: Bernstein's bound |e'| <= Omega max|e| for an error
    # band-limited to the excitation; the narrowest feature is the gas pulse (Gaussian of
    # width w in crank angle), so Omega = omega_max 2 pi / w.  MuJoCo's is derived.
    om_band = 2 * np.pi / law.pulse_width * omega_max
    bernstein = ("from the crank-angle tolerance: an error band-limited to Omega has "
                 "|e'| <= Omega max|e| (Bernstein); Omega = omega_max x 2 pi / (gas-pulse "
                 f"width {np.degrees(law.pulse_width):.0f} deg) = {om_band:.0f} rad/s")
    for spec in run.sim_specs:
        def checks_of(spec=spec):
            # against the FPEM under the same RK4 on the same steps
            c = _compare(run, "gas-force", spec, law, OMEGA_3000_RPM, fp_rk4, plots,
                         regrid=False)
            tol = _tolerance(run, "gas-force", spec, law, OMEGA_3000_RPM, c,
                             fpem_half=fp_half)
            dth_tight = (float(np.abs(c.trajectory.theta - fp.theta).max())
                         if fp is not None else float("nan"))
            if spec.soft_loops:
                om_tol, om_text = tol.of("omega")
                om_reason = f"derived for this run: {om_text}"
            else:
                om_tol, om_reason = tol.theta * om_band, bernstein
            same_steps = ("; compared with the FPEM under the same RK4 on the same steps" +
                          ("" if spec.soft_loops else ", so RK4's truncation cancels"))
            return [
                CheckResult.from_errors(
                    "trajectory-gas-force", spec.name, c.max_theta_error, travel,
                    tol.theta / travel, "rad",
                    tolerance_reason=tol.theta_reason + same_steps,
                    detail=f"{setting}; against the tight DOP853 FPEM "
                           f"{dth_tight:.2e} rad (FPEM RK4 vs DOP853 "
                           f"{rk4_vs_tight:.2e} rad, RK4 dt vs dt/2 {rk4_step:.2e} rad); "
                           f"loop gap <= {c.loop_gap:.2e} m",
                    extra={"max_theta_error_vs_dop853": dth_tight,
                           "max_loop_gap": c.loop_gap, "fpem_rk4_step_error": rk4_step,
                           "wall_time_s_reference": c.trajectory.info.get("wall_time_s"),
                           **tol.extra}),
                CheckResult.from_errors(
                    "trajectory-gas-force-speed", spec.name, c.max_omega_error,
                    omega_max, om_tol / omega_max, "rad/s", tolerance_reason=om_reason,
                    detail=f"max |omega_ref - omega_fpem|, same RK4 steps; {setting}",
                    extra=tol.extra),
                CheckResult.from_errors(
                    "loop-gap-gas-force", spec.name, c.loop_gap, engine.crankshaft.radius,
                    tol.theta, "m", required=False,
                    tolerance_reason="informational: a gap g shifts the piston by about "
                    "g, i.e. the crank by g/r; tol_theta x r",
                    detail="largest loop-closure gap over the run"),
            ]
        run.guarded("trajectory-gas-force", spec.name, "rad", spec.theta_reason, checks_of)


def _decimated(t, y, max_points: int = 4000):
    """``(t, y)`` thinned to at most about ``max_points`` samples, keeping each block's max."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    step = max(1, len(t) // max_points)
    n = len(t) // step * step
    if step == 1 or n == 0:
        return t.copy(), y.copy()
    return t[:n:step].copy(), y[:n].reshape(-1, step).max(axis=1)


def _same_grid(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=0, atol=1e-12))
