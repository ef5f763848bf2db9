"""The folder tree is the architecture: imports point one way, downward through the layers.

Layers, lowest first (docs/architecture.md):

0. ``fpem.errors``, ``fpem.schema``, ``fpem.definition``, ``fpem.interfaces``, ``fpem.shipped``,
   ``fpem.outputs``, ``fpem._version``
1. ``fpem.mechanism``
2. ``fpem.modelfiles`` and ``fpem.engine`` (side by side: neither imports the other)
3. ``reference_sims`` (only layer 0 and ``fpem.modelfiles``)
4. ``fpem.validation``; ``fpem.control`` (layers 0-2 only); ``fpem.measurements``
   (layers 0-2 only)
5. ``fpem.cli`` (imported by nobody but ``fpem.__main__``)

Every import is read from the source (module level and inside functions), so a lazy
import that climbs a layer is caught too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from shipped_paths import ROOT

BASE = {"fpem.errors", "fpem.schema", "fpem.definition", "fpem.interfaces", "fpem.shipped",
        "fpem.outputs", "fpem.interrupts", "fpem._version"}

#: What each layer may import (besides itself and the standard / third-party libraries).
ALLOWED = {
    "base": set(),
    "fpem.mechanism": {"base"},
    "fpem.modelfiles": {"base", "fpem.mechanism"},
    "fpem.engine": {"base", "fpem.mechanism"},
    "fpem.sweep": {"base", "fpem.mechanism", "fpem.engine"},
    "reference_sims": {"base", "fpem.modelfiles"},
    "fpem.validation": {"base", "fpem.mechanism", "fpem.modelfiles", "fpem.engine",
                        "reference_sims"},
    "fpem.control": {"base", "fpem.mechanism", "fpem.engine"},
    "fpem.measurements": {"base", "fpem.mechanism", "fpem.engine"},
    "fpem.cli_parser": {"base"},
    "fpem.cli": {"base", "fpem.cli_parser", "fpem.mechanism", "fpem.modelfiles", "fpem.engine",
                 "reference_sims", "fpem.validation", "fpem.control", "fpem.measurements",
                 "fpem.sweep"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _sources():
    for top in ("fpem", "reference_sims"):
        for path in sorted((ROOT / top).rglob("*.py")):
            yield _module_name(path), path


def _layer(module: str) -> str | None:
    if module in BASE:
        return "base"
    for layer in ALLOWED:
        if module == layer or module.startswith(layer + "."):
            return layer
    return None      # the facade ``fpem`` itself and ``fpem.__main__``


def _imports(module: str, path: Path) -> list[tuple[str, int]]:
    """Absolute names of the fpem / reference_sims modules that ``module`` imports."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            found.append((target, node.lineno))
            # ``from fpem.engine.air import airpath`` imports the submodule fpem.engine.air.airpath
            for a in node.names:
                found.append((f"{target}.{a.name}", node.lineno))
    known = {name for name, _ in _sources()}
    out = []
    for name, line in found:
        if name in known:
            out.append((name, line))
    return out


ALL = list(_sources())


@pytest.mark.parametrize("module,path", ALL, ids=[m for m, _ in ALL])
def test_imports_point_down_the_layers(module, path):
    layer = _layer(module)
    if layer is None:
        return       # the facade re-exports the public API; __main__ runs the CLI
    wrong = []
    for target, line in _imports(module, path):
        target_layer = _layer(target)
        if target_layer is None:
            wrong.append(f"line {line}: imports the facade `{target}`: import from where "
                         f"the name lives")
        elif target_layer != layer and target_layer not in ALLOWED[layer]:
            wrong.append(f"line {line}: {layer} may not import {target} ({target_layer})")
    assert not wrong, f"{path.relative_to(ROOT)}:\n" + "\n".join(wrong)


def test_nothing_imports_the_cli():
    users = [(m, line) for m, p in ALL for t, line in _imports(m, p)
             if t == "fpem.cli" and m not in ("fpem.__main__", "fpem.cli")]
    assert not users
    # its parser is the command line's alone
    users = [(m, line) for m, p in ALL for t, line in _imports(m, p)
             if t == "fpem.cli_parser" and m != "fpem.cli"]
    assert not users


def test_no_import_circle():
    graph = {m: {t for t, _ in _imports(m, p) if t != m} for m, p in ALL}
    # a package's __init__ is imported on the way to any of its submodules: not a cycle edge
    # of its own children
    for m in graph:
        graph[m] = {t for t in graph[m] if not m.startswith(t + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_the_checker_sees_a_violation(tmp_path):
    """The rule above can fail: a mechanism module that imports the engine layer is caught."""
    bad = ROOT / "fpem" / "mechanism" / "closed_form.py"
    probe = tmp_path / "probe.py"
    probe.write_text("from fpem.engine.march.equations import rhs\nimport fpem.cli\n")
    got = _imports("fpem.mechanism.probe", probe)
    assert ("fpem.engine.march.equations", 1) in got and ("fpem.cli", 2) in got
    assert (_layer("fpem.engine.march.equations")
            not in ALLOWED[_layer("fpem.mechanism.closed_form")])
    assert bad.exists()


#: The rooms of the engine layer, lowest first (fpem/engine/__init__.py): a room imports only
#: the rooms before it.  ``operating_point`` runs the march for its periodic orbit; the march
#: starts from the mean-value steady state of ``operating``.  ``cranking`` (the engine turned
#: by its starter) reads the cylinder's section and nothing of the march: it sits above all
#: the running engine's rooms so that a scenario may show it.
ENGINE_ROOMS = ("air", "commands", "cylinder", "params", "operating", "march",
                "operating_point", "cranking", "scenarios")


def _engine_room(module: str) -> int | None:
    parts = module.split(".")
    if parts[:2] != ["fpem", "engine"] or len(parts) < 3:
        return None
    return ENGINE_ROOMS.index(parts[2]) if parts[2] in ENGINE_ROOMS else None


def test_engine_rooms_are_each_a_subpackage_or_named_module():
    """Every module of fpem/engine lives in one of the rooms (no flat hallway again)."""
    stray = [m for m, _ in ALL if m.startswith("fpem.engine.") and _engine_room(m) is None]
    assert not stray


@pytest.mark.parametrize("module,path", [(m, p) for m, p in ALL if _engine_room(m) is not None],
                         ids=[m for m, _ in ALL if _engine_room(m) is not None])
def test_engine_rooms_import_down(module, path):
    room = _engine_room(module)
    wrong = [f"line {line}: {module} ({ENGINE_ROOMS[room]}) imports {target} "
             f"({ENGINE_ROOMS[_engine_room(target)]})"
             for target, line in _imports(module, path)
             if _engine_room(target) is not None and _engine_room(target) > room]
    assert not wrong, "\n".join(wrong)


def test_the_room_checker_sees_a_climb(tmp_path):
    """The room rule can fail: an air-path module importing the march is caught."""
    probe = tmp_path / "probe.py"
    probe.write_text("from fpem.engine.march import integrator\n")
    got = _imports("fpem.engine.air.probe", probe)
    assert ("fpem.engine.march.integrator", 1) in got
    assert _engine_room("fpem.engine.march.integrator") > _engine_room("fpem.engine.air.probe")
