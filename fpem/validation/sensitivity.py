"""Sensitivity self-test (``fpem validate --sensitivity``): what the checks can catch.

The required check families run again with the FPEM given a slightly wrong engine
(:data:`PERTURBATIONS`: piston mass x 1.001, rod inertia x 1.01, crank inertia x 1.001, rod
centre of mass moved by 0.1 % of the rod length, cylinder 2's throw off by 0.01 deg, and on
engines with ``[world] gravity`` the gravity x 1.01) while
the references keep the true engine.  A check *detects* a perturbation when it fails with
it.  It *claims* to detect it when the perturbation moves the FPEM, in the check's own
measure, by more than twice the check's tolerance: a reference that passes is off by at most
one tolerance, so a larger move cannot hide (``|ref - fpem'| >= |fpem' - fpem| - |ref - fpem|
> 2 tol - tol``).  The move is measured by the same check family with the true engine's
FPEM in a reference's place (:class:`FpemReference`, ``"fpem-true"``).  Every claim must
hold; the run fails otherwise.

Nothing is reduced: the references keep the true engine, so each reference's outputs are
computed once (in the ordinary validation run that comes first) and reused from
:attr:`fpem.validation.state.RunState.cache`; only the FPEM side runs again per
perturbation.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

from fpem.definition import Engine, engine_from_dict
from fpem.mechanism.closed_form import crank_acceleration, joint_reactions
from fpem.mechanism.simulation import simulate_mechanism_rk4
from fpem.validation.checks import CheckResult
from fpem.validation.references import ReferenceSpec
from fpem.validation.state import RunState, Sizes

__all__ = ["Perturbation", "PERTURBATIONS", "FpemReference", "FPEM_TRUE", "REFERENCE_ONLY",
           "sensitivity_rows", "sensitivity_passed", "sensitivity_table", "detection_summary",
           "TABLE_LEGEND", "PINNED_CLAIMS"]

#: Checks that measure a reference alone (the FPEM does not enter): they cannot detect a
#: wrong FPEM and claim nothing.
REFERENCE_ONLY = ("energy-drift-zero-input", "mujoco-soft-floor")

#: The factor of the claim rule (module docstring).
CLAIM_FACTOR = 2.0


@dataclass(frozen=True)
class Perturbation:
    """A known small error given to the FPEM's engine.

    Attributes
    ----------
    name : str
        Short name for tables and ``metrics.json``.
    description : str
    change : callable
        Edits the engine mapping (:meth:`fpem.definition.Engine.to_dict`) in place.
    min_cylinders : int
        Engines with fewer cylinders do not get this perturbation.
    section : str
        Engines without this section do not get it (the engine half's perturbations).
    needs_gravity : bool
        Only engines with ``[world] gravity`` get it.
    """

    name: str
    description: str
    change: Callable[[dict], None]
    min_cylinders: int = 1
    section: str = ""
    needs_gravity: bool = False

    def applies_to(self, engine: Engine) -> bool:
        return engine.n_cylinders >= self.min_cylinders and (
            not self.section or bool(engine.sections.get(self.section))) and \
            (engine.has_gravity or not self.needs_gravity)

    def why_not(self, engine: Engine) -> str:
        """What the engine lacks for this perturbation (for the log)."""
        if engine.n_cylinders < self.min_cylinders:
            return f"a {engine.n_cylinders}-cylinder engine"
        if self.section and not engine.sections.get(self.section):
            return f"an engine without [{self.section}]"
        return "an engine without [world] gravity"

    def apply(self, engine: Engine) -> Engine:
        """The perturbed engine (validated again); every value explicit, so a perturbed
        length moves nothing else (a partial derivative)."""
        data = engine.to_dict(derived=True)
        self.change(data)
        return engine_from_dict(data, source=f"{engine.source} ({self.name})")


def _per_cylinder(part: str, fn: Callable[[dict], None]) -> Callable[[dict], None]:
    """A change applied to the ``part`` table of every cylinder and to the default."""
    def change(data: dict) -> None:
        fn(data[part])
        for cyl in data["cylinder"]:
            fn(cyl[part])
    return change


def _scale(key: str, factor: float) -> Callable[[dict], None]:
    def fn(table: dict) -> None:
        table[key] *= factor
    return fn


def _shift_com(table: dict) -> None:
    table["com_from_big_end"] += 1e-3 * table["length"]


def _crank_inertia(data: dict) -> None:
    data["crankshaft"]["inertia"] *= 1.001


def _section_scale(section: str, key: str, factor: float) -> Callable[[dict], None]:
    """``data[section][key] *= factor``."""
    def change(data: dict) -> None:
        data[section][key] = data[section][key] * factor
    return change


def _gravity(data: dict) -> None:
    data["world"]["gravity"] = [1.01 * g for g in data["world"]["gravity"]]


def _throw_2(data: dict) -> None:
    data["cylinder"][1]["throw_deg"] += 0.01


#: The perturbations of the self-test (issue 13).
PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation("piston-mass-x1.001", "every piston's mass x 1.001",
                 _per_cylinder("piston", _scale("mass", 1.001))),
    Perturbation("rod-inertia-x1.01", "every rod's moment of inertia about its centre of "
                 "mass x 1.01", _per_cylinder("rod", _scale("inertia", 1.01))),
    Perturbation("crank-inertia-x1.001", "the crankshaft's moment of inertia x 1.001",
                 _crank_inertia),
    Perturbation("rod-com+0.1%", "every rod's centre of mass moved toward the small end by "
                 "0.1 % of the rod length", _per_cylinder("rod", _shift_com)),
    Perturbation("throw-2+0.01deg", "cylinder 2's throw + 0.01 deg", _throw_2,
                 min_cylinders=2),
    # the engine half (issue 25)
    Perturbation("manifold-volume-x1.01", "the intake manifold's volume x 1.01",
                 _section_scale("intake", "manifold_volume", 1.01), section="intake"),
    Perturbation("discharge-coefficient-x1.01", "the throttle's discharge coefficient x 1.01",
                 _section_scale("intake", "discharge_coefficient", 1.01), section="intake"),
    Perturbation("compression-exponent+0.5%", "the compression polytrope's exponent k_c "
                 "x 1.005", _section_scale("combustion", "polytropic_compression", 1.005),
                 section="combustion"),
    Perturbation("compression-ratio+0.5%", "the compression ratio x 1.005",
                 _section_scale("combustion", "compression_ratio", 1.005),
                 section="combustion"),
    Perturbation("gravity-x1.01", "[world] gravity x 1.01 (engines with gravity)", _gravity,
                 needs_gravity=True),
)


class FpemReference:
    """The FPEM of the true engine in a reference's place (name ``"fpem-true"``).

    Pointwise quantities from the closed form; ``simulate`` integrates it with classical
    RK4 at the reference's step, as the references do.  Run against the FPEM of a perturbed
    engine, a check family then measures how far the perturbation moves the FPEM in each
    check's own measure.
    """

    name = "fpem-true"
    #: its tolerance is never used (only its error, the FPEM's move): the whole-engine
    #: checks run no step-halving runs for it
    tolerance_runs = False

    def __init__(self, engine: Engine):
        self.engine = engine

    def crank_acceleration(self, theta, omega, crank_torque, piston_forces):
        return crank_acceleration(self.engine, theta, omega, crank_torque, piston_forces)

    def joint_reactions(self, theta, omega, crank_torque, piston_forces):
        return joint_reactions(self.engine, theta, omega, crank_torque, piston_forces)

    def simulate(self, law, theta0: float, omega0: float, t_end: float, dt: float = 1e-5,
                 record_every: int = 1, **_):
        return simulate_mechanism_rk4(self.engine, law, theta0, omega0,
                                      int(round(t_end / dt)) * dt, dt=dt,
                                      record_every=record_every)


#: The spec of :class:`FpemReference` (its tolerances are never used: only the error,
#: which is the move of the FPEM, is).
FPEM_TRUE = ReferenceSpec("fpem-true", __name__, "FpemReference", {}, 0.0,
                          "the FPEM of the true engine", 0.0, "the FPEM of the true engine",
                          0.0, "the FPEM of the true engine", simulate=True,
                          whole_engine=True, derived_tolerances=False)


_MECH = ("piston-mass-x1.001", "rod-inertia-x1.01", "crank-inertia-x1.001", "rod-com+0.1%",
         "throw-2+0.01deg")
_TIGHT = ("pinocchio-urdf", "pinocchio-mjcf", "mujoco-exact")
_PIN = ("pinocchio-urdf", "pinocchio-mjcf")
_REACTIONS = tuple(f"reaction-{q}" for q in ("piston-pin", "crank-pin", "side-thrust",
                                             "rod-tension", "rod-axial-force",
                                             "main-bearing"))

#: The claims the self-test must make, per engine: ``(checks, references, perturbations,
#: least margin)``; each cell must be claimed with ``move / tolerance`` at least the margin.
#: Without pins a loosened tolerance simply claims less (every trajectory tolerance x 30
#: passed); with them it fails.  The margins are a tenth of the least margin measured on
#: the engine (``fpem validate --engine models/engines/thesis_i4.toml --sensitivity``,
#: 23 Dec 2026, docs/validation.md), a tenfold headroom for other machines and versions;
#: cells measured below a margin of 20 (MuJoCo-soft's engine checks, 2.1-2.9) are not
#: pinned.
PINNED_CLAIMS: dict[str, tuple] = {
    "thesis-i4": (
        (("crank-acceleration",), _PIN, _MECH, 1e4),
        (("crank-acceleration",), ("mujoco-exact",), _MECH, 1e5),
        (_REACTIONS, _TIGHT, _MECH, 300.0),
        (("trajectory-free-spin", "trajectory-zero-input"), _PIN, _MECH, 20.0),
        (("trajectory-free-spin",), ("mujoco-soft",), _MECH, 8.0),
        (("trajectory-zero-input",), ("mujoco-soft",), _MECH[:4], 100.0),
        (("trajectory-gas-force",), _PIN, _MECH, 3e4),
        (("trajectory-gas-force",), ("mujoco-soft",), _MECH, 30.0),
        (("trajectory-gas-force-speed",), _PIN, _MECH, 80.0),
        (("trajectory-gas-force-speed",), ("mujoco-soft",), _MECH, 6.0),
        (("fluctuation-amplitude",), _PIN, _MECH, 1e6),
        (("fluctuation-amplitude",), ("mujoco-soft",), _MECH, 30.0),
        (("engine-idle-healthy",), ("pinocchio-urdf",), _MECH, 5.0),
        (("engine-idle-misfire",), ("pinocchio-urdf",), _MECH, 4.0),
        (("engine-150-healthy",), ("pinocchio-urdf",), _MECH, 10.0),
        (("engine-150-misfire",), ("pinocchio-urdf",), _MECH, 20.0),
        (("engine-manifold-balance",), ("definition manifold balance",),
         ("manifold-volume-x1.01",), 40.0),
        (("engine-manifold-balance",), ("definition manifold balance",),
         ("discharge-coefficient-x1.01",), 600.0),
        # the motored strokes against the ideal-gas adiabat: a 0.5 % exponent or
        # compression ratio moves them by 0.6-1.4 % against a 1e-10 tolerance (6e7 or
        # more tolerances, tests/validation/test_cantera_checks.py); pinned far below
        (("cantera-idle-motored-compression", "cantera-part-load-motored-compression"),
         ("ideal-gas-adiabat",), ("compression-exponent+0.5%", "compression-ratio+0.5%"),
         1e6),
    ),
}


def _apply_pins(engine_name: str, rows: list[dict], perturbations) -> None:
    """Mark the pinned cells of :data:`PINNED_CLAIMS` that are not claimed with their
    margin (``failed_rule``), and add a failing row for a pinned cell that is missing."""
    ran = {p.name for p in perturbations}
    cells = {(r["check"], r["reference"], r["perturbation"]): r for r in rows}
    for checks, refs, perts, margin in PINNED_CLAIMS.get(engine_name, ()):
        for c in checks:
            for ref in refs:
                for p in perts:
                    if p not in ran:
                        continue
                    r = cells.get((c, ref, p))
                    if r is None:
                        rows.append({"check": c, "reference": ref, "perturbation": p,
                                     "detected": False, "claimed": False, "error": None,
                                     "tolerance": None, "error_over_tolerance": None,
                                     "move": None, "unit": "", "baseline_passed": None,
                                     "claim_basis": "pinned claim",
                                     "failed_rule": "a pinned claim's check did not run"})
                        continue
                    tol, move = r["tolerance"], r["move"]
                    got = move / tol if (move is not None and tol) else 0.0
                    r["pinned_margin"] = margin
                    if not (got >= margin):
                        r["failed_rule"] = (f"pinned claim: the move is {got:.3g} tolerances, "
                                            f"below the pinned {margin:g} (a loosened "
                                            "tolerance?)")


def _key(c: CheckResult) -> tuple[str, str]:
    return c.name, c.reference


def _row(check: CheckResult, base: CheckResult | None, move: float | None,
         perturbation: Perturbation) -> dict:
    """One table row: did ``check`` (FPEM perturbed) fail, and did its tolerance claim so."""
    tol = check.tolerance
    if check.name in REFERENCE_ONLY:
        move, claimed, basis = 0.0, False, "measures the reference alone"
    elif move is None:
        # against a published figure: the move is at least the change of the error
        move = abs(check.max_abs_error - base.max_abs_error) if base is not None else None
        claimed = move is not None and move > CLAIM_FACTOR * tol
        basis = "change of the error against the published figure"
    else:
        claimed = bool(move > CLAIM_FACTOR * tol)
        basis = "move of the FPEM in the check's measure (fpem-true)"
    # a move that cannot be measured claims nothing and would hide the check: it fails
    unmeasured = move is None or move != move
    ratio = check.max_abs_error / tol if tol > 0 else (0.0 if check.max_abs_error == 0
                                                       else float("inf"))
    return {"check": check.name, "reference": check.reference,
            "perturbation": perturbation.name, "detected": not check.passed,
            "claimed": bool(claimed), "error": check.max_abs_error, "tolerance": tol,
            "error_over_tolerance": ratio, "move": move, "unit": check.unit,
            "baseline_passed": bool(base.passed) if base is not None else None,
            "claim_basis": basis,
            "failed_rule": ("the move of the FPEM cannot be measured (NaN): the check "
                            "would claim nothing unseen" if unmeasured and
                            check.name not in REFERENCE_ONLY else "")}


def sensitivity_rows(run: RunState, steps, run_steps) -> list[dict]:
    """Rerun ``steps`` (the required check families) with each perturbation.

    Parameters
    ----------
    run : RunState
        The finished ordinary validation run of the true engine: its references and their
        cached outputs are reused.
    steps : sequence of (str, callable)
        The check families, as :data:`fpem.validation.runner.CHECK_STEPS`.
    run_steps : callable
        ``run_steps(run, steps)`` (:func:`fpem.validation.runner.run_steps`)

    Returns
    -------
    list of dict
        One row per required check x reference x perturbation (:func:`_row`).
    """
    engine = run.engine
    base = {_key(c): c for c in run.result.required}
    truth = FpemReference(engine)
    rows: list[dict] = []
    done = []
    for p in PERTURBATIONS:
        if not p.applies_to(engine):
            run.log(f"sensitivity: {p.name} does not apply to {p.why_not(engine)}")
            continue
        t0 = time.perf_counter()
        done.append(p)
        sub = run.perturbed(p.apply(engine), extra_spec=FPEM_TRUE, extra_ref=truth,
                            label=f"{engine.name} {p.name}")
        run_steps(sub, steps)
        checks = [c for c in sub.result.checks if c.required]
        moves = {c.name: c.max_abs_error for c in checks if c.reference == FPEM_TRUE.name}
        for c in checks:
            if c.reference == FPEM_TRUE.name:
                continue
            published = c.reference not in {s.name for s in run.specs}
            move = None if published else moves.get(c.name)
            if move is None and not published:
                move = float("nan")
            rows.append(_row(c, base.get(_key(c)), move, p))
        run.log(f"sensitivity: {p.name} ({time.perf_counter() - t0:.1f} s)")
    # the margins were measured at the full specification: smaller runs are not pinned
    full = dataclasses.replace(run.sizes, sensitivity=False, render=True) == Sizes()
    if full:
        _apply_pins(engine.name, rows, done)
    return rows


def sensitivity_passed(rows: list[dict]) -> bool:
    """True when every claimed detection happened and no row broke a rule of the
    self-test (an unmeasurable move, a pinned claim not made: ``failed_rule``)."""
    return all((r["detected"] or not r["claimed"]) and not r.get("failed_rule")
               for r in rows)


#: Legend of :func:`sensitivity_table` (the reports print it under the table).
TABLE_LEGEND = (
    "yes / no: the check failed / passed with the perturbed FPEM (the references keep the true "
    "engine); the number is error / tolerance; * the check's tolerance claims the detection "
    "(the perturbation moves the FPEM by more than twice the tolerance in the check's own "
    "measure); MISSED: claimed but not detected, which fails the run; RULE: the cell breaks a "
    "rule of the self-test (its move cannot be measured, or a pinned claim is not made with "
    "its margin), which fails the run; - : the check measures the reference alone.")


def sensitivity_table(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The self-test as a table: one row per check x reference, one column per
    perturbation; returns ``(header, rows)`` of cell texts (legend: :data:`TABLE_LEGEND`)."""
    perts = list(dict.fromkeys(r["perturbation"] for r in rows))
    order = list(dict.fromkeys((r["check"], r["reference"]) for r in rows))
    cells = {(r["check"], r["reference"], r["perturbation"]): r for r in rows}
    out = []
    for check, ref in order:
        line = [check, ref]
        for p in perts:
            r = cells.get((check, ref, p))
            if r is None:
                line.append("")
                continue
            ratio = r["error_over_tolerance"]
            num = f"{ratio:.2g}" if ratio is not None and ratio == ratio else "?"
            if check in REFERENCE_ONLY:
                word = "-"
            elif r.get("failed_rule"):
                word = "RULE"
            elif r["claimed"] and not r["detected"]:
                word = "MISSED"
            else:
                word = ("yes" if r["detected"] else "no") + ("*" if r["claimed"] else "")
            line.append(f"{word} {num}")
        out.append(line)
    return ["Check", "Reference"] + perts, out


def detection_summary(rows: list[dict]) -> str:
    """One line: how many claims, detections and misses."""
    claimed = sum(r["claimed"] for r in rows)
    detected = sum(r["detected"] for r in rows)
    missed = sum(r["claimed"] and not r["detected"] for r in rows)
    return (f"{len(rows)} check x reference x perturbation cells: {detected} detected, "
            f"{claimed} claimed by their tolerance, {missed} claimed but missed")
