"""``fpem validate``: cross-validation of the reduced FPEM against Pinocchio and MuJoCo.

For one engine definition the run compares the closed-form FPEM of :mod:`fpem.mechanism`
with four rigid-body references built from the generated model files
(``pinocchio-urdf``, ``pinocchio-mjcf``, ``mujoco-soft``, ``mujoco-exact``):

1. **crank acceleration** at ``Sizes.n_states`` consistent states (every dead centre of
   every cylinder exactly, the rest on a uniform crank-angle grid over the full turn;
   ``omega`` in +-400 rad/s, crank torque in +-200 N m, piston forces in +-peak gas force);
2. **joint reactions** (piston pin, crank pin, side thrust, rod tension, main bearing) at
   ``Sizes.n_reaction_states`` such states;
3. **trajectories**: a free spin of two and a half revolutions from theta = 0,
   omega = 117 rad/s under a small constant torque (crank angle and the amplitude of the
   speed fluctuation; the fluctuations per 4 pi are counted, thesis Figure 4.3, for
   information), 1 s at 3000 rpm with zero input (crank angle against the
   tight FPEM integration, energy drift), and 1 s driven by the synthetic gas force with a
   load torque equal to the mean indicated torque (crank angle and speed, loop gaps);
4. **published expressions** of the thesis appendices (:mod:`fpem.mechanism.published`):
   informational verdicts, never a failure;
5. **whole-engine checks** of :func:`fpem.validation.whole_engine.engine_cross_validation` when the
   module exists and the engine has a ``[combustion]`` section.

Every check is a :class:`fpem.validation.checks.CheckResult` whose tolerance derives from the
reference's known floor or from the integrator; the reason is stored
beside the figure.  :func:`run_cli` writes the four report files through
:mod:`fpem.validation.report` into a temporary folder beside the output folder and moves them into
place only when everything is written.

This module is the driver: :data:`STEPS` calls one function per check family on a
:class:`fpem.validation.state.RunState` (:mod:`fpem.validation.pointwise`,
:mod:`fpem.validation.reactions`, :mod:`fpem.validation.trajectories`,
:mod:`fpem.validation.published_checks`, the whole-engine step and the rendering); the shared
sample states and laws are in :mod:`fpem.validation.sampling`, the references and their
tolerance reasons in :mod:`fpem.validation.references`.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import shutil
import sys
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

from fpem.definition import Engine, EngineDefinitionError, load_engine
from fpem.mechanism.phasing import firing_order_problem
from fpem.outputs import make_temp_dir, move_into
from fpem.validation.pointwise import pointwise_checks
from fpem.validation.published_checks import published_checks
from fpem.validation.published_results import published_result_checks
from fpem.validation.reactions import reaction_checks, rod_force_plot
from fpem.validation.references import REFERENCES, ReferenceSpec
from fpem.validation.cylinder import cylinder_checks
from fpem.validation.state import Progress, RunState, Sizes, ValidationResult, failed_check
from fpem.validation.trajectories import free_spin_checks, gas_force_checks, zero_input_checks

__all__ = [
    "validate_engine", "run_validation", "run_cli", "STEPS", "FAMILIES", "whole_engine_checks",
    "render_engine", "write_models",
]


#: Exit status of a run (status 2, bad input, is :mod:`fpem.cli`'s).
EXIT_OK, EXIT_FAILED = 0, 1


def whole_engine_checks(run: RunState) -> None:
    """The checks of :mod:`fpem.validation.whole_engine` (engines with ``[combustion]``)."""
    if not run.engine.sections.get("combustion"):
        return
    if not run.sizes.whole_engine:
        run.result.engine_note = "fpem validate --quick leaves the whole-engine checks out"
        return
    from fpem.validation import whole_engine

    def checks_of():
        # one reference per simulator family (ReferenceSpec.whole_engine): the whole-engine
        # runs are long, and the second path of a family adds nothing the mechanism checks
        # do not cover
        refs = [run.refs[s.name] for s in run.specs if s.whole_engine and s.name in run.refs]
        if not refs:
            raise RuntimeError("no reference to run the whole-engine checks on")
        checks = whole_engine.engine_cross_validation(run.engine, refs,
                                                      fpem_engine=run.fpem_engine,
                                                      cache=run.cache,
                                                      progress=not run.quiet)
        if not checks:   # required checks that silently vanish must not pass the run
            raise RuntimeError("engine_cross_validation returned no checks")
        return checks
    run.guarded("engine-cross-validation", "fpem.validation.whole_engine", "-",
                "whole-engine checks are required", checks_of)


def render_engine(run: RunState) -> None:
    """A PNG of the MuJoCo model for the report (unless ``Sizes.render`` is off)."""
    if not run.sizes.render:
        run.result.render_note = "rendering switched off for this run"
        return
    t0 = time.perf_counter()
    try:
        render = importlib.import_module("fpem.modelfiles.render")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "engine.png"
            render.render_png(run.engine, path, 640, 480)
            run.result.render_png = path.read_bytes()
        run.log(f"rendered the MuJoCo model ({time.perf_counter() - t0:.1f} s)")
    except Exception as exc:  # noqa: BLE001 - the report says why
        run.result.render_note = f"rendering was unavailable: {type(exc).__name__}: {exc}"
        run.log(run.result.render_note)


#: The steps of one engine's run, in order: (name of the failed check if the step itself
#: raises, function of the run state, check family it belongs to).
STEPS = (("pointwise", pointwise_checks, "crank-acceleration"),
         ("reactions", reaction_checks, "joint-reactions"),
         ("free-spin", free_spin_checks, "trajectories"),
         ("zero-input", zero_input_checks, "trajectories"),
         ("gas-force", gas_force_checks, "trajectories"),
         ("rod-forces", rod_force_plot, "rod-forces"),
         ("published", published_checks, "published"),
         ("published-results", published_result_checks, "published-results"),
         ("whole-engine", whole_engine_checks, "whole-engine"),
         ("cylinder", cylinder_checks, "cylinder"),
         ("render", render_engine, "render"))

#: The check families of a run, in report order (metrics.json ``"families"``).
FAMILIES = ("crank-acceleration", "joint-reactions", "trajectories", "rod-forces",
            "published", "published-results", "whole-engine", "cylinder", "render")


def _families(result, counts: dict[str, int]) -> list[dict]:
    """Which families ran, with their number of checks, and why each other one did not."""
    skipped = {
        "published": None if result.published else
        (result.published_note or "no printed expression applies"),
        "whole-engine": result.engine_note or None,
        "render": None if result.render_png else (result.render_note or "not rendered"),
        "rod-forces": None if "rod_forces" in result.plots else
        "the rod-force figure could not be computed",
        "published-results": None if (result.engine.section("drive") or {}).get("reference")
        else "the engine file names no published result ([drive] reference)",
    }
    if not result.engine.sections.get("combustion"):
        skipped["cylinder"] = ("the engine file has no [combustion] section: no cylinder "
                               "pressure to check")
        skipped["whole-engine"] = ("the engine file has no [combustion] section: the "
                                   "whole-engine model (cylinder pressure, air path) needs it")
    out = []
    for name in FAMILIES:
        reason = skipped.get(name)
        out.append({"name": name, "ran": reason is None, "n_checks": counts.get(name, 0),
                    "reason": reason or ""})
    return out

#: The steps that hold required checks of the FPEM: what the sensitivity self-test reruns.
CHECK_STEPS = tuple(step for step in STEPS if step[0] not in ("rod-forces", "published", "render"))


def validate_engine(engine: Engine, sizes: Sizes | None = None, source: str = "",
                    references: tuple[ReferenceSpec, ...] = REFERENCES,
                    progress: Callable[[str], None] | None = None,
                    model_files: dict | None = None) -> ValidationResult:
    """Run every check on one engine.

    Parameters
    ----------
    engine : Engine
    sizes : Sizes, optional
        Default: the full issue specification.
    source : str
        The engine file, for the report.
    references : tuple of ReferenceSpec
        The references to compare with (default all four).
    progress : callable, optional
        Receives one line per check; default: stderr with the elapsed time.
    model_files : dict, optional
        ``{"urdf": path, "mjcf": path}``: the files the references load (checked against
        the definition); default: the models generated in memory.

    Returns
    -------
    ValidationResult
        A reference that cannot be built or that raises makes its checks fail; the run
        itself does not raise.  With ``sizes.sensitivity`` it also holds the rows of the
        sensitivity self-test (:mod:`fpem.validation.sensitivity`).
    """
    sizes = sizes or Sizes()
    run = RunState(engine, source or str(engine.source), sizes, references,
                   Progress(engine.name, progress), model_files)
    t0 = time.perf_counter()
    run.build_references()
    counts = run_steps(run, STEPS)
    run.result.families = _families(run.result, counts)
    for f in run.result.families:
        if not f["ran"]:
            run.log(f"skipped the {f['name']} checks: {f['reason']}")
    if sizes.sensitivity:
        from fpem.validation.sensitivity import sensitivity_rows
        t1 = time.perf_counter()
        run.result.sensitivity = sensitivity_rows(run, CHECK_STEPS, run_steps)
        missed = run.result.missed
        run.log(f"sensitivity self-test: {len(run.result.sensitivity)} rows, "
                f"{len(missed)} claimed detections missed ({time.perf_counter() - t1:.1f} s)")
    run.result.wall_time_s = time.perf_counter() - t0
    n_req = len(run.result.required)
    n_ok = sum(c.passed for c in run.result.required)
    run.log(f"done: {n_ok}/{n_req} required checks passed in {run.result.wall_time_s:.1f} s")
    return run.result


def run_steps(run: RunState, steps) -> dict[str, int]:
    """Run each step ``(name, function, family)`` on ``run``; a step that raises becomes
    one failed check.  Returns the number of checks each family added."""
    counts: dict[str, int] = {}
    for name, step, family in steps:
        before = len(run.result.checks)
        try:
            step(run)
        except Exception as exc:  # noqa: BLE001 - a bug in a step must still be reported
            tstart = time.perf_counter()
            run.add(failed_check(name, "fpem", "-", "the step itself failed", exc), tstart)
            run.log(traceback.format_exc())
        counts[family] = counts.get(family, 0) + len(run.result.checks) - before
    return counts


# --------------------------------------------------------------------------- CLI driver

def _committed_models_current(engine: Engine, path: Path) -> None:
    """For an engine file of ``models/engines/``: its committed URDF and MJCF must be what
    it generates now (a stale file is bad input, with the command that regenerates it)."""
    from fpem.modelfiles import files as modelfiles
    from fpem.shipped import engines_dir
    try:
        shipped = path.resolve().parent == engines_dir().resolve()
    except OSError:
        shipped = False
    if not shipped:
        return
    for locate in (modelfiles.urdf_path, modelfiles.mjcf_path):
        try:
            locate(engine)
        except modelfiles.ModelFileError as err:
            raise EngineDefinitionError(str(path), "", f"{err}; regenerate the committed models "
                                        "with: python scripts/generate_models.py") from None


def write_models(engine: Engine, path: Path, folder: Path) -> dict[str, Path]:
    """Generate the URDF and MJCF of ``engine`` into ``folder/models/`` (the report's copy:
    the references run on exactly these files).

    Raises
    ------
    EngineDefinitionError
        The definition cannot be made into a model (MuJoCo rejects it).
    """
    from fpem.modelfiles import files as modelfiles
    try:
        urdf, mjcf = modelfiles.generate(engine, out_dir=Path(folder) / "models", stem=path.stem)
    except modelfiles.ModelFileError as err:
        raise EngineDefinitionError(str(path), "", f"no model can be generated: {err}") from None
    return {"urdf": urdf, "mjcf": mjcf}


def _validate_into(path: str, folder: str, sizes: Sizes):
    """Validate one engine file on models written into ``folder/models`` and write its
    reports into ``folder``; the :class:`ValidationResult`."""
    from fpem.validation import report
    engine = load_engine(path)
    folder = Path(folder)
    files = write_models(engine, Path(path), folder)
    result = validate_engine(engine, sizes, source=path, model_files=files)
    result.models = {k: p.relative_to(folder).as_posix() for k, p in files.items()}
    report.write_engine_reports(result, folder)
    return result


def _worker(path: str, folder: str, sizes: Sizes) -> dict:
    """Validate one engine file and write its reports into ``folder`` (a process task)."""
    from fpem.validation import report
    result = _validate_into(path, folder, sizes)
    return report.summary_row(result, Path(folder).name)


def _checked_engines(paths: list[Path]) -> list[Engine]:
    """Load every file (bad input raises :class:`EngineDefinitionError` before any work)."""
    if not paths:
        raise EngineDefinitionError("fpem validate", "", "no engine files to validate")
    engines = []
    for p in paths:
        engine = load_engine(p)                 # names a missing file or a folder
        problem = firing_order_problem(engine)  # the gas-force runs need a phasing
        if problem:
            raise EngineDefinitionError(str(p), "firing_order", problem + "; give a "
                                        "firing_order that fits (the gas-force checks fire "
                                        "the cylinders in it)")
        _committed_models_current(engine, p)
        engines.append(engine)
    stems = [p.stem for p in paths]
    for i, stem in enumerate(stems):
        if stem in stems[:i]:
            raise EngineDefinitionError(str(paths[i]), "", f"another engine file is also named "
                                        f"{stem!r}: their report folders would collide")
    return engines


def _run_several(paths: list[Path], engines: list[Engine], tmp: Path,
                 sizes_of: list[Sizes], jobs: int | None) -> tuple[list[dict], int]:
    """Each engine into ``tmp/<stem>/`` (in ``jobs`` processes) with its own sizes; the
    summary rows."""
    jobs = jobs or min(2, os.cpu_count() or 1)
    if jobs <= 1:
        return [_worker(str(p), str(tmp / p.stem), z) for p, z in zip(paths, sizes_of)], jobs
    import multiprocessing as mp
    # heaviest first (the sensitivity self-test, whole-engine runs, then more cylinders)
    # for a balanced pool
    order = sorted(range(len(paths)), key=lambda i: (
        -sizes_of[i].sensitivity, -bool(engines[i].sections.get("combustion")),
        -engines[i].n_cylinders))
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {i: pool.submit(_worker, str(paths[i]), str(tmp / paths[i].stem), sizes_of[i])
                for i in order}
        try:
            return [futs[i].result() for i in range(len(paths))], jobs
        except BaseException:
            # nothing will be written: do not start the engines still queued
            pool.shutdown(cancel_futures=True)
            raise


def run_validation(paths: list[Path], out_dir: Path, sizes: Sizes | None = None,
                   jobs: int | None = None, sensitivity_for=None) -> int:
    """Validate the engines of ``paths`` and write the reports into ``out_dir``.

    With one path the four files go straight into ``out_dir``; with several, each engine
    gets ``out_dir/<file stem>/`` and ``out_dir`` holds the summary (``report.md``,
    ``report.html``, ``metrics.json`` with ``"engines"``, ``junit.xml`` with one test suite
    per engine).  Each engine's URDF and MJCF are generated into ``models/`` beside its
    ``report.md`` and the references run on those files, so a report can be reproduced
    from its folder alone.  Everything is written into a temporary folder beside
    ``out_dir`` and moved into place at the end, so the folder never holds a half-written
    report.

    Raises
    ------
    EngineDefinitionError
        A file is missing, a folder or invalid, no file is given, or the committed model of
        an engine in ``models/engines/`` is stale (the message gives the command that
        regenerates it); nothing is written.
    NotADirectoryError
        ``out_dir`` is a file; nothing is written.

    Returns
    -------
    int
        0 when every required check of every engine passed, else 1.
    """
    from fpem.validation import report
    sizes = sizes or Sizes()
    paths = [Path(p) for p in paths]
    engines = _checked_engines(paths)
    sizes_of = [sizes] * len(paths)
    if sensitivity_for is not None:
        wanted = {Path(p).resolve() for p in sensitivity_for}
        missing = wanted - {p.resolve() for p in paths}
        if missing:
            raise EngineDefinitionError(str(sorted(missing)[0]), "", "the sensitivity "
                                        "self-test is asked for an engine not validated in "
                                        "this run")
        sizes_of = [dataclasses.replace(sizes, sensitivity=p.resolve() in wanted)
                    for p in paths]
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():   # fail now, not after the run
        raise NotADirectoryError(f"{out_dir}: the report folder is a file")
    tmp = make_temp_dir(out_dir.parent, f".{out_dir.name}.tmp-")
    t0 = time.perf_counter()
    try:
        if len(paths) == 1:
            passed = _validate_into(str(paths[0]), str(tmp), sizes_of[0]).passed
        else:
            rows, jobs = _run_several(paths, engines, tmp, sizes_of, jobs)
            wall = time.perf_counter() - t0
            report.write_summary(rows, tmp, wall_time_s=wall, jobs=jobs)
            passed = all(r["passed"] for r in rows)
        _move_into_place(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"fpem validate: {'PASS' if passed else 'FAIL'} in {time.perf_counter() - t0:.1f} s;"
          f" reports in {out_dir}", file=sys.stderr)
    return EXIT_OK if passed else EXIT_FAILED


def _move_into_place(tmp: Path, out_dir: Path) -> None:
    """Move every file and folder of ``tmp`` into ``out_dir``, replacing what was there
    (not begun after a Ctrl-C: :func:`fpem.outputs.move_into`)."""
    move_into(tmp, out_dir)


#: Entry point of ``fpem validate``: exit status 0/1; bad input raises
#: :class:`EngineDefinitionError`, which :mod:`fpem.cli` turns into exit status 2.
run_cli = run_validation
