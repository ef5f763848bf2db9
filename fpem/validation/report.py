"""Reports of ``fpem validate``: report.md, report.html, metrics.json and junit.xml.

:func:`write_engine_reports` writes the four files of one engine's
:class:`fpem.validation.state.ValidationResult`; :func:`write_summary` the top-level files of a
multi-engine run (``--all``).  Figures are drawn with matplotlib's Agg backend and embedded
in the HTML as base64 PNG, so each report.html is a single self-contained file.

metrics.json follows docs/conventions.md: ``{"engine", "checks": [{"name", "reference",
"passed", "max_abs_error", "max_rel_error", "tolerance", "unit", ...}], "published":
[{"name", "verdict", "max_rel_error", "diagnosis", ...}]}``.  A figure that could not be
measured (a reference that failed to run) is written as ``null``, never as NaN.
"""

from __future__ import annotations

import html
import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from fpem.outputs import json_text
from fpem.validation.report_data import (
    METRICS_SCHEMA, _atomic_write, _fmt, _jsonable, _junit_document, _num, _ratio, junit_suite,
    metrics_dict,
)
from fpem.validation.report_html import _CSS, _md_inline, html_report
from fpem.validation.report_markdown import INTRO, markdown_report

__all__ = [
    "write_engine_reports", "summary_row", "write_summary",
]


# --------------------------------------------------------------------------- writing

def write_engine_reports(result, folder: Path) -> list[Path]:
    """Write report.md, report.html, metrics.json and junit.xml of one engine into ``folder``,
    and ``published/<Model>.csv`` for each published result the run compared with.

    Returns
    -------
    list of Path
        The files written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {
        "metrics.json": json_text(metrics_dict(result), indent=2, allow_nan=False) + "\n",
        "junit.xml": _junit_document([junit_suite(result)], result.wall_time_s),
        "report.md": markdown_report(result),
        "report.html": html_report(result),
    }
    for model, text in getattr(result, "published_csv", {}).items():
        files[f"published/{model}.csv"] = text      # the published result's own format
    out = []
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        _atomic_write(folder / name, text)
        out.append(folder / name)
    return out


def summary_row(result, folder: str) -> dict[str, Any]:
    """One engine's line of the ``--all`` summary (picklable)."""
    req = result.required
    worst = max(req, key=_ratio, default=None)
    return {
        "engine": result.engine.name,
        "title": result.engine.title,
        "source": str(result.source),
        "folder": folder,
        "passed": bool(result.passed),
        "n_required": len(req),
        "n_required_passed": sum(c.passed for c in req),
        "failed": [f"{c.name} ({c.reference})" for c in req if not c.passed]
        + [f"sensitivity: {r['check']} ({r['reference']}) missed {r['perturbation']}"
           for r in result.missed],
        "worst": None if worst is None else
        {"name": worst.name, "reference": worst.reference,
         "error_over_tolerance": _num(_ratio(worst))},
        "published": {row.get("name"): row.get("verdict") for row in result.published},
        "wall_time_s": float(result.wall_time_s),
    }


def _worst_text(w) -> str:
    if not w:
        return "-"
    ratio = w["error_over_tolerance"]
    figure = "could not run" if ratio is None else _fmt(ratio, 2)
    return f"{w['name']} ({w['reference']}): {figure}"


def write_summary(rows: list[dict], folder: Path, wall_time_s: float, jobs: int = 1) -> None:
    """Top-level report.md, report.html, metrics.json, junit.xml of a multi-engine run.

    ``metrics.json`` holds ``{"passed", "wall_time_s", "engines": [per-engine metrics with
    "folder"]}``; ``junit.xml`` one test suite per engine.
    """
    folder = Path(folder)
    passed = all(r["passed"] for r in rows)
    engines = []
    suites = []
    for r in rows:
        sub = folder / r["folder"]
        m = json.loads((sub / "metrics.json").read_text(encoding="utf-8"))
        m["folder"] = r["folder"]
        engines.append(m)
        doc = ET.parse(sub / "junit.xml").getroot()
        suites.extend(doc.findall("testsuite"))
    metrics = {"schema": METRICS_SCHEMA, "passed": passed, "wall_time_s": wall_time_s,
               "jobs": jobs, "engines": engines}
    _atomic_write(folder / "metrics.json",
                  json_text(_jsonable(metrics), indent=2, allow_nan=False) + "\n")
    _atomic_write(folder / "junit.xml", _junit_document(suites, wall_time_s))

    word = "PASS" if passed else "FAIL"
    icon = ":white_check_mark:" if passed else ":x:"
    n_ok = sum(r["passed"] for r in rows)
    md = ["## fpem validate --all", "",
          f"{icon} **{word}**: {n_ok}/{len(rows)} engines pass every required check "
          f"({wall_time_s:.0f} s on {jobs} process(es))", "",
          "| Engine | Result | Required checks | Worst (error / tol) | Published verdicts "
          "| Time | Report |",
          "|---|:---:|---:|---|---|---:|---|"]
    for r in rows:
        worst = _worst_text(r["worst"])
        pub = ", ".join(f"{k}: {v}" for k, v in r["published"].items()) or "-"
        res = "pass" if r["passed"] else "**FAIL**"
        md.append(f"| {r['engine']} | {res} | {r['n_required_passed']}/{r['n_required']} | "
                  f"{worst} | {pub} | {r['wall_time_s']:.0f} s | "
                  f"[{r['folder']}/report.md]({r['folder']}/report.md) |")
    failed = [(r["engine"], f) for r in rows for f in r["failed"]]
    if failed:
        md += ["", "Failed checks:", ""] + [f"- `{e}`: {f}" for e, f in failed]
    md.append("")
    _atomic_write(folder / "report.md", "\n".join(md))

    body = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>fpem "
            f"validate --all</title><style>{_CSS}</style></head><body>",
            "<h1>FPEM cross-validation: all engines</h1>",
            f"<div class='banner {'pass' if passed else 'fail'}'><b>{word}</b>: {n_ok} of "
            f"{len(rows)} engines pass every required check (run time {wall_time_s:.0f} s on "
            f"{jobs} process(es)).</div>",
            f"<div class='intro'>{_md_inline(INTRO)}</div>",
            "<table><tr><th>Engine</th><th>Title</th><th>Result</th><th>Required checks</th>"
            "<th>Worst (error / tol)</th><th>Published</th><th>Time</th></tr>"]
    for r in rows:
        worst = _worst_text(r["worst"])
        v = "pass" if r["passed"] else "FAIL"
        pub = ", ".join(f"{k}: {v_}" for k, v_ in r["published"].items()) or "-"
        body.append(f"<tr class='{v}'><td><a href='{html.escape(r['folder'])}/report.html'>"
                    f"{html.escape(r['engine'])}</a></td><td>{html.escape(r['title'])}</td>"
                    f"<td><span class='{v}'>{v}</span></td><td class='num'>"
                    f"{r['n_required_passed']}/{r['n_required']}</td>"
                    f"<td>{html.escape(worst)}</td><td class='reason'>{html.escape(pub)}</td>"
                    f"<td class='num'>{r['wall_time_s']:.0f} s</td></tr>")
    body.append("</table></body></html>")
    _atomic_write(folder / "report.html", "\n".join(body))
