"""The code's layout: no import circles in `tb_core` or `app`, `tb_core` in packages, tests that import no tests."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# the modules of tb_core allowed outside a package: the facade and two leaves every package may use
TOP_LEVEL = {"__init__.py", "validation.py", "warmup.py"}


def _modules(package: str) -> dict[str, Path]:
    modules = {}
    for path in (ROOT / package).rglob("*.py"):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        modules[name.removesuffix(".__init__")] = path
    return modules


def _imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Every module of `known` that `path` imports, wherever the import stands (in a function, under
    TYPE_CHECKING): a name imported from a module is that module, or the submodule of that name."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, *([base] if base else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of the graph (its modules in order), or None."""
    state: dict[str, int] = {}  # 1 on the path being walked, 2 done

    def walk(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := walk(nxt, [*path, nxt])):
                return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := walk(start, [start])):
            return found
    return None


def test_no_import_circle_in_the_library_or_the_server() -> None:
    """No module of tb_core or app reaches itself through imports (every import counted, wherever it stands)."""
    known = {**_modules("tb_core"), **_modules("app")}
    graph = {name: _imports(name, path, known) for name, path in known.items()}
    assert _circle(graph) is None, " -> ".join(_circle(graph) or [])


def test_the_circle_finder_finds_a_circle() -> None:
    """The check above can fail: a graph with a circle gives that circle."""
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]


def test_the_library_is_in_packages() -> None:
    """tb_core's top level holds only the facade and the named leaves; everything else is in a package."""
    top = {p.name for p in (ROOT / "tb_core").glob("*.py")}
    assert top <= TOP_LEVEL, f"modules outside a package: {sorted(top - TOP_LEVEL)}"


def test_no_test_module_imports_another() -> None:
    """Tests share helpers through tests/support/, never by importing a test module."""
    offenders = []
    for path in (ROOT / "tests").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names if n.split(".")[-1].startswith("test_")]
    assert not offenders, offenders
