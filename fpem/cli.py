"""The ``fpem`` command line: validate, generate, simulate, steady, sweep, misfire, identify,
fmu, derive, engines.

Every sub-command loads its engine through :func:`fpem.load_engine`; a bad definition or
argument prints one line naming the file and key and exits 2, without a traceback.  Wherever
an engine file is accepted, a shipped engine's name (``fpem engines``) is accepted too.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fpem.definition import EngineDefinitionError
from fpem.errors import RunError, UsageError   # one class, also when run as __main__
from fpem.interrupts import EXIT_INTERRUPTED, guard
from fpem.outputs import check_writable, write_atomic
from fpem._version import __version__
from fpem.shipped import (default_engine_path, engine_titles, engines_dir,
                          repository_label, resolve_engine)

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _engine_arg(args) -> str | None:
    """``args.engine`` (an engine file or a shipped engine's name) made the path of its file,
    in place, and returned; left None when not given (the command's own default)."""
    if args.engine is not None:
        args.engine = str(resolve_engine(args.engine))
    return args.engine


def _load(name: str):
    """``(path, Engine)`` of an engine file or a shipped engine's name."""
    from fpem.definition import load_engine
    path = resolve_engine(name)
    return path, load_engine(path)


def _cmd_validate(args) -> int:
    from fpem.validation import runner as validation
    from fpem.validation.state import Sizes
    if args.all and args.engine:
        raise UsageError("--engine and --all exclude each other")
    paths = sorted(engines_dir().glob("*.toml")) if args.all else \
        [resolve_engine(args.engine) if args.engine else default_engine_path()]
    if not paths:
        raise UsageError(f"no engine definitions in {engines_dir()}")
    if args.quick and args.sensitivity is not None:
        raise UsageError("--quick and --sensitivity exclude each other")
    sizes = Sizes.quick() if args.quick else None
    selected = None
    if args.sensitivity == []:          # the flag alone: every engine of the run
        sizes = Sizes(sensitivity=True)
    elif args.sensitivity:
        selected = [resolve_engine(name) for name in args.sensitivity]
        validated = {p.resolve() for p in paths}
        for name, path in zip(args.sensitivity, selected):
            if path.resolve() not in validated:
                raise UsageError(f"--sensitivity {name}: {path} is not validated in this run "
                                 "(give it with --engine, or use --all)")
    return validation.run_cli(paths, check_writable(args.out), sizes=sizes,
                              sensitivity_for=selected)


def _cmd_generate(args) -> int:
    from fpem.modelfiles import files as modelfiles
    path, engine = _load(args.file)
    out = check_writable(args.out) if args.out else None   # default ./models/{urdf,mjcf}
    try:
        written = modelfiles.generate(engine, out_dir=out, stem=path.stem, models_root="models")
    except modelfiles.ModelFileError as exc:       # an --out that is a file, unwritable, ...
        raise UsageError(str(exc)) from exc
    for file in written:
        print(f"wrote {file}")
    return EXIT_OK


def _cmd_simulate(args) -> int:
    import fpem.control  # noqa: F401  (registers the idle-speed-control scenario)
    from fpem.engine import scenarios
    from fpem.measurements.simulated import scenario_writer
    if args.out:
        check_writable(args.out)
    _engine_arg(args)
    return scenarios.run_cli(args, after_run=scenario_writer(noise=args.logger_noise))


def _cmd_misfire(args) -> int:
    from fpem.measurements.commands import run_misfire
    check_writable(args.out)
    _engine_arg(args)
    return run_misfire(args)


def _cmd_identify(args) -> int:
    from fpem.measurements.commands import run_identify
    check_writable(args.out)
    _engine_arg(args)
    return run_identify(args)


def _cmd_fmu(args) -> int:
    from fpem.control import fmu
    _engine_arg(args)
    return fmu.run_cli(args)


def _cmd_derive(args) -> int:
    from fpem.mechanism.symbolic.printing import export
    if args.standalone and args.format != "latex":
        raise UsageError("--standalone makes a LaTeX document: give --format latex")
    if args.out:
        check_writable(args.out, folder=False)
    _, engine = _load(args.file)
    text = export(engine, fmt=args.format, standalone=args.standalone)
    if args.out:
        write_atomic(args.out, text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from fpem.sweep import runner as sweep
    _engine_arg(args)
    return sweep.run_cli(args)


def _cmd_engines(args) -> int:
    from fpem.definition import load_engine
    from fpem.mechanism.phasing import describe_firing
    if args.engine is not None or args.details:
        paths = [resolve_engine(args.engine)] if args.engine is not None else \
            [engines_dir() / f"{name}.toml" for name in engine_titles()]
        for k, path in enumerate(paths):
            engine = load_engine(path)
            print(("\n" if k else "") + f"{path.stem}: {engine.title} "
                  f"({repository_label(path) or path})")
            print(describe_firing(engine))
        return EXIT_OK
    titles = engine_titles()
    width = max(map(len, titles), default=0)
    for name, title in titles.items():
        where = engines_dir() / f"{name}.toml"
        print(f"{name:<{width}}  {where if args.paths else title}")
    return EXIT_OK


def _cmd_steady(args) -> int:
    from fpem.engine.operating_point import run_steady
    return run_steady(_engine_arg(args), args.speed, load_torque=args.load,
                      spark_advance_deg=args.spark_advance_deg, table=args.table)


def build_parser() -> argparse.ArgumentParser:
    summary = __doc__.splitlines()[0].replace("``", "")      # no reST markup in --help
    p = argparse.ArgumentParser(prog="fpem", description=summary)
    p.add_argument("--version", action="version", version=f"fpem {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    _parser_validate(sub)
    _parser_generate(sub)
    _parser_simulate(sub)
    _parser_fmu(sub)
    _parser_misfire(sub)
    _parser_identify(sub)
    _parser_steady(sub)
    _parser_derive(sub)
    _parser_sweep(sub)
    _parser_engines(sub)
    return p


def _parser_validate(sub) -> None:
    """The `fpem validate` sub-command."""
    v = sub.add_parser("validate", help="cross-validate the FPEM against Pinocchio and MuJoCo")
    v.add_argument("--engine", metavar="FILE",
                   help="engine definition file, anywhere on disk, or a shipped engine's "
                        "name (default: thesis_i4)")
    v.add_argument("--all", action="store_true",
                   help="every shipped engine (fpem engines), one report folder each")
    v.add_argument("--out", metavar="DIR", default="reports/validation",
                   help="report folder, replaced whole at the end (default: reports/validation)")
    v.add_argument("--sensitivity", nargs="*", metavar="ENGINE",
                   help="also rerun the checks with the FPEM given known small errors and "
                        "report which each check detects (docs/validation.md); on every "
                        "engine of the run, or only on the ENGINEs named (e.g. --all "
                        "--sensitivity thesis_i4)")
    v.add_argument("--quick", action="store_true", help="a few-second smoke run (e.g. of an "
                   "installation): fewer states, 50 ms trajectories, no whole-engine checks "
                   "and no rendering; not the validation")
    v.set_defaults(func=_cmd_validate)


def _parser_generate(sub) -> None:
    """The `fpem generate` sub-command."""
    g = sub.add_parser("generate", help="write URDF and MJCF for an engine definition")
    g.add_argument("file", metavar="FILE",
                   help="engine definition file (TOML) or a shipped engine's name")
    g.add_argument("--out", metavar="DIR", help="folder for both files (default: models/urdf "
                   "and models/mjcf in the working directory)")
    g.set_defaults(func=_cmd_generate)


def _parser_simulate(sub) -> None:
    """The `fpem simulate` sub-command."""
    s = sub.add_parser("simulate", help="run a whole-engine scenario")
    s.add_argument("--scenario", metavar="NAME", help="scenario to run (see --list)")
    s.add_argument("--list", action="store_true",
                   help="print every scenario with a one-line description")
    s.add_argument("--engine", metavar="FILE",
                   help="engine definition file or a shipped engine's name (default: "
                        "thesis_i4)")
    s.add_argument("--out", metavar="DIR",
                   help="result folder (default: reports/simulate/NAME)")
    s.add_argument("--logger-noise", action="store_true",
                   help="log.csv with OBD-like noise, quantisation and time-stamp jitter")
    s.set_defaults(func=_cmd_simulate)


def _parser_fmu(sub) -> None:
    """The `fpem fmu` sub-command."""
    f = sub.add_parser("fmu", help="write an FMI 2.0 co-simulation FMU of an engine")
    f.add_argument("--engine", metavar="FILE", required=True,
                   help="engine definition file or a shipped engine's name")
    f.add_argument("--out", metavar="ENGINE.fmu", help="FMU file (default: ENGINE.fmu here)")
    f.set_defaults(func=_cmd_fmu)


def _parser_misfire(sub) -> None:
    """The `fpem misfire` sub-command."""
    m = sub.add_parser("misfire", help="detect misfires from crank-wheel edge times")
    m.add_argument("--engine", metavar="FILE", help="engine definition or a shipped engine's name "
                   "(default: thesis_i4)")
    m.add_argument("--edges", metavar="EDGES.csv", required=True, help="edge file (t, cam)")
    m.add_argument("--wheel", metavar="N-M", required=True, help="crank wheel, e.g. 12-1, 60-2")
    m.add_argument("--gap-deg", metavar="DEG", type=float, required=True,
                   help="crank angle of the first tooth after the gap, deg")
    m.add_argument("--threshold", type=float, default=None,
                   help="misfire index threshold (default 1.0)")
    m.add_argument("--out", metavar="DIR", default="reports/misfire",
                   help="folder for misfires.json and the plot (default: reports/misfire)")
    m.set_defaults(func=_cmd_misfire)


def _parser_identify(sub) -> None:
    """The `fpem identify` sub-command."""
    i = sub.add_parser("identify", help="tune the model on an engine log (thesis Appendix A)")
    i.add_argument("--engine", metavar="FILE", help="engine definition or a shipped engine's name "
                   "(default: thesis_i4)")
    i.add_argument("--log", metavar="TUNING", required=True, help="tuning log (.csv or .mf4)")
    i.add_argument("--validation-log", metavar="LOG", help="log to validate the result on")
    i.add_argument("--method", choices=["nelder-mead", "least-squares"], default="nelder-mead",
                   help="optimiser (default nelder-mead, the thesis's)")
    i.add_argument("--parameters", metavar="A,B,C",
                   help="free section.key names (default: step 1 intake.discharge_coefficient,"
                        "intake.idle_air_mass_flow; step 2 friction.a0, friction.a2)")
    i.add_argument("--volumetric-efficiency", action="store_true",
                   help="fit the eta_v cubic (eq. A.1) from the log's steady points instead")
    i.add_argument("--step-deg", type=float, default=4.0,
                   help="crank-angle step of the whole-engine runs, deg (default 4)")
    i.add_argument("--max-evaluations", type=int, default=400,
                   help="model evaluations per step at most (default 400)")
    i.add_argument("--out", metavar="DIR", default="reports/identify",
                   help="output folder (default: reports/identify)")
    i.set_defaults(func=_cmd_identify)


def _parser_steady(sub) -> None:
    """The `fpem steady` sub-command."""
    st = sub.add_parser("steady", help="the steady operating point at a crank speed (JSON)")
    st.add_argument("--engine", metavar="FILE", required=True,
                    help="engine definition or a shipped engine's name (fpem engines)")
    st.add_argument("--speed", metavar="W", type=float, nargs="+", required=True,
                    help="crank speed, rad/s (several with --table)")
    st.add_argument("--load", metavar="N_M", type=float,
                    help="load torque, N m (default: the engine's [load] section)")
    st.add_argument("--spark-advance-deg", metavar="D", type=float,
                    help="spark advance, deg before TDC (default: the engine's [spark] map)")
    st.add_argument("--table", action="store_true", help="a text table, one row per speed")
    st.set_defaults(func=_cmd_steady)


def _parser_derive(sub) -> None:
    """The `fpem derive` sub-command."""
    d = sub.add_parser("derive", help="print the symbolic f, g_tau, g_b of an engine")
    d.add_argument("file", metavar="FILE",
                   help="engine definition file (TOML) or a shipped engine's name")
    d.add_argument("--format", choices=["text", "latex"], default="text",
                   help="plain text or LaTeX math (default: text)")
    d.add_argument("--standalone", action="store_true",
                   help="with --format latex: a whole document that pdflatex compiles as it is")
    d.add_argument("--out", metavar="FILE", help="write to FILE instead of standard output")
    d.set_defaults(func=_cmd_derive)


def _parser_sweep(sub) -> None:
    """The `fpem sweep` sub-command."""
    w = sub.add_parser("sweep", help="evaluate a grid or random design of engine variants")
    w.add_argument("--engine", metavar="FILE", default=str(default_engine_path()),
                   help="base engine definition or a shipped engine's name "
                        "(default: thesis_i4)")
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
    w.set_defaults(func=_cmd_sweep)


def _parser_engines(sub) -> None:
    """The `fpem engines` sub-command."""
    e = sub.add_parser("engines", help="list the shipped engines (names usable as FILE)")
    e.add_argument("engine", nargs="?", metavar="NAME|FILE",
                   help="one engine (a shipped name or any file): its cylinders' throws, "
                        "banks, TDCs, firing angles and firing intervals")
    e.add_argument("--details", action="store_true",
                   help="the same table for every shipped engine")
    e.add_argument("--paths", action="store_true", help="print each definition's path "
                   "instead of its title")
    e.set_defaults(func=_cmd_engines)


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (0 done, 1 failed, 2 bad input, 130
    interrupted).  Ctrl-C at any moment stops the run with ``fpem: interrupted`` and leaves
    the previous outputs as they were (:mod:`fpem.interrupts`)."""
    with guard() as state:
        try:
            code = _run(argv)
            if state.interrupted:           # swallowed on the way: stop all the same
                raise KeyboardInterrupt
            return code
        except BaseException as exc:
            # the interrupt, or what an interrupted import or library made of it
            if state.interrupted or isinstance(exc, KeyboardInterrupt):
                print("fpem: interrupted", file=sys.stderr)
                return EXIT_INTERRUPTED
            raise


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    stdout = sys.stdout = _WatchedStdout(sys.stdout)
    try:
        code = args.func(args)
        sys.stdout.flush()                  # a full disk is reported here, not at exit
        return code
    except (EngineDefinitionError, UsageError) as exc:
        print(f"fpem: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunError as exc:                 # the input was fine, the run could not finish
        print(f"fpem: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError, FileExistsError,
            PermissionError) as exc:
        # an --out or FILE argument that names the wrong kind of thing: bad input as well
        text = f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else exc
        print(f"fpem: error: {text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:          # output piped into `head` and the like
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:
        if not stdout.failed:
            raise
        # standard output on a full disk (`> /dev/full`) or a device that fails
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print(f"fpem: error: cannot write to standard output: {exc.strerror or exc}",
              file=sys.stderr)
        return EXIT_FAILED
    finally:
        sys.stdout = stdout._stream


class _WatchedStdout:
    """Standard output that remembers a failed write (a full disk, ``> /dev/full``), so that
    the error is reported as standard output's and not taken for a file's."""

    def __init__(self, stream):
        self._stream, self.failed = stream, False

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError:
            self.failed = True
            raise

    def flush(self):
        try:
            return self._stream.flush()
        except OSError:
            self.failed = True
            raise

    def __getattr__(self, name):
        return getattr(self._stream, name)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
