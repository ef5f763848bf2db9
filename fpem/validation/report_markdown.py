"""report.md of ``fpem validate``: the verdict, one table row per check and the reasons.

Short enough for a CI job summary (``cat report.md >> $GITHUB_STEP_SUMMARY``).
"""

from __future__ import annotations

import math

from fpem.validation.report_data import _fmt, _label, _ratio, _reasons, _short, family_lines

__all__ = [
    "markdown_report",
]


INTRO = """\
The FPEM reduces the crank-rod-piston mechanism to one ODE in the crank angle, solved in
closed form (thesis eq. 4.17).  This report checks it against two independent rigid-body
simulators that build the same engine from its generated model files and close the loops
numerically: **Pinocchio** (from the URDF and from the MJCF) and **MuJoCo** (its own soft
constraints, and an exact KKT solve from MuJoCo's mass matrix and Jacobians).

* **Crank acceleration** at many consistent states: every dead centre exactly, the full
  turn, speeds up to 400 rad/s, crank torques up to 200 N m, piston forces up to the peak
  gas force.  This is the heart of the model.
* **Joint reactions**: piston-pin, crank-pin and main-bearing forces, side thrust and the
  thesis's rod "translational tension" (eq. 3.27, the magnitude of the net force on the rod).
* **Trajectories**: a free spin (thesis Figure 4.3, whose inline four shows four speed
  fluctuations per 720 deg: crank angle and the fluctuation's amplitude), 1 s at 3000 rpm
  with no input (crank angle and energy conservation) and 1 s driven by a synthetic gas
  force against a load.  MuJoCo's tolerances are derived for each run from the run itself
  (its step error at half the step, its soft-loop model from the doubled time constant).
* **Published expressions** of the thesis appendices, transcribed as printed: verdicts
  and diagnoses.  They inform; they never fail the run.

Every tolerance comes from the reference's floor (measured, for MuJoCo's soft loops on this
very engine; docs/validation.md) or from the integrator, and its reason is printed beside it.
Relative figures are relative to the
largest value of the reference (max|theta''|, max|force|, crank angle travelled).
"""


# --------------------------------------------------------------------------- report.md

def _verdict_line(result) -> str:
    req = result.required
    ok = sum(c.passed for c in req)
    word = "PASS" if result.passed else "FAIL"
    icon = ":white_check_mark:" if result.passed else ":x:"
    missed = (f"; the sensitivity self-test missed {len(result.missed)} claimed detections"
              if result.missed else "")
    return (f"{icon} **{word}** `{result.engine.name}`: {ok}/{len(req)} required checks "
            f"passed{missed} ({result.wall_time_s:.0f} s)")


def markdown_report(result) -> str:
    """report.md: verdict line, check table, published verdicts (fits a CI job summary)."""
    lines = [f"## fpem validate: {result.engine.name}", "", _verdict_line(result), "",
             f"Engine file `{result.source}`: {result.engine.title}.", ""]
    if result.models:
        lines += ["Model files the references ran on (in this folder): "
                  + ", ".join(f"`{p}`" for p in result.models.values()) + ".", ""]
    lines += ["Check families:", ""] + [f"- {line}" for line in family_lines(result)] + [""]
    failed = [c for c in result.required if not c.passed]
    if failed:
        lines += ["**Failed checks:** " + ", ".join(f"`{c.name}` ({c.reference})"
                                                     for c in failed), ""]
    reasons = _reasons(result.checks)
    lines += ["| Check | Reference | Max error | Tolerance | Relative error | "
              "Error / tol | Result | Reason |",
              "|---|---|---:|---:|---:|---:|:---:|:---:|"]
    for c in result.checks:
        res = "**FAIL**" if c.verdict == "FAIL" else _label(c)
        lines.append(f"| {c.name} | {c.reference} | {_fmt(c.max_abs_error)} {c.unit} | "
                     f"{_fmt(c.tolerance)} {c.unit} | {_fmt(c.max_rel_error)} | "
                     f"{_fmt(_ratio(c), 2)} | {res} | [{reasons.get(c.tolerance_reason, '')}]"
                     f"(#reasons) |")
    lines += ["", "<a id=\"reasons\"></a>Tolerance reasons:", ""]
    lines += [f"{i}. {r}" for r, i in reasons.items()]
    broken = [c for c in result.checks if not math.isfinite(c.max_abs_error)]
    if broken:
        lines += ["", "Checks that could not run:", ""]
        lines += [f"- `{c.name}` ({c.reference}): {c.detail}" for c in broken]
    lines += ["", "### Published expressions (informational, never fail the run)", ""]
    if result.published:
        ref = result.published[0].get("reference", "")
        lines += [f"Everything each row is compared with comes from `{ref}`.", "",
                  "| Expression | Verdict | Max rel. error | Compared with | Diagnosis |",
                  "|---|:---:|---:|---|---|"]
        for row in result.published:
            diag = _short(str(row.get("diagnosis", ""))).replace("|", "\\|")
            lines.append(f"| {row.get('name')} | {row.get('verdict')} | "
                         f"{_fmt(row.get('max_rel_error'))} | "
                         f"{row.get('compared_with', ref)} | {diag} |")
    else:
        lines.append(f"None: {result.published_note or 'no published expressions'}.")
    lines += _sensitivity_lines(result)
    lines += ["", "Full report with figures: `report.html`; figures: `metrics.json`.", ""]
    return "\n".join(lines)


def _sensitivity_lines(result) -> list[str]:
    """The sensitivity self-test's table (when it ran)."""
    if not result.sensitivity:
        return []
    from fpem.validation.sensitivity import (PERTURBATIONS, TABLE_LEGEND, detection_summary,
                                             sensitivity_table)
    header, rows = sensitivity_table(result.sensitivity)
    lines = ["", "### Sensitivity self-test", "",
             "The FPEM given known small errors; the references keep the true engine. "
             + "; ".join(f"`{p.name}`: {p.description}" for p in PERTURBATIONS) + ".", "",
             detection_summary(result.sensitivity) + ".", "",
             "| " + " | ".join(header) + " |",
             "|---|---|" + "---:|" * (len(header) - 2)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += ["", TABLE_LEGEND]
    return lines
