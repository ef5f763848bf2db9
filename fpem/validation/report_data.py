"""The machine-readable reports of ``fpem validate``: metrics.json and junit.xml.

Also the number formatting and atomic file writing the other report writers share.  A figure
that could not be measured is written as ``null``, never as NaN.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from fpem.validation.checks import CheckResult

__all__ = [
    "metrics_dict", "junit_suite", "METRICS_SCHEMA", "family_lines",
]

#: Version of the metrics.json layout (docs/metrics.schema.json, docs/conventions.md).
METRICS_SCHEMA = 1


def family_lines(result) -> list[str]:
    """One line per check family: ``"trajectories: ran, 12 checks"`` or
    ``"whole-engine: skipped (the engine file has no [combustion] section ...)"``."""
    out = []
    for f in result.families:
        if f["ran"]:
            n = f["n_checks"]
            out.append(f"{f['name']}: ran" + (f", {n} check{'s' if n != 1 else ''}" if n else ""))
        else:
            out.append(f"{f['name']}: skipped ({f['reason']})")
    return out


# --------------------------------------------------------------------------- helpers

#: Characters XML 1.0 does not allow (C0 controls but tab and newlines, lone surrogates,
#: U+FFFE/U+FFFF): ElementTree writes them as they are, which no parser reads back.
_XML_INVALID = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _num(x) -> float | None:
    """A JSON-safe number: non-finite values become ``None``."""
    if x is None:
        return None
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def _fmt(x, digits: int = 3) -> str:
    x = _num(x)
    if x is None:
        return "n/a"
    if x == 0.0:
        return "0"
    if 1e-3 <= abs(x) < 1e4:
        return f"{x:.{digits}g}"
    return f"{x:.{digits - 1}e}"


def _label(c: CheckResult) -> str:
    """The Result column: the verdict, ``pass (info)`` for a passing informational check."""
    return "pass (info)" if c.passed and not c.required else c.verdict


def _ratio(c: CheckResult) -> float:
    """Error in tolerance units (a check passes at <= 1), inf when not measured."""
    if not (math.isfinite(c.max_abs_error) and math.isfinite(c.tolerance)):
        return math.inf
    if c.tolerance == 0:
        return 0.0 if c.max_abs_error == 0 else math.inf
    return c.max_abs_error / c.tolerance


def _short(text: str, limit: int = 320) -> str:
    """The first ``limit`` characters of a diagnosis, cut at a clause end."""
    text = " ".join(text.split())
    if len(text) <= limit:
        return text
    cut = text.rfind("; ", 0, limit)
    cut = cut + 1 if cut > limit // 3 else limit
    return text[:cut].rstrip() + " … (full diagnosis in report.html and metrics.json)"


def _reasons(checks: Iterable[CheckResult]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in checks:
        if c.tolerance_reason and c.tolerance_reason not in out:
            out[c.tolerance_reason] = len(out) + 1
    return out


def _atomic_write(path: Path, data: str | bytes) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    if isinstance(data, str):
        tmp.write_text(data, encoding="utf-8")
    else:
        tmp.write_bytes(data)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- metrics.json

def _check_dict(c: CheckResult) -> dict[str, Any]:
    """A check as metrics.json writes it: unmeasured figures (NaN, inf) become ``null``."""
    d = _jsonable(c.to_dict())
    d.update({k: _num(getattr(c, k))
              for k in ("max_abs_error", "max_rel_error", "tolerance", "scale")})
    return d


def metrics_dict(result) -> dict[str, Any]:
    """The metrics.json content of one engine (docs/conventions.md schema plus run details)."""
    e = result.engine
    return {
        "schema": METRICS_SCHEMA,
        "engine": e.name,
        "title": e.title,
        "source": str(result.source),
        "passed": bool(result.passed),
        "n_required": len(result.required),
        "n_required_passed": sum(c.passed for c in result.required),
        "wall_time_s": _num(result.wall_time_s),
        "sizes": _jsonable(asdict(result.sizes)),
        "checks": [_check_dict(c) for c in result.checks],
        "published": [_jsonable(row) for row in result.published],
        "published_note": result.published_note,
        "families": [dict(f) for f in result.families],
        "models": dict(result.models) or {"urdf": "generated in memory",
                                           "mjcf": "generated in memory"},
        "render": "embedded in report.html" if result.render_png else result.render_note,
        "engine_note": result.engine_note,
        "sensitivity": [{k: _jsonable(v) for k, v in row.items()}
                        for row in result.sensitivity],
    }


# --------------------------------------------------------------------------- junit.xml

def junit_suite(result) -> ET.Element:
    """One ``<testsuite>``: a test case per check, published rows as informational cases."""
    name = result.engine.name
    suite = ET.Element("testsuite", name=f"fpem.validate.{name}")
    n_fail = n_skip = 0
    for c in result.checks:
        case = ET.SubElement(suite, "testcase", classname=f"fpem.validate.{name}",
                             name=f"{c.name}[{c.reference}]",
                             time=f"{float(c.extra.get('wall_time_s', 0.0)):.3f}")
        figures = (f"max abs error {_fmt(c.max_abs_error)} {c.unit} (relative "
                   f"{_fmt(c.max_rel_error)}), tolerance {_fmt(c.tolerance)} {c.unit}: "
                   f"{c.tolerance_reason}. {c.detail}")
        if not c.passed and c.required:
            n_fail += 1
            fail = ET.SubElement(case, "failure", type="ToleranceExceeded",
                                 message=f"{_fmt(c.max_abs_error)} {c.unit} > tolerance "
                                         f"{_fmt(c.tolerance)} {c.unit}"
                                 if math.isfinite(c.max_abs_error) else c.detail)
            fail.text = figures
        elif not c.passed:
            n_skip += 1
            ET.SubElement(case, "skipped", message=f"informational: {figures}")
        else:
            ET.SubElement(case, "system-out").text = figures
    for row in result.published:
        case = ET.SubElement(suite, "testcase", classname=f"fpem.validate.{name}.published",
                             name=f"published:{row.get('name')}", time="0")
        text = (f"{row.get('verdict')} (max rel error {_fmt(row.get('max_rel_error'))}): "
                f"{row.get('diagnosis')}")
        if row.get("verdict") == "agrees":
            ET.SubElement(case, "system-out").text = text
        else:
            n_skip += 1
            ET.SubElement(case, "skipped", message=f"informational: {text}")
    suite.set("tests", str(len(result.checks) + len(result.published)))
    suite.set("failures", str(n_fail))
    suite.set("errors", "0")
    suite.set("skipped", str(n_skip))
    suite.set("time", f"{result.wall_time_s:.3f}")
    return suite


def _junit_document(suites: list[ET.Element], wall: float) -> str:
    root = ET.Element("testsuites", name="fpem validate")
    for key in ("tests", "failures", "errors", "skipped"):
        root.set(key, str(sum(int(s.get(key, "0")) for s in suites)))
    root.set("time", f"{wall:.3f}")
    root.extend(suites)
    ET.indent(root)
    text = _XML_INVALID.sub("\ufffd", ET.tostring(root, encoding="unicode"))
    return f'<?xml version="1.0" encoding="UTF-8"?>\n{text}\n'
