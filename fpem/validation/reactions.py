"""Joint-reaction check family and the rod-force plot data.

Piston pin, crank pin, side thrust, rod tension, rod axial force and main bearing of
:func:`fpem.mechanism.closed_form.joint_reactions` against each reference.
"""

from __future__ import annotations

import numpy as np

from fpem.validation.checks import CheckResult
from fpem.mechanism.closed_form import joint_reactions
from fpem.validation.pointwise import hard_spec, measured_floor
from fpem.validation.sampling import OMEGA_3000_RPM, sample_states
from fpem.validation.state import RunState

__all__ = [
    "QUANTITIES", "reaction_checks", "rod_force_plot",
]


def _vector_error(ref, fpem_value):
    """Largest error and largest reference magnitude, Euclidean over a trailing (x, y)."""
    ref = np.asarray(ref, float)
    val = np.asarray(fpem_value, float)
    if ref.shape != val.shape:
        raise ValueError(f"reference shape {ref.shape} differs from the FPEM's {val.shape}")
    if ref.ndim >= 1 and ref.shape[-1] == 2 and val.ndim == ref.ndim:
        diff = np.linalg.norm(ref - val, axis=-1)
        mag = np.linalg.norm(ref, axis=-1)
    else:
        diff, mag = np.abs(ref - val), np.abs(ref)
    return diff, mag


# ---------------------------------------------------------------- reactions
QUANTITIES = (("piston_pin", "reaction-piston-pin"), ("crank_pin", "reaction-crank-pin"),
              ("side_thrust", "reaction-side-thrust"),
              ("rod_tension", "reaction-rod-tension"),
              ("rod_axial_force", "reaction-rod-axial-force"),
              ("main_bearing", "reaction-main-bearing"))


def reaction_checks(run: RunState) -> None:
    """Joint reactions at ``Sizes.n_reaction_states`` consistent states against every reference."""
    engine, sizes = run.engine, run.sizes
    peak = run.peak_force
    th, om, tau, F = sample_states(engine, sizes.n_reaction_states, peak, sizes.seed + 1)
    fp = joint_reactions(run.fpem_engine, th, om, tau, F)

    def values(spec):
        return run.cached(("reactions", spec.name),
                          lambda: run.ref(spec).joint_reactions(th, om, tau, F))
    for spec in run.specs:
        def checks_of(spec=spec):
            ref = values(spec)
            hard = values(hard_spec(run, spec)) if spec.floor_from else None
            out = []
            for attr, name in QUANTITIES:
                rv = getattr(ref, attr, None)
                if rv is None:
                    run.log(f"  {name} {spec.name}: not given by the reference")
                    continue
                diff, mag = _vector_error(rv, getattr(fp, attr))
                scale = float(mag.max())
                if not np.all(np.isfinite(diff)):
                    raise ValueError(f"{attr}: non-finite values")
                detail = (f"{sizes.n_reaction_states} consistent states, every cylinder; "
                          f"vector error |ref - fpem| against max|ref|")
                if hard is None:
                    out.append(CheckResult.from_errors(
                        name, spec.name, float(diff.max()), scale, spec.force_rel, "N",
                        tolerance_reason=spec.force_reason, detail=detail))
                    continue
                out.append(_soft_check(name, spec, hard_spec(run, spec), float(diff.max()),
                                       scale, measured_floor(rv, getattr(hard, attr)),
                                       detail))
            return out
        run.guarded("reaction-piston-pin", spec.name, "N", spec.force_reason, checks_of)


def _soft_check(name: str, spec, hard, err: float, scale: float, floor: float,
                detail: str) -> CheckResult:
    """A soft reference's reaction check: its floor measured against ``hard`` at the same
    states plus ``hard``'s tolerance (``ReferenceSpec.floor_from``)."""
    tol = floor + hard.force_rel * scale
    return CheckResult(
        name=name, reference=spec.name, passed=bool(err <= tol), max_abs_error=err,
        max_rel_error=err / scale, tolerance=float(tol), unit="N", scale=scale,
        tolerance_reason=(f"{spec.force_reason}: floor {floor / scale:.2e} x max|force| "
                          f"measured here + {hard.force_rel:g} x max|force|"),
        detail=detail, extra={"soft_floor": floor, "soft_floor_rel": floor / scale,
                              "floor_from": spec.floor_from})


# ---------------------------------------------------------------- rod forces plot
def rod_force_plot(run: RunState) -> None:
    """FPEM rod forces over 720 deg at 3000 rpm under the gas force; reference markers."""
    engine = run.engine
    law = run.gas_law
    th = np.radians(np.linspace(0.0, 720.0, 1441))
    F = law.piston_forces(0.0, th, 0.0)
    r = joint_reactions(engine, th, OMEGA_3000_RPM, law.torque, F)
    data = {"theta": th, "rod_tension": r.rod_tension, "rod_axial_force": r.rod_axial_force,
            "piston_pin_axial": r.piston_pin[..., 0], "side_thrust": r.side_thrust,
            "piston_force": F, "references": {}}
    ths = th[::20]
    for spec in run.specs:
        if spec.name not in run.refs:
            continue
        try:
            rr = run.refs[spec.name].joint_reactions(ths, OMEGA_3000_RPM, law.torque,
                                                     F[::20])
            data["references"][spec.name] = {
                "theta": ths, "rod_tension": np.asarray(rr.rod_tension),
                "piston_pin_axial": np.asarray(rr.piston_pin)[..., 0],
                "side_thrust": np.asarray(rr.side_thrust)}
            if rr.rod_axial_force is not None:
                data["references"][spec.name]["rod_axial_force"] = \
                    np.asarray(rr.rod_axial_force)
        except Exception as exc:  # noqa: BLE001 - a plot only
            run.log(f"rod-force plot: {spec.name} failed: {exc}")
    run.result.plots["rod_forces"] = data
