"""The house's import rules, read from every module's own imports (ast), function-local
ones included (docs/architecture.md, "Layers"):

- `drivers/` (installed as `mobets.drivers`) stands alone: nothing else of `mobets`;
- the core (`mobets/core/`: configuration, errors, model, controllers, reference, plant,
  sensors) imports nothing above it, and of the world only numpy, pinocchio, pydantic and
  numba besides the standard library;
- `firmware_mock/` (`mobets.firmware_mock`, the device side) imports only the core and
  the drivers' codecs;
- no two files import each other, directly or round a longer circle.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The folders and the names they install under (pyproject's package-dir)
FOLDERS = {"mobets": "mobets", "drivers": "mobets.drivers", "firmware_mock": "mobets.firmware_mock"}
DRIVERS, DEVICE_SIDE = "mobets.drivers", "mobets.firmware_mock"
CORE = ("mobets.core",)
CODECS = ("mobets.drivers.protocol", "mobets.drivers.wheels.frames", "mobets.drivers.wheels.can_io",
          "mobets.drivers.dynamixel.baud")  # baud: the e-manual's Baud Rate codes, pure data


def module_name(path: Path) -> str:
    folder, *rest = path.relative_to(ROOT).with_suffix("").parts
    return ".".join([FOLDERS[folder], *rest]).removesuffix(".__init__")


def imports_of(path: Path) -> set[str]:
    """The project's modules that `path` imports anywhere in it, by full name."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)  # a submodule by name
    return {name for name in found if name.split(".")[0] == "mobets"}


def project_imports() -> dict[str, set[str]]:
    modules = {module_name(p): p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        # `from pkg import name` names a module only if there is one: keep those that exist
        graph[name] = {i for i in imports_of(path) if i in modules and i != name}
    return graph


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


GRAPH = project_imports()


def broken(rule) -> list[str]:
    return sorted(f"{m} -> {i}" for m, targets in GRAPH.items() for i in targets if not rule(m, i))


def test_the_drivers_stand_alone():
    assert broken(lambda m, i: not within(m, (DRIVERS,)) or within(i, (DRIVERS,))) == []


def test_the_core_imports_nothing_above_it():
    assert broken(lambda m, i: not within(m, CORE) or within(i, CORE)) == []


def test_the_device_side_uses_the_core_and_the_codecs_only():
    rule = lambda m, i: not within(m, (DEVICE_SIDE,)) or within(i, (DEVICE_SIDE,) + CORE + CODECS)  # noqa: E731
    assert broken(rule) == []


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


CORE_LIBRARIES = {"numpy", "pinocchio", "pydantic", "numba"}


def outside_imports(path: Path) -> set[str]:
    """The top-level names of what `path` imports from outside the project and the
    standard library."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found - set(sys.stdlib_module_names) - {"mobets", "__future__"}


def test_the_core_needs_only_numpy_pinocchio_pydantic_and_numba():
    core = sorted((ROOT / "mobets" / "core").rglob("*.py"))
    assert core, "mobets/core/ holds the core"
    assert {p.name: outside_imports(p) - CORE_LIBRARIES for p in core if outside_imports(p) - CORE_LIBRARIES} == {}


def test_no_file_circle():
    assert circles(GRAPH) == []


@pytest.mark.parametrize("forbidden, rule", [
    (("mobets.drivers.dynamixel.mx64", "mobets.core.config"), test_the_drivers_stand_alone),
    (("mobets.core.model.dynamics", "mobets.loop.control_loop"), test_the_core_imports_nothing_above_it),
    (("mobets.firmware_mock.robot", "mobets.run.session"), test_the_device_side_uses_the_core_and_the_codecs_only),
])
def test_each_rule_fails_on_a_forbidden_import(forbidden, rule, monkeypatch):
    module, target = forbidden
    monkeypatch.setitem(GRAPH, module, GRAPH[module] | {target})
    with pytest.raises(AssertionError):
        rule()


def test_the_circle_check_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
