"""The argument parser of the ``fpem`` command line: every command, its options, its help.

Only :mod:`fpem.cli` imports this module; it hands in the function that runs each command
(``build_parser({"validate": run_validate, ...})``), so the parser knows nothing of the work.

Every command takes its engine the same way: ``--engine NAME|FILE`` (a shipped engine's
name from ``fpem engines``, or a definition file anywhere), thesis_i4 when left out.
``generate`` and ``derive`` also take it as their first argument, as they always did.
"""

from __future__ import annotations

import argparse
import textwrap
from typing import Callable, Mapping

from fpem._version import __version__

__all__ = ["build_parser", "COMMANDS"]

#: One line per command, in the order ``fpem --help`` lists them.
COMMANDS = {
    "engines": "list the shipped engines (their names work wherever an engine is asked for)",
    "simulate": "run a whole-engine scenario of the thesis and plot it",
    "steady": "print the steady operating point of an engine at a crank speed",
    "validate": "cross-validate the engine model against Pinocchio and MuJoCo",
    "sweep": "evaluate a grid or random design of engine variants",
    "misfire": "detect misfires from crank-wheel edge times or a real capture",
    "wheel": "crank wheels: list the presets, decode a real crank capture",
    "cranking": "a cranking engine: fit it to a real crank capture, or simulate it",
    "identify": "tune an engine's parameters on a logged run (thesis Appendix A)",
    "fmu": "write an FMI 2.0 co-simulation FMU of an engine",
    "generate": "write the URDF and MJCF model files of an engine",
    "derive": "print the symbolic equations of motion (f, g_tau, g_b) of an engine",
}

_ENGINE_HELP = ("a shipped engine's name (fpem engines) or an engine definition file "
                "(TOML) anywhere on disk (default: thesis_i4)")

_FORMAT = argparse.RawDescriptionHelpFormatter


def build_parser(run: Mapping[str, Callable]) -> argparse.ArgumentParser:
    """The parser; ``run[name]`` becomes ``args.func`` of command ``name``."""
    p = argparse.ArgumentParser(
        prog="fpem", formatter_class=_FORMAT,
        description=textwrap.fill(
            "fpem: the First-Principle based Engine Model of a gasoline engine "
            "(crank-rod-piston dynamics, combustion, air path), its scenarios and its "
            "cross-validation.", 79),
        epilog="examples:\n  fpem simulate --scenario square-wave\n"
               "  fpem steady --speed 100\n  fpem validate --quick\n\n"
               "fpem COMMAND --help describes a command; docs/ has the guides.")
    p.add_argument("--version", action="version", version=f"fpem {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           title="commands")
    for name in COMMANDS:
        _BUILDERS[name](sub).set_defaults(func=run[name])
    return p


def _command(sub, name: str, description: str, examples: list[str]):
    return sub.add_parser(name, help=COMMANDS[name], formatter_class=_FORMAT,
                          description=textwrap.fill(description, 79),
                          epilog="examples:\n" + "\n".join(f"  {e}" for e in examples))


def _engine_option(parser, *, positional: bool = False) -> None:
    parser.add_argument("--engine", metavar="NAME|FILE", help=_ENGINE_HELP)
    if positional:
        parser.add_argument("file", metavar="ENGINE", nargs="?",
                            help="the same as --engine (the older form)")


def _parser_engines(sub):
    e = _command(sub, "engines", "List the engines shipped with fpem: their names work "
                 "wherever a command asks for an engine. With an engine, or --details for "
                 "every one: each cylinder's throw, bank, TDC and firing angle and the "
                 "firing intervals.", ["fpem engines", "fpem engines --paths",
                                       "fpem engines v6_60", "fpem engines --details"])
    e.add_argument("engine", nargs="?", metavar="NAME|FILE",
                   help="one engine (a shipped name or any file): its cylinders' throws, "
                        "banks, TDCs, firing angles and firing intervals")
    e.add_argument("--details", action="store_true",
                   help="the same table for every shipped engine")
    e.add_argument("--paths", action="store_true", help="print each definition's path "
                   "instead of its title")
    return e


def _parser_validate(sub):
    v = _command(sub, "validate", "Cross-validate the engine model (FPEM) against Pinocchio "
                 "and MuJoCo: accelerations, joint reactions, trajectories and published "
                 "figures, each against a stated tolerance. Writes report.md, report.html, "
                 "metrics.json and junit.xml; exit 0 when every check passes, 1 when one "
                 "fails.", ["fpem validate", "fpem validate --quick",
                            "fpem validate --engine v6_60 --out reports/v6",
                            "fpem validate --all"])
    _engine_option(v)
    v.add_argument("--all", action="store_true",
                   help="every shipped engine (fpem engines), one report folder each")
    v.add_argument("--out", metavar="DIR",
                   help="report folder, replaced whole at the end (default: "
                        "reports/validation, with --quick reports/validation-quick)")
    v.add_argument("--sensitivity", nargs="*", metavar="ENGINE",
                   help="also rerun the checks with the FPEM given known small errors and "
                        "report which each check detects (docs/validation.md); on every "
                        "engine of the run, or only on the ENGINEs named (e.g. --all "
                        "--sensitivity thesis_i4)")
    v.add_argument("--quick", action="store_true", help="a smoke run of some seconds (e.g. "
                   "of an installation): fewer states, 50 ms trajectories, no whole-engine "
                   "checks and no rendering; not the validation")
    return v


def _parser_generate(sub):
    g = _command(sub, "generate", "Write the URDF and MJCF model files of an engine "
                 "(the rigid-body models Pinocchio and MuJoCo load).",
                 ["fpem generate --engine inline3 --out models-inline3",
                  "fpem generate models/engines/thesis_i4.toml"])
    _engine_option(g, positional=True)
    g.add_argument("--out", metavar="DIR", help="folder for both files (default: models/urdf "
                   "and models/mjcf in the working directory)")
    return g


def _parser_simulate(sub):
    s = _command(sub, "simulate", "Run a whole-engine scenario (the thesis's figures of "
                 "chapters 3 and 4, and an idle speed controller) and write its plots, "
                 "traces, summary.json and an OBD-like log.csv.",
                 ["fpem simulate --list", "fpem simulate --scenario square-wave",
                  "fpem simulate staircase",
                  "fpem simulate --scenario misfire-single --engine inline3 --out runs/m1",
                  "fpem simulate --scenario large-steps --grid-error",
                  "fpem simulate square-wave --step-deg 6 --grid-error"])
    s.add_argument("--scenario", metavar="NAME", help="scenario to run (see --list)")
    s.add_argument("scenario_name", metavar="SCENARIO", nargs="?",
                   help="the same as --scenario (`fpem simulate square-wave`)")
    s.add_argument("--list", action="store_true",
                   help="print every scenario with a one-line description")
    _engine_option(s)
    s.add_argument("--out", metavar="DIR",
                   help="result folder (default: reports/simulate/NAME)")
    s.add_argument("--logger-noise", action="store_true",
                   help="log.csv with OBD-like noise, quantisation and time-stamp jitter")
    s.add_argument("--log-period", type=float, default=None, metavar="S",
                   help="seconds per polling round of log.csv (each channel once per round; "
                        "default 0.05: 20 Hz, fast enough for `fpem identify` to recover "
                        "the engine within 1 %%; 0.1 is a slow OBD-II logger)")
    s.add_argument("--grid-error", action="store_true",
                   help="also run every simulation on half the crank-angle step and report "
                        "the estimated grid error of speed and manifold pressure (printed "
                        "and in summary.json; about twice the run time)")
    s.add_argument("--step-deg", type=float, default=None, metavar="DEG",
                   help="crank-angle step of every simulation of the scenario, deg CA "
                        "(dividing 720; default each one's own: 2, fluctuation 0.5, the "
                        "misfires 1); coarser is faster, --grid-error says what it costs")
    return s


def _parser_fmu(sub):
    f = _command(sub, "fmu", "Write an FMI 2.0 co-simulation FMU of an engine (inputs "
                 "throttle, spark and load; outputs crank speed, manifold pressure, crank angle, "
                 "cylinder pressures and rod forces). The FMU runs fpem in the Python of the "
                 "machine that imports it.",
                 ["fpem fmu", "fpem fmu --engine inline3 --out build/inline3.fmu"])
    _engine_option(f)
    f.add_argument("--out", metavar="ENGINE.fmu",
                   help="FMU file (default: the engine's file name with .fmu, here)")
    return f


def _parser_misfire(sub):
    m = _command(sub, "misfire", "Detect misfires from the edge times of a crank wheel "
                 "and a cam signal: the energy the crank loses over each firing interval, "
                 "judged against its neighbours, gives an index per firing and a count per "
                 "cylinder. Writes misfires.json and misfire_index.png.",
                 ["fpem misfire --edges reports/simulate/misfire-single/edges.csv "
                  "--wheel 12-1 --gap-deg 90"])
    _engine_option(m)
    m.add_argument("--edges", metavar="CAPTURE", required=True,
                   help="edge file (t, cam) or a real capture (logic analyzer, tooth logger)")
    m.add_argument("--wheel", metavar="WHEEL", required=True,
                   help="crank wheel: N-M (e.g. 12-1, 60-2), a preset or a TOML file")
    m.add_argument("--gap-deg", metavar="DEG", type=float,
                   help="crank angle of the first tooth after the gap, deg (N-M wheels)")
    m.add_argument("--tdc-deg", metavar="DEG", type=float,
                   help="wheel angle of cylinder 1's firing TDC, deg (any wheel)")
    m.add_argument("--channel", metavar="NAME", help="crank channel of a capture")
    m.add_argument("--cam-channel", metavar="NAME", help="cam channel of a capture")
    m.add_argument("--learn-tooth-errors", action="store_true",
                   help="learn the wheel's tooth errors from the capture and correct them")
    m.add_argument("--threshold", type=float, default=None,
                   help="misfire index threshold (default 1.0)")
    m.add_argument("--out", metavar="DIR", default="reports/misfire",
                   help="folder for misfires.json and the plot (default: reports/misfire)")
    return m


def _parser_identify(sub):
    i = _command(sub, "identify", "Tune an engine's parameters on a logged run (thesis "
                 "Appendix A): step 1 fits the intake on the manifold pressure, step 2 the "
                 "friction on the crank speed. Writes identified.toml, report.md, "
                 "report.html and metrics.json.",
                 ["fpem identify --log reports/simulate/square-wave/log.csv",
                  "fpem identify --log run.csv --parameters friction.a0,friction.a2"])
    _engine_option(i)
    i.add_argument("--log", metavar="TUNING", required=True, help="tuning log (.csv or .mf4)")
    i.add_argument("--validation-log", metavar="LOG", help="log to validate the result on")
    i.add_argument("--method", choices=["nelder-mead", "least-squares"], default="nelder-mead",
                   help="optimiser (default nelder-mead, the thesis's)")
    i.add_argument("--parameters", metavar="A,B,C",
                   help="free section.key names (default: step 1 intake.discharge_coefficient,"
                        " intake.idle_air_mass_flow; step 2 friction.a0, friction.a2)")
    i.add_argument("--volumetric-efficiency", action="store_true",
                   help="fit the eta_v cubic (eq. A.1) from the log's steady points instead")
    i.add_argument("--step-deg", type=float, default=4.0,
                   help="crank-angle step of the whole-engine runs, deg (default 4)")
    i.add_argument("--max-evaluations", type=int, default=400,
                   help="model evaluations per step at most (default 400)")
    i.add_argument("--out", metavar="DIR", default="reports/identify",
                   help="output folder (default: reports/identify)")
    return i


def _parser_steady(sub):
    st = _command(sub, "steady", "The steady operating point at a crank speed: throttle, "
                  "manifold pressure, air and fuel flow, spark, mean effective pressures, "
                  "efficiency, peak pressure and the speed's pattern over a cycle; one JSON "
                  "object, or a table with several speeds.",
                  ["fpem steady --speed 100", "fpem steady --speed 75 100 150 --table",
                   "fpem steady --engine inline3 --speed 120 --load 20"])
    _engine_option(st)
    st.add_argument("--speed", metavar="W", type=float, nargs="+", required=True,
                    help="crank speed, rad/s (several with --table)")
    st.add_argument("--load", metavar="N_M", type=float,
                    help="load torque, N m (default: the engine's [load] section)")
    st.add_argument("--spark-advance-deg", metavar="D", type=float,
                    help="spark advance, deg before TDC (default: the engine's [spark] map)")
    st.add_argument("--table", action="store_true", help="a text table, one row per speed")
    return st


def _parser_derive(sub):
    d = _command(sub, "derive", "Derive the reduced equations of motion of an engine with "
                 "sympy (thesis eq. 4.17: omega' = f + g_tau tau + g_b F) and print them as "
                 "text or LaTeX.",
                 ["fpem derive --engine thesis_lumped",
                  "fpem derive --engine inline3 --format latex --standalone --out i3.tex"])
    _engine_option(d, positional=True)
    d.add_argument("--format", choices=["text", "latex"], default="text",
                   help="plain text or LaTeX math (default: text)")
    d.add_argument("--standalone", action="store_true",
                   help="with --format latex: a whole document that pdflatex compiles as it is")
    d.add_argument("--out", metavar="FILE", help="write to FILE instead of standard output")
    return d


def _parser_sweep(sub):
    w = _command(sub, "sweep", "Evaluate a grid or random design of engine variants (any "
                 "number of the definition, section.key) at a steady speed or in a scenario;"
                 " writes sweep.parquet, sweep.csv, plots and sweep.json. The number of "
                 "variants and the memory and time they take are stated first.",
                 ["fpem sweep --param rod.length=0.13:0.16:4 --steady 150",
                  "fpem sweep --param crankshaft.inertia=0.08:0.12 --random 20 "
                  "--scenario misfire-single --workers 2"])
    _engine_option(w)
    w.add_argument("--param", metavar="KEY=START:STOP:N", action="append", default=[],
                   help="a dotted engine key and its range, e.g. rod.length=0.13:0.16:4 "
                        "(repeat for more; N may be left out with --random)")
    w.add_argument("--random", metavar="N", type=int,
                   help="N random points in the box of the ranges instead of the grid")
    w.add_argument("--seed", metavar="S", type=int, default=0,
                   help="seed of --random (default 0)")
    mode = w.add_mutually_exclusive_group(required=True)
    mode.add_argument("--steady", metavar="SPEED", type=float,
                      help="operating point: the steady state at SPEED rad/s")
    mode.add_argument("--scenario", metavar="NAME", help="run a scenario and summarise it")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="a Dask distributed scheduler (default: local processes)")
    w.add_argument("--workers", metavar="N", type=int,
                   help="local processes (default: one per CPU; 1 runs serially)")
    w.add_argument("--out", metavar="DIR", default="reports/sweep",
                   help="output folder (default: reports/sweep)")
    w.add_argument("--force", action="store_true",
                   help="start a sweep that needs more memory than is free or more than a "
                        "day (the command states the size and refuses it otherwise)")
    return w


def _parser_wheel(sub):
    w = _command(sub, "wheel", "Crank wheels as data: list the presets with their teeth and "
                 "synchronisation windows, or decode a logic-analyzer, tooth-logger or fpem "
                 "edge file the way an engine controller does (tooth by tooth) and with a "
                 "robust whole-capture decoder. decode writes decode.json, teeth.csv and "
                 "speed.png.",
                 ["fpem wheel list",
                  "fpem wheel decode tests/data/crank-captures/4b11-running.csv "
                  "--wheel 36-2-1 --out reports/wheel"])
    ws = w.add_subparsers(dest="wheel_command", required=True, metavar="{list,decode}",
                          help="list: the presets; decode: decode a capture")
    ws.add_parser("list", help="the wheel presets, their teeth and sync windows")
    d = ws.add_parser("decode", help="decode a logic-analyzer, tooth-logger or edge file")
    d.add_argument("capture", metavar="CAPTURE", help="capture file (.csv, .teeth)")
    d.add_argument("--wheel", required=True, metavar="WHEEL",
                   help="N-M, a preset (fpem wheel list) or a TOML file with teeth_deg")
    d.add_argument("--channel", metavar="NAME", help="crank channel by name or index "
                   "(default: Primary, crank, Channel 0 or the first)")
    d.add_argument("--cam-channel", metavar="NAME", help="cam channel (for the 720 deg phase)")
    d.add_argument("--tdc-deg", metavar="DEG", type=float,
                   help="wheel angle of cylinder 1's firing TDC, deg")
    d.add_argument("--decoder", choices=["robust", "controller"], default="robust",
                   help="whose teeth go to teeth.csv (both run; default robust)")
    d.add_argument("--min-pulse-us", metavar="US", type=float, default=10.0,
                   help="shorter pulses are glitches, us (default 10)")
    d.add_argument("--out", metavar="DIR", default="reports/wheel",
                   help="folder for decode.json, teeth.csv, speed.png (default reports/wheel)")
    return w


def _parser_cranking(sub):
    c = _command(sub, "cranking", "The engine turned by its starter, no fuel: the FPEM "
                 "mechanism against the compression of its cylinders (spark plugs in or out) "
                 "and the friction at cranking speed. fit decodes a real crank capture and "
                 "fits the inertia, the starter line, the friction and the compression "
                 "(fitted.toml, fit.json, fit.png); simulate runs an engine from rest "
                 "(speed.csv, summary.json, speed.png).",
                 ["fpem cranking fit tests/data/crank-captures/6g75-withsparkplugs-cranking.csv "
                  "--wheel 36-2-1-1 --engine mitsubishi_6g75 --out reports/cranking-fit",
                  "fpem cranking simulate --engine reports/cranking-fit/fitted.toml "
                  "--plugs out --out reports/cranking-out"])
    cs = c.add_subparsers(dest="cranking_command", required=True, metavar="{fit,simulate}",
                          help="fit: fit to a capture; simulate: run from rest")
    f = cs.add_parser("fit", help="fit a cranking engine to a real crank capture")
    f.add_argument("capture", metavar="CAPTURE", help="capture file (.csv, .teeth)")
    f.add_argument("--wheel", required=True, metavar="WHEEL",
                   help="N-M, a preset (fpem wheel list) or a TOML file with teeth_deg")
    _engine_option(f)
    f.add_argument("--channel", metavar="NAME", help="crank channel by name or index")
    f.add_argument("--plugs", choices=["in", "out"], default="in",
                   help="spark plugs of the capture (default in)")
    f.add_argument("--out", metavar="DIR", default="reports/cranking-fit",
                   help="folder for fitted.toml, fit.json, fit.png")
    s = cs.add_parser("simulate", help="run a cranking engine from rest")
    _engine_option(s)
    s.add_argument("--plugs", choices=["in", "out"], default="in",
                   help="spark plugs in (compression) or out (default in)")
    s.add_argument("--duration", metavar="S", type=float, default=5.0,
                   help="simulated time, s (default 5)")
    s.add_argument("--compare", metavar="CAPTURE",
                   help="a real capture of the same engine: its teeth measured against the "
                        "model's at the same angles (compare.json; needs --wheel)")
    s.add_argument("--wheel", metavar="WHEEL", help="the capture's crank wheel")
    s.add_argument("--channel", metavar="NAME", help="crank channel of the capture")
    s.add_argument("--out", metavar="DIR", default="reports/cranking",
                   help="folder for speed.csv, summary.json, speed.png")
    return c


_BUILDERS = {
    "engines": _parser_engines, "simulate": _parser_simulate, "steady": _parser_steady,
    "validate": _parser_validate, "sweep": _parser_sweep, "misfire": _parser_misfire,
    "identify": _parser_identify, "fmu": _parser_fmu, "generate": _parser_generate,
    "derive": _parser_derive, "wheel": _parser_wheel, "cranking": _parser_cranking,
}
