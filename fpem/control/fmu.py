"""Build an FMI 2.0 co-simulation FMU of an engine (``fpem fmu --engine FILE --out X.fmu``).

The FMU is made by ``pythonfmu``: its binary runs the slave class of
:mod:`fpem.control.fmu_slave` in the Python interpreter of the machine that imports it, so
that machine needs Python with fpem (and its dependencies) installed; the FMU carries the
engine definition (``resources/engine.toml``) and the slave script, not the interpreter.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from fpem.definition import load_engine
from fpem.errors import UsageError
from fpem.interrupts import committing

__all__ = ["build_fmu", "run_cli", "MODEL_IDENTIFIER"]

#: ``modelIdentifier`` of every fpem FMU (the slave class name).
MODEL_IDENTIFIER = "FpemEngine"


def build_fmu(engine_path: str | Path, out: str | Path, *, progress: bool = False) -> Path:
    """Write the FMU of the engine definition ``engine_path`` to ``out`` (a ``.fmu`` file).

    The file appears complete or not at all (built in a temporary folder beside it, then
    moved into place).

    Raises
    ------
    EngineDefinitionError
        The engine file is invalid (or lacks the sections the engine model needs).
    UsageError
        ``out`` does not end in ``.fmu`` or is a folder.
    """
    from pythonfmu import FmuBuilder
    from fpem.control import fmu_slave
    from fpem.control.systems import engine_params

    engine_path, out = Path(engine_path), Path(out)
    if out.suffix != ".fmu":
        raise UsageError(f"--out {out}: must be a file name ending in .fmu")
    if out.is_dir():
        raise UsageError(f"--out {out}: is a folder")
    engine = load_engine(engine_path)
    engine_params(engine, "b")                 # the sections the model needs, checked now
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".fmu-", dir=out.parent) as tmp:
        tmp = Path(tmp)
        script = tmp / "src" / "fpem_fmu_slave.py"
        script.parent.mkdir()
        shutil.copyfile(fmu_slave.__file__, script)
        resource = tmp / "src" / "engine.toml"
        shutil.copyfile(engine_path, resource)
        if progress:
            print(f"fpem fmu: building {out.name} from {engine_path} ...", file=sys.stderr,
                  flush=True)
        built = FmuBuilder.build_FMU(script, dest=tmp / "fmu.fmu", project_files=[resource],
                                     needsExecutionTool="true")
        built = Path(built)
        staged = out.parent / f".{out.name}.tmp"
        shutil.move(str(built), staged)
        with committing():                 # not after a Ctrl-C
            staged.replace(out)
    # the builder imports the script as a top-level module: do not keep it around
    sys.modules.pop(script.stem, None)
    sys.path[:] = [p for p in sys.path if p != str(script.parent)]
    return out


def run_cli(args) -> int:
    """``fpem fmu [--engine NAME|FILE] [--out ENGINE.fmu]`` (default thesis_i4, written to
    ``thesis_i4.fmu`` here)."""
    from fpem.outputs import check_writable
    from fpem.shipped import default_engine_path
    engine = args.engine or str(default_engine_path())
    out = Path(args.out) if args.out else Path(Path(engine).stem + ".fmu")
    if out.suffix != ".fmu":
        raise UsageError(f"--out {out}: must be a file name ending in .fmu")
    check_writable(out, folder=False)             # before the build, naming --out
    path = build_fmu(engine, out, progress=True)
    print(f"wrote {path}")
    return 0
