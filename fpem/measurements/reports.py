"""Outputs of ``fpem identify``: ``identified.toml``, ``report.md``, ``report.html``,
``metrics.json`` (schema in docs/measurements.md), written complete or not at all."""

from __future__ import annotations

import base64
import datetime as _dt
import io
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from fpem.definition import Engine, load_engine
from fpem.outputs import json_text, make_temp_dir, move_into

__all__ = ["to_toml", "write_identification", "write_eta_fit", "provenance"]


# --------------------------------------------------------------------------- TOML

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML: cannot write {v}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"TOML: cannot write {type(v).__name__}")


def _toml_key(k: str) -> str:
    return k if all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def to_toml(data: dict, header: str = "") -> str:
    """TOML text of an engine mapping (:meth:`fpem.Engine.to_dict` layout): scalars first,
    then tables, then ``[[cylinder]]`` with its ``[cylinder.rod]``/``[cylinder.piston]``."""
    lines = [f"# {x}" for x in header.splitlines()]

    def table(prefix, mapping):
        subs = []
        for k, v in mapping.items():
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs:
            lines.append("")
            lines.append(f"[{prefix}{_toml_key(k)}]")
            table(f"{prefix}{_toml_key(k)}.", v)

    top = {k: v for k, v in data.items() if not isinstance(v, (dict, list)) or
           (isinstance(v, list) and not any(isinstance(x, dict) for x in v))}
    table("", top)
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{_toml_key(k)}]"]
            table(f"{_toml_key(k)}.", v)
    for k, v in data.items():
        if isinstance(v, list) and any(isinstance(x, dict) for x in v):
            for item in v:
                lines += ["", f"[[{_toml_key(k)}]]"]
                table(f"{_toml_key(k)}.", item)
    return "\n".join(lines).lstrip("\n") + "\n"


def provenance(log_path: str, method: str, cost: float, evaluations: int, parameters,
               source_engine: str, validation_log: str | None = None) -> dict:
    """The ``[identification]`` table."""
    out = {"log": str(log_path), "method": method, "parameters": ",".join(parameters),
           "cost": float(cost), "evaluations": int(evaluations),
           "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "source_engine": str(source_engine)}
    if validation_log:
        out["validation_log"] = str(validation_log)
    return out


def _json_text(data) -> str:
    """JSON with unmeasured figures (NaN, inf) as null, never NaN."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (float, np.floating)):
            return float(x) if math.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        return x
    return json_text(clean(data), indent=1, allow_nan=False)


def _engine_file(engine: Engine, table: dict, note: str) -> str:
    data = engine.to_dict()
    data["identification"] = table
    return to_toml(data, header=note)


# --------------------------------------------------------------------------- figures

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
                         "font.size": 9, "legend.fontsize": 8})
    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


_LABELS = {"crank_speed": ("crank speed", "rad/s", 1.0),
           "manifold_pressure": ("manifold pressure", "kPa", 1e-3)}


def _trace_figure(label: str, traces: dict) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, ch in zip(axes, ("crank_speed", "manifold_pressure")):
        name, unit, f = _LABELS[ch]
        first = next(v for v in traces.values() if v is not None)
        t, meas, _ = first[ch]
        ax.plot(t, meas * f, ".", color="0.45", ms=2.5, label="measured")
        for which, style in (("initial", ("tab:orange", "--")), ("identified", ("tab:blue", "-"))):
            tr = traces.get(which)
            if tr is not None:
                ax.plot(tr[ch][0], tr[ch][2] * f, style[1], color=style[0], lw=1.0,
                        label=f"simulated, {which} parameters")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xlabel("log time (s)")
    fig.suptitle(f"{label} log: measured against simulated (whole engine)")
    fig.tight_layout()
    out = _png(fig)
    plt.close(fig)
    return out


def _cost_figure(steps) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.4))
    for s in steps:
        h = np.minimum.accumulate(np.asarray(s.history))
        ax.semilogy(np.arange(1, h.size + 1), h / h[0],
                    label=f"{s.name} ({', '.join(s.parameters)}): {h[0]:.3e} -> {h[-1]:.3e}")
    ax.set_xlabel("model evaluation")
    ax.set_ylabel("best cost so far / initial cost")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=1)
    ax.set_title("cost over the iterations (cost: sum of nrmse^2)")
    fig.tight_layout()
    out = _png(fig)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------- writing

def _atomic(out_dir: Path, files: dict) -> list[Path]:
    """Write ``{name: bytes or str}`` into ``out_dir`` through a temporary folder."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(20, "exists and is not a folder", str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")
    try:
        for name, content in files.items():
            path = tmp / name
            if isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content, encoding="utf-8")
        return move_into(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _html(title: str, md_lines: list[str], images: list[tuple[str, bytes]]) -> str:
    import html as _h
    body = []
    in_table = False
    for line in md_lines:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-: "):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<{tag}>{_h.escape(c)}</{tag}>" for c in cells)
                        + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("# "):
            body.append(f"<h1>{_h.escape(line[2:])}</h1>")
        elif line.startswith("## "):
            body.append(f"<h2>{_h.escape(line[3:])}</h2>")
        elif line.strip():
            body.append(f"<p>{_h.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    for caption, png in images:
        b64 = base64.b64encode(png).decode()
        body.append(f"<figure><img src='data:image/png;base64,{b64}' alt='{_h.escape(caption)}'>"
                    f"<figcaption>{_h.escape(caption)}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto}"
             "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 8px}"
             "img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{_h.escape(title)}"
            f"</title><style>{style}</style></head><body>\n" + "\n".join(body)
            + "\n</body></html>\n")


def _fmt(x) -> str:
    return f"{x:.6g}" if isinstance(x, float) and math.isfinite(x) else str(x)


def write_identification(result, out_dir: str | Path, *, log_path: str,
                         validation_path: str | None = None) -> list[Path]:
    """Write the four outputs of an :class:`fpem.measurements.identification.Identification`.

    ``identified.toml`` is read back with :func:`fpem.load_engine` before anything is moved
    into place (a file that does not load is never written).
    """
    table = result.parameter_table()
    names = list(table)
    prov = provenance(log_path, result.method, result.cost, result.evaluations, names,
                      result.engine.source, validation_path)
    toml_text = _engine_file(result.identified, prov,
                             f"{result.identified.name}: identified by fpem identify from "
                             f"{log_path} ({result.method})")
    adequacy = getattr(result, "adequacy", None) or {}
    fit = {k: v for k, v in result.fits.items()}
    if adequacy:
        fit["adequate"] = bool(adequacy["adequate"])
        fit["why"] = list(adequacy["why"])
        fit["not_tested"] = list(adequacy.get("not_tested", []))
    noise = getattr(result, "input_noise", None)         # fpem.measurements.input_noise
    metrics = {"engine": result.engine.name, "parameters": table, "fit": fit,
               "adequacy": adequacy.get("diagnostics"),
               "input_noise": None if noise is None else {
                   "noise": noise.noise, "copies": noise.draws,
                   "failed_copies": noise.failed},
               "manifold_fit": result.manifold_fit,
               "method": result.method, "evaluations": result.evaluations,
               "steps": [{"name": s.name, "parameters": s.parameters, "initial_cost":
                          s.initial_cost, "cost": s.cost, "evaluations": s.evaluations,
                          "wall_time_s": s.wall_time_s, "message": s.message}
                         for s in result.steps],
               "log": str(log_path), "validation_log": validation_path,
               "date": prov["date"]}
    md = [f"# Identification of {result.engine.name}", "",
          f"Tuning log `{log_path}`" + (f", validation log `{validation_path}`"
                                       if validation_path else "") +
          f"; method {result.method}; {result.evaluations} model evaluations.", "",
          "## Parameters (initial -> identified)", ""]
    verdict = ("adequate" if adequacy.get("adequate", True) else "**not adequate**") \
        if adequacy else "not assessed"
    untested = adequacy.get("not_tested") if adequacy else None
    md += [f"Model adequacy: {verdict}" + ("" if not adequacy.get("why") else
                                           ": " + "; ".join(adequacy["why"])) + "."
           + ("" if not untested else " Not tested: " + "; ".join(untested) + "."), "",
           "| parameter | initial | identified | standard error (assumes a correct model) "
           "| of which the logged inputs' noise | change | determined by the log |",
           "|---|---|---|---|---|---|---|"]
    for n, v in table.items():
        ch = (v["identified"] - v["initial"]) / v["initial"] if v["initial"] else math.nan
        se = v.get("standard_error", math.nan)
        # a standard error above the value itself: the log does not pin the parameter down
        determined = "yes" if math.isfinite(se) and se < abs(v["identified"]) else "no"
        if adequacy and not adequacy.get("adequate", True):
            determined += " (fit not adequate: the model cannot explain the log)"
        md.append(f"| {n} | {_fmt(v['initial'])} | {_fmt(v['identified'])} | "
                  f"{_fmt(se)} | {_fmt(v.get('standard_error_inputs', math.nan))} | "
                  f"{ch:+.2%} | {determined} |")
    md += ["", "## Steps", "", "| step | parameters | initial cost | final cost | evaluations "
           "| wall time (s) |", "|---|---|---|---|---|---|"]
    for s in result.steps:
        md.append(f"| {s.name} | {', '.join(s.parameters)} | {s.initial_cost:.4e} | "
                  f"{s.cost:.4e} | {s.evaluations} | {s.wall_time_s:.1f} |")
    md += ["", "## Fit (whole engine, identified parameters)", "",
           "| log | channel | rmse | nrmse |", "|---|---|---|---|"]
    units = {"crank_speed": "rad/s", "manifold_pressure": "Pa"}
    for label, fit in result.fits.items():
        for ch, e in fit.items():
            md.append(f"| {label} | {ch} | {e['rmse']:.4g} {units.get(ch, '')} | "
                      f"{e['nrmse']:.4f} |")
    for label, fit in result.manifold_fit.items():
        e = fit["manifold_pressure"]
        md.append(f"| {label} (manifold alone, logged speed) | manifold_pressure | "
                  f"{e['rmse']:.4g} Pa | {e['nrmse']:.4f} |")
    if noise is not None:
        levels = ", ".join(f"{k} {_fmt(v)}" for k, v in noise.noise.items())
        failed = sum(noise.failed.values())
        inputs_note = (f" and, added in quadrature, the part of the logged inputs' noise "
                       f"(estimated from the log: {levels}, SI units), propagated through "
                       f"{noise.draws} perturbed copies of the log, step 1's uncertainty "
                       f"through step 2 with them ({failed} copies failed to run; "
                       "fpem/measurements/input_noise.py)")
    else:
        inputs_note = " (the logged inputs taken as exact; step 2's without step 1's uncertainty)"
    md += ["", "nrmse = rmse / (max - min of the measured channel). Standard errors: "
           "Gauss-Newton at the optimum from the residual variance" + inputs_note +
           "; they assume the model is right and do not cover model error: the adequacy "
           "line above (fpem/measurements/adequacy.py) tests that assumption."]
    images = [(f"{label} log: measured and simulated", _trace_figure(label, tr))
              for label, tr in result.traces.items()
              if any(v is not None for v in tr.values())]
    if result.steps:
        images.append(("cost over the iterations", _cost_figure(result.steps)))
    files = {"identified.toml": toml_text, "report.md": "\n".join(md) + "\n",
             "report.html": _html(f"Identification of {result.engine.name}", md, images),
             "metrics.json": _json_text(metrics)}
    _check_loads(toml_text)
    return _atomic(Path(out_dir), files)


def _check_loads(toml_text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "identified.toml"
        p.write_text(toml_text, encoding="utf-8")
        load_engine(p)


def write_eta_fit(engine: Engine, fit, out_dir: str | Path, *, log_path: str,
                  identified: Engine) -> list[Path]:
    """Outputs of ``fpem identify --volumetric-efficiency`` (Figure A.6)."""
    plt = _plt()
    coef = [float(c) for c in fit.coefficients]
    prov = provenance(log_path, "linear least-squares cubic (eq. A.1)", fit.rms ** 2,
                      int(fit.speed.size), ["intake.volumetric_efficiency"], engine.source)
    toml_text = _engine_file(identified, prov, f"{identified.name}: eta_v identified by fpem "
                                               f"identify --volumetric-efficiency from {log_path}")
    fig, ax = plt.subplots(figsize=(7, 4))
    w = np.linspace(min(fit.speed.min(), 60.0), max(fit.speed.max(), 160.0), 200)
    ax.plot(fit.speed, fit.eta, "o", color="k", ms=4, label="steady points of the log")
    ax.plot(w, np.polyval(coef[::-1], w), "-", color="tab:blue",
            label=f"fitted cubic (RMS {fit.rms:.4f})")
    ax.plot(w, np.polyval(list(fit.initial)[::-1], w), "--", color="tab:orange",
            label="initial (engine file)")
    ax.set_xlabel("crank speed (rad/s)")
    ax.set_ylabel("volumetric efficiency eta_v")
    ax.set_title("Volumetric efficiency and data points (thesis Figure A.6)")
    ax.legend(loc="best")
    fig.tight_layout()
    png = _png(fig)
    plt.close(fig)
    metrics = {"engine": engine.name, "parameters": {"intake.volumetric_efficiency": {
        "initial": [float(c) for c in fit.initial], "identified": coef}},
        "fit": {"tuning": {"volumetric_efficiency": {
            "rmse": fit.rms, "nrmse": fit.rms / (float(np.ptp(fit.eta)) or 1.0),
            "rmse_plain": fit.rms_plain}}, "validation": {}},
        "method": "linear least-squares cubic (eq. A.1)", "evaluations": int(fit.speed.size),
        "points": [{"speed": float(a), "eta_v": float(b), "manifold_pressure": float(c),
                    "throttle_deg": float(d)} for a, b, c, d in
                   zip(fit.speed, fit.eta, fit.manifold_pressure, fit.throttle_deg)],
        "log": str(log_path), "date": prov["date"]}
    md = [f"# Volumetric efficiency of {engine.name} (eq. A.1)", "",
          f"Log `{log_path}`: {fit.speed.size} steady points, cubic fitted by linear least "
          f"squares. RMS {fit.rms:.5f} (sqrt(SSE / (n - 4)), as Matlab's curve fitting "
          f"toolbox reports it; the thesis's Figure A.6 gives 0.0081); "
          f"sqrt(SSE / n) = {fit.rms_plain:.5f}.", "",
          "| coefficient | initial | identified |", "|---|---|---|"]
    for k in range(4):
        md.append(f"| b{k} | {fit.initial[k]:.6g} | {coef[k]:.6g} |")
    md += ["", "| speed (rad/s) | manifold pressure (kPa) | throttle (deg) | eta_v |",
           "|---|---|---|---|"]
    for a, b, c, d in zip(fit.speed, fit.manifold_pressure, fit.throttle_deg, fit.eta):
        md.append(f"| {a:.2f} | {b / 1e3:.2f} | {c:.2f} | {d:.4f} |")
    files = {"identified.toml": toml_text, "report.md": "\n".join(md) + "\n",
             "report.html": _html(f"eta_v of {engine.name}", md,
                                  [("eta_v and data points (Figure A.6)", png)]),
             "metrics.json": _json_text(metrics)}
    _check_loads(toml_text)
    return _atomic(Path(out_dir), files)
