"""Long steps say what they do: a line when the kernels compile (a cold numba cache only),
and the idle-speed-control scenario's steps."""

import io
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from fpem.mechanism.kernels import COMPILE_NOTICE, compile_notice

from shipped_paths import ROOT

CONSOLE_SCRIPT = "import sys; from fpem_entry import main; sys.exit(main())"


def _new_kernel(module: str):
    """A function of ``module`` that numba has never compiled (no disk cache)."""
    def twice(x):
        return 2.0 * x
    twice.__module__ = module
    return numba.njit(cache=False)(twice)


def test_the_notice_comes_once_when_an_fpem_kernel_compiles():
    stream = io.StringIO()
    with compile_notice(stream):
        _new_kernel("not_fpem")(1.0)                 # another library's kernel: no line
        assert stream.getvalue() == ""
        # a real compilation: the line
        _new_kernel("fpem.engine.march.kernels.sweep_kernel")(1.0)
        _new_kernel("fpem.engine.march.kernels.sweep_kernel")(np.arange(3.0))     # once only
    assert stream.getvalue() == COMPILE_NOTICE + "\n"
    stream = io.StringIO()
    kernel = _new_kernel("fpem.engine.march.kernels.sweep_kernel")
    kernel(1.0)                                       # compiled outside the block
    with compile_notice(stream):
        kernel(2.0)                                   # already compiled: nothing to say
    assert stream.getvalue() == ""


@pytest.mark.slow
def test_a_cold_cache_says_it_compiles_and_a_warm_one_does_not(tmp_path):
    """``fpem steady`` with an empty numba cache (15.6 s of compilation before), then again."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    errs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", CONSOLE_SCRIPT, "steady", "--speed", "100"],
                              env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        errs.append(proc.stderr)
    # the notice before any other output but the command's own first line (since
    # EngineParams computes its mean inertia only when read, the first kernel compiles
    # after that line, not before it)
    lines = errs[0].splitlines()
    assert COMPILE_NOTICE in lines
    assert all(line.startswith("fpem steady: ") for line in lines[:lines.index(COMPILE_NOTICE)])
    assert COMPILE_NOTICE not in errs[1]
    assert any(tmp_path.rglob("*.nbi"))           # the cache the second run loaded


@pytest.mark.slow
def test_idle_speed_control_reports_every_step(tmp_path, capsys):
    from fpem.cli import main
    assert main(["simulate", "--scenario", "idle-speed-control", "--out",
                 str(tmp_path / "isc")]) == 0
    err = capsys.readouterr().err
    steps = ["linear models (MVEM and FPEM cycle-mean) at 75 and 150 rad/s",
             "PI design at 75 rad/s", "closed loop on the FPEM, 5 s of engine time",
             "the same with the throttle held, 5 s of engine time"]
    at = [err.index(f"  {s} ...") for s in steps]
    done = [err.index(f"  {s}: ") for s in steps]
    assert at == sorted(at) and all(a < d for a, d in zip(at, done)), err
