"""The repository stands on its own: the README's code blocks run as written, what the README
says about the tests is what CI runs, and no project file refers outside the repository."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import tomllib

import fpem
from fpem.cli import build_parser

from shipped_paths import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")
CI = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
WHEEL_CI = (ROOT / ".ci" / "check_wheel").read_text(encoding="utf-8")


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README, flags=re.S | re.M)


def _commands(block: str) -> list[str]:
    """Shell command lines of a block, comments dropped, ``a && b`` split."""
    out = []
    for line in block.splitlines():
        line = line.split("#", 1)[0].strip()
        out += [part.strip() for part in line.split("&&") if part.strip()]
    return out


def test_the_python_blocks_run_as_written():
    blocks = _blocks("python")
    assert blocks, "the README has a Python example"
    for block in blocks:
        done = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0, f"README block failed:\n{block}\n{done.stderr[-2000:]}"


def test_the_toml_blocks_are_valid_engine_definitions():
    blocks = _blocks("toml")
    assert blocks
    for block in blocks:
        engine = fpem.engine_from_dict(tomllib.loads(block), source="README.md")
        assert engine.n_cylinders >= 1


#: Commands of the README's sh blocks run for real (each takes a few seconds at most).
_RUN = ("fpem generate ", "fpem derive ", "fpem simulate --list", "fpem engines",
        "fpem --version")


def test_the_shell_blocks_run_or_parse(tmp_path):
    """Cheap commands run as written; long ones (the whole validation, the suite itself,
    benchmarks, installs) are checked to be well-formed: every fpem command parses, every
    script exists and compiles, the installed extra exists."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    commands = [c for block in _blocks("sh") for c in _commands(block)]
    assert any(c.startswith("fpem ") for c in commands)
    parser = build_parser()
    for command in commands:
        argv = shlex.split(command)
        if argv[0] == "fpem":
            if argv[1:] != ["--version"]:           # --version exits (status 0) by design
                parser.parse_args(argv[1:])         # exits (SystemExit) on a bad option
            if command.startswith(_RUN):
                done = subprocess.run([sys.executable, "-m", "fpem", *argv[1:]], cwd=ROOT,
                                      capture_output=True, text=True, timeout=300)
                assert done.returncode == 0, f"{command}: {done.stderr[-1500:]}"
        elif argv[:2] == ["python", "scripts/generate_models.py"] or \
                (argv[0] == "python" and argv[1].startswith("scripts/")):
            script = ROOT / argv[1]
            assert script.is_file(), command
            compile(script.read_text(encoding="utf-8"), str(script), "exec")
        elif argv[:3] == ["pip", "install", "-e"]:
            extra = re.fullmatch(r'"?\.\[(\w+)\]"?', argv[3]).group(1)
            assert extra in pyproject["project"]["optional-dependencies"], command
        elif argv[:3] == ["python", "-m", "build"] or argv[:2] == ["pip", "install"] and \
                argv[2].startswith("dist/"):
            # the wheel route: what .ci/check_wheel builds and installs
            assert " ".join(argv[:3] if argv[0] == "python" else argv[2:]) in WHEEL_CI, command
        elif argv == ["python", "-m", "pip", "install", "build"]:
            assert any(d.startswith("build") for d in
                       pyproject["project"]["optional-dependencies"]["test"]), command
        elif argv[0] in ("python3", ".") or argv[:3] == ["python", "-m", "pytest"]:
            assert command in CI, f"{command}: the README's setup is not what .ci/run does"
        else:
            raise AssertionError(f"README command not covered by this test: {command}")


def test_readme_and_ci_agree_on_the_tests():
    """Every pytest command the README gives is run by .ci/run; a '-m slow' anywhere is only
    advertised when a slow test exists to run."""
    readme_cmds = set(re.findall(r"python -m pytest[^`\n]*", README))
    for cmd in readme_cmds:
        assert cmd.strip() in CI, f"README says `{cmd}`, .ci/run does not run it"
    slow_tests = [p for p in (ROOT / "tests").rglob("*.py")
                  if "mark.slow" in p.read_text(encoding="utf-8") and p.name != "test_repository.py"]
    if not slow_tests:
        assert "pytest -m slow" not in README
    ci_lines = [ln.strip() for ln in CI.splitlines() if "pytest" in ln and not ln.startswith("#")]
    for line in ci_lines:
        if line.startswith("python -m pytest"):
            assert line == "python -m pytest" or "-m slow" in line, line


#: What a clone from a public host does not have.
_OUTSIDE = ("CONVENTIONS" + ".md", "REFERENCE" + "_NOTES", "STYLE" + ".md", "../" + "shared",
            "/work/" + "shared", "/work/" + "prompts")


def test_no_project_file_refers_outside_the_repository():
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    offenders = []
    for name in tracked:
        path = ROOT / name
        if path.suffix in (".png", ".npz") or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for marker in _OUTSIDE:
            for m in re.finditer(re.escape(marker), text):
                line = text.count("\n", 0, m.start()) + 1
                offenders.append(f"{name}:{line}: {marker}")
    assert not offenders, "files refer outside the repository:\n" + "\n".join(offenders)
