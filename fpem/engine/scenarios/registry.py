"""Whole-engine scenarios of the thesis (sections 3.4 and 4.4): runs, plots and traces.

``fpem simulate --list`` prints the scenario names; ``fpem simulate --scenario NAME
[--engine FILE] [--out DIR]`` runs one and writes its PNG figures, a CSV of the traces per
run and ``summary.json`` (the figures the plots show, as numbers) into ``DIR`` (default
``reports/simulate/NAME``).  The folder is written complete or not at all: everything goes
into a temporary folder beside it, which replaces ``DIR`` only when the run succeeded.

Operating points are set by speed, not by throttle angle: the throttle whose mean-value
steady state runs at a target speed (:func:`fpem.engine.operating.steady.throttle_for_speed`) is
found for the engine at hand, so a scenario means the same on any engine definition.  The
thesis's speed range is Appendix A's 75 (idle) to about 150 rad/s.  See docs/scenarios.md.
"""

from __future__ import annotations

import difflib
import shutil
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fpem.definition import Engine, load_engine
from fpem.engine.commands.inputs import EngineStallError
from fpem.engine.march import grid_error
from fpem.engine.march.crank_grid import grid_steps
from fpem.engine.scenarios.common import _RUNS, _STEP
from fpem.outputs import json_text, make_temp_dir, replace_folder
from fpem.engine.scenarios.runs import (_design_variation, _fluctuation, _fpem_vs_mvem,
                                        _misfire, _square_wave, _throttle_steps)

__all__ = ["Scenario", "SCENARIOS", "register_scenario", "run_scenario", "run_cli",
           "default_out_dir"]


@dataclass(frozen=True)
class Scenario:
    """One scenario: a name, what it reproduces, and the function that runs it.

    ``run(engine, folder, progress)`` writes its files into ``folder`` and returns the
    summary (JSON-serialisable).
    """

    name: str
    title: str
    figures: str
    description: str
    run: Callable[[Engine, Path, bool], dict]
    #: What to change when the engine stalls in this scenario (``fpem simulate`` says it).
    stall_advice: str = ("its torque could not carry the friction and the load: give it "
                         "less load ([load] torque), less friction ([friction]) or more "
                         "crank inertia ([crankshaft] inertia)")


#: The advice of the misfire scenarios: a cylinder that does not burn.
_MISFIRE_STALL = ("with cylinder 1 not burning, the engine could not keep the crank "
                  "turning against the friction and the load: give the "
                  "engine more crank inertia ([crankshaft] inertia) to ride through the "
                  "missing firings, or less load ([load]), or run the scenario on an engine "
                  "with more cylinders")


SCENARIOS: dict[str, Scenario] = {s.name: s for s in [
    Scenario("square-wave", "Square-wave throttle between idle and 150 rad/s",
             "3.11-3.13, 4.7",
             "throttle, manifold pressure and crank speed for a square-wave throttle that "
             "moves the speed between 75 and 150 rad/s", _square_wave),
    Scenario("staircase", "Staircase throttle up and down", "3.14, 4.8",
             "throttle steps through 75, 95, 115, 135, 150 rad/s and back",
             _throttle_steps("staircase", (75.0, 95.0, 115.0, 135.0, 150.0, 135.0, 115.0,
                                           95.0, 75.0), 3.0,
                             "Staircase throttle up and down (thesis Figure 4.8)",
                             "staircase.png")),
    Scenario("large-steps", "Large throttle steps", "3.15, 4.11",
             "steps from idle to 250 and 300 rad/s and back",
             _throttle_steps("large-steps", (75.0, 250.0, 75.0, 300.0, 75.0), 4.0,
                             "Large throttle steps (thesis Figure 4.11)", "large_steps.png")),
    Scenario("fluctuation", "Speed fluctuation over two cycles", "3.17, 4.9, 4.10",
             "magnified speed with the firing TDCs marked, crank angle, rod 1 tension, "
             "piston positions; cylinder pressures", _fluctuation),
    Scenario("design-variation", "Rod length and crank radius changed", "3.16",
             "speed profiles of the baseline and a modified slider-crank, same throttle",
             _design_variation),
    Scenario("misfire-persistent", "One cylinder misfiring in every cycle", "4.12",
             "cylinder 1 never burns; speed and speed change per firing", _misfire("persistent"),
             _MISFIRE_STALL),
    Scenario("misfire-single", "A single intermittent misfire", "3.19, 4.13a",
             "cylinder 1 misses one burn, and the engine recovers", _misfire("single"),
             _MISFIRE_STALL),
    Scenario("misfire-consecutive", "Two consecutive misfires", "4.13b",
             "cylinder 1 misses two burns in a row", _misfire("consecutive"),
             _MISFIRE_STALL),
    Scenario("fpem-vs-mvem", "FPEM (b and a) against the MVEM", "Tables 3.5, 4.4",
             "the three realizations on the same square-wave throttle", _fpem_vs_mvem),
]}


def register_scenario(scenario: Scenario) -> None:
    """Add a scenario defined in a higher layer (``fpem.control`` registers
    ``idle-speed-control`` when it is imported; the CLI imports it before the lookup).

    Raises
    ------
    ValueError
        Another scenario already has that name.
    """
    known = SCENARIOS.get(scenario.name)
    if known is not None and known != scenario:
        raise ValueError(f"scenario {scenario.name!r} is already registered")
    SCENARIOS[scenario.name] = scenario


def default_out_dir(name: str) -> Path:
    """``reports/simulate/NAME``."""
    return Path("reports") / "simulate" / name


def run_scenario(name: str, engine: Engine | str | Path | None = None,
                 out_dir: str | Path | None = None, *, progress: bool = True,
                 after_run: Callable[[Path, list], None] | None = None,
                 step_deg: float | None = None) -> dict:
    """Run scenario ``name`` and write its files into ``out_dir``.

    Parameters
    ----------
    name : str
        A key of :data:`SCENARIOS`.
    engine : Engine or path, optional
        Default ``models/engines/thesis_i4.toml``.
    out_dir : path, optional
        Default :func:`default_out_dir`.  Replaced as a whole when the run succeeds;
        untouched when it fails.
    progress : bool
        Progress lines on stderr.
    after_run : callable, optional
        ``after_run(folder, runs)`` writes more files into the (temporary) folder after the
        scenario ran; ``runs`` lists its simulations as ``(label, params, inputs, result)``
        (``fpem simulate`` writes the OBD-like ``log.csv`` this way).
    step_deg : float, optional
        The crank-angle step (deg CA, dividing 720) of every run of the scenario on the
        crank-angle grid, instead of each run's own (2 deg; ``fluctuation`` 0.5, the
        misfires 1); the summary's ``step_deg`` says which was asked.  The closed loop of
        ``idle-speed-control`` is not on the grid (an ODE solver's steps) and keeps them.

    Returns
    -------
    dict
        The summary also written to ``summary.json``, with ``files`` (names written).

    Raises
    ------
    KeyError
        Unknown scenario (the message lists the valid names).
    ValueError
        The engine cannot run the scenario (e.g. no throttle in its range reaches a target
        speed).
    """
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}")
    if step_deg is not None:
        grid_steps(step_deg)                   # ValueError naming step_deg, before any work
    from fpem.shipped import default_engine_path
    if engine is None:
        engine = default_engine_path()
    if not isinstance(engine, Engine):
        engine = load_engine(engine)
    out = Path(out_dir) if out_dir is not None else default_out_dir(name)
    missing = [d for d in [out.parent, *out.parent.parents] if not d.exists()]
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")      # the umask's permissions
    ok = False
    try:
        token = _STEP.set(None if step_deg is None else float(step_deg))
        try:
            summary = _run_into(tmp, name, engine, progress, after_run)
        finally:
            _STEP.reset(token)
        replace_folder(tmp, out)
        ok = True
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if not ok:
            for d in missing:                   # folders this call created, innermost first
                try:
                    d.rmdir()
                except OSError:
                    break
    return summary


def _run_into(tmp: Path, name: str, engine: Engine, progress: bool,
              after_run: Callable[[Path, list], None] | None) -> dict:
    """Run scenario ``name`` with its files written into ``tmp``, then ``after_run``'s,
    then ``summary.json``; returns the summary."""
    scenario = SCENARIOS[name]
    wall = _time.perf_counter()
    runs: list = []
    token = _RUNS.set(runs)
    try:
        summary = scenario.run(engine, tmp, progress)
    finally:
        _RUNS.reset(token)
    if after_run is not None:
        after_run(tmp, runs)
    # each simulation's grid error, when asked for (fpem.engine.march.grid_error.requested)
    errors: dict = {}
    for label, _, _, r in runs:
        if "grid_error" in r.info:
            key = label if label not in errors else f"{label} ({len(errors) + 1})"
            errors[key] = r.info["grid_error"]
    if errors:
        summary["grid_error"] = errors
    summary = dict(scenario=name, title=scenario.title, thesis_figures=scenario.figures,
                   engine=engine.name, engine_source=str(engine.source), step_deg=_STEP.get(),
                   wall_time_s=_time.perf_counter() - wall, **summary)
    summary["files"] = sorted(p.name for p in tmp.iterdir()) + ["summary.json"]
    (tmp / "summary.json").write_text(json_text(summary, indent=2, default=_json),
                                      encoding="utf-8")
    return summary


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _now(engine: Engine | None) -> str:
    """``now: crank inertia 0.05 kg m^2, load 0 N m`` (the values the stall advice names)."""
    from fpem.shipped import default_engine_path
    engine = engine if engine is not None else load_engine(default_engine_path())
    load = engine.section("load")
    torque = (f"{min(load['torque_points']):g}-{max(load['torque_points']):g} N m over speed"
              if load.get("torque_points") else f"{load.get('torque', 0.0):g} N m")
    return f"now: crank inertia {engine.crankshaft.inertia:g} kg m^2, load {torque}"


def _did_you_mean(name: str) -> str:
    """`` (did you mean 'misfire-single'?)`` for a near miss (``_`` for ``-``, a typo)."""
    near = difflib.get_close_matches(name.replace("_", "-").lower(), list(SCENARIOS), n=1,
                                     cutoff=0.6)
    return f" (did you mean {near[0]!r}?)" if near else ""


def run_cli(args, after_run: Callable[[Path, list], None] | None = None) -> int:
    """The ``fpem simulate`` sub-command (``args.scenario`` or the positional
    ``args.scenario_name``, ``args.list``, ``args.engine``,
    ``args.out``; ``after_run`` as in :func:`run_scenario`).  Bad input raises
    :class:`fpem.cli.UsageError` (exit status 2)."""
    from fpem.errors import UsageError
    given = getattr(args, "scenario_name", None)     # `fpem simulate square-wave`
    if given is not None:
        if args.scenario is not None and args.scenario != given:
            raise UsageError(f"two scenarios given: {given!r} and --scenario "
                             f"{args.scenario!r}; give one")
        args.scenario = given
    if args.list:
        if args.scenario:
            raise UsageError("--list and --scenario exclude each other")
        width = max(len(name) for name in SCENARIOS)
        for name, s in SCENARIOS.items():
            plural = "s" if ("," in s.figures or "-" in s.figures) else ""
            where = (f"thesis Figure{plural} {s.figures}" if s.figures[:1].isdigit() else
                     f"thesis {s.figures}" if s.figures else "beyond the thesis")
            print(f"{name:<{width}}  {s.title} ({where})")
        return 0
    if not args.scenario:
        raise UsageError("give --scenario NAME (or --list for the names)")
    if args.scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {args.scenario!r}{_did_you_mean(args.scenario)}; "
                         f"valid scenarios: {', '.join(SCENARIOS)}")
    step = getattr(args, "step_deg", None)
    if step is not None:
        try:
            grid_steps(step)
        except ValueError as exc:
            raise UsageError(f"--step-deg: {exc}".replace("step_deg: ", "")) from None
    engine = load_engine(args.engine) if args.engine else None     # EngineDefinitionError: 2
    out = Path(args.out) if args.out else default_out_dir(args.scenario)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    try:
        with grid_error.requested(bool(getattr(args, "grid_error", False))):
            summary = run_scenario(args.scenario, engine, out, after_run=after_run,
                                   step_deg=step)
    except EngineStallError as exc:
        from fpem.errors import RunError
        name = engine.name if engine is not None else "thesis-i4"
        kept = f"{out} is unchanged" if out.exists() else f"nothing was written to {out}"
        raise RunError(f"{args.scenario}: {name} stalled at t = {exc.time:.3f} s (the crank "
                       f"speed fell below {exc.min_speed:g} rad/s); "
                       f"{SCENARIOS[args.scenario].stall_advice} ({_now(engine)}); "
                       f"{kept}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    for label, est in summary.get("grid_error", {}).items():
        print(f"{label}: {grid_error.describe(est)}")
    for f in summary["files"]:
        print(f"wrote {out / f}")
    return 0
