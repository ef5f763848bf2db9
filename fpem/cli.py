"""The ``fpem`` command line: engines, simulate, steady, validate, sweep, misfire, identify,
fmu, generate, derive (the parser is :mod:`fpem.cli_parser`).

Every command takes its engine as ``--engine NAME|FILE`` (a shipped engine's name or a
definition file; thesis_i4 when left out) and loads it through :func:`fpem.load_engine`.
A bad definition or argument prints one line naming the file and key and exits 2, a run
that cannot finish (an engine that stalls) one line and exits 1, Ctrl-C ``fpem:
interrupted`` and exits 130; never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fpem.cli_parser import build_parser as _build_parser
from fpem.definition import EngineDefinitionError
from fpem.errors import RunError, UsageError   # one class, also when run as __main__
from fpem.interrupts import EXIT_INTERRUPTED, guard
from fpem.outputs import check_writable, write_atomic
from fpem.shipped import (default_engine_path, engine_titles, engines_dir,
                          repository_label, resolve_engine)

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _engine_arg(args, default: bool = True) -> str | None:
    """``args.engine`` (an engine file or a shipped engine's name; the positional ENGINE of
    ``generate`` and ``derive`` the same) made the path of its file, in place, and
    returned; when not given thesis_i4's, or None with ``default=False`` (the command
    applies thesis_i4 itself and may tell the two apart)."""
    given = getattr(args, "file", None)
    if given is not None and args.engine is not None and given != args.engine:
        raise UsageError(f"the engine is given twice ({given} and --engine {args.engine}): "
                         "give it once")
    name = args.engine if args.engine is not None else given
    if name is None and not default:
        return None
    args.engine = str(resolve_engine(name) if name is not None else default_engine_path())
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
    paths = sorted(engines_dir().glob("*.toml")) if args.all else [Path(_engine_arg(args))]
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
    # a smoke run never replaces the full report
    out = args.out or ("reports/validation-quick" if args.quick else "reports/validation")
    return validation.run_cli(paths, check_writable(out), sizes=sizes,
                              sensitivity_for=selected)


def _cmd_generate(args) -> int:
    from fpem.modelfiles import files as modelfiles
    path, engine = _load(_engine_arg(args))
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
    _engine_arg(args, default=False)
    kw = {}
    if args.log_period is not None:
        if not 0.0 < args.log_period <= 10.0:
            raise UsageError(f"--log-period: seconds per polling round, above 0 and at "
                             f"most 10, got {args.log_period:g}")
        kw["period"] = args.log_period
    return scenarios.run_cli(args, after_run=scenario_writer(noise=args.logger_noise, **kw))


def _cmd_misfire(args) -> int:
    from fpem.measurements.commands import run_misfire
    check_writable(args.out)
    _engine_arg(args, default=False)
    return run_misfire(args)


def _cmd_wheel(args) -> int:
    from fpem.measurements.wheel import command as wheel_command
    if args.wheel_command == "list":
        return wheel_command.run_wheel_list(args)
    check_writable(args.out)
    return wheel_command.run_wheel_decode(args)


def _cmd_cranking(args) -> int:
    check_writable(args.out)
    _engine_arg(args)
    if args.cranking_command == "simulate":
        if not args.duration > 0.0 or args.duration > 600.0:
            raise UsageError(f"--duration {args.duration:g}: give a time in (0, 600] s")
        if (args.compare is None) != (args.wheel is None):
            raise UsageError("--compare CAPTURE and --wheel WHEEL go together")
        if args.compare is not None:
            from fpem.measurements.cranking_report import run_simulate_compare
            return run_simulate_compare(args)
        from fpem.engine.cranking.command import run_cranking_simulate
        return run_cranking_simulate(args)
    from fpem.measurements.cranking_report import run_cranking_fit
    return run_cranking_fit(args)


def _cmd_identify(args) -> int:
    from fpem.measurements.commands import run_identify
    check_writable(args.out)
    _engine_arg(args, default=False)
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
    _, engine = _load(_engine_arg(args))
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
    """The parser of every command (:mod:`fpem.cli_parser`), each bound to its function."""
    return _build_parser({
        "validate": _cmd_validate, "generate": _cmd_generate, "simulate": _cmd_simulate,
        "fmu": _cmd_fmu, "misfire": _cmd_misfire, "identify": _cmd_identify,
        "steady": _cmd_steady, "derive": _cmd_derive, "sweep": _cmd_sweep,
        "engines": _cmd_engines, "wheel": _cmd_wheel,
        "cranking": _cmd_cranking})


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


def _unknown_option(parser: argparse.ArgumentParser, argv: list[str]) -> str | None:
    """The first ``--option`` of ``argv`` that its command does not have, with the nearest
    one it has, or None.  (argparse names a missing required option first: ``fpem steady
    --sped 75`` said only that ``--speed`` is required.)"""
    import difflib
    command, known, words = parser, set(parser._option_string_actions), []
    for token in argv:
        if token == "--":
            break
        subs = [a for a in command._actions if isinstance(a, argparse._SubParsersAction)]
        if not token.startswith("-") and subs and token in subs[0].choices:
            command = subs[0].choices[token]
            known = set(command._option_string_actions)
            words.append(token)
            continue
        if token.startswith("--"):
            name = token.split("=", 1)[0]
            matches = [k for k in known if k.startswith(name)]   # argparse's abbreviations
            if name not in known and not matches:
                near = difflib.get_close_matches(name, sorted(known), n=1)
                hint = f" (did you mean {near[0]}?)" if near else ""
                where = " ".join(["fpem", *words])
                return f"{where}: unknown option {name}{hint}; {where} --help lists them"
    return None


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    unknown = _unknown_option(parser, sys.argv[1:] if argv is None else list(argv))
    if unknown is not None:
        print(f"fpem: error: {unknown}", file=sys.stderr)
        return EXIT_BAD_INPUT
    args = parser.parse_args(argv)
    from fpem.mechanism.kernels import compile_notice
    stdout = sys.stdout = _WatchedStdout(sys.stdout)
    try:
        with compile_notice(sys.stderr):        # a line when the kernels compile (cold cache)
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
