"""The package's shape: no import cycle (function-local imports included), and the runners, the CLI and the
RL Zoo glue use only the public API of the model."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_lapg"
#: modules that drive a model from outside and must not touch its private members
DRIVERS = ["torchrun", "zoo", "cli.py", "config.py", "report.py", "plotting.py", "demo.py", "callbacks.py",
           "results.py", "video.py"]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in PACKAGE.rglob("*.py")}


def imported_modules(path: Path, known: dict[str, Path], source: str | None = None) -> set[str]:
    """sb3_lapg modules imported anywhere in ``path`` (top level or inside functions)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("sb3_lapg"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            if not base.startswith("sb3_lapg"):
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    found.discard(name)
    return {m for m in found if m in known}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append([*stack[stack.index(nxt):], nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return cycles


def test_no_import_cycle() -> None:
    known = modules()
    graph = {name: imported_modules(path, known) for name, path in known.items()}
    assert sum(len(v) for v in graph.values()) > 50, "the walk must see the package's imports"
    cycles = find_cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_cycle_finder_sees_a_function_local_import() -> None:
    known = modules()
    graph = {name: imported_modules(path, known) for name, path in known.items()}
    validation = PACKAGE / "validation.py"
    graph["sb3_lapg.validation"] = imported_modules(validation, known, source="def f():\n    from . import grouping\n")
    grouping = PACKAGE / "grouping.py"
    graph["sb3_lapg.grouping"] = imported_modules(grouping, known, source="from sb3_lapg.validation import short\n")
    assert any(set(cycle) == {"sb3_lapg.grouping", "sb3_lapg.validation"} for cycle in find_cycles(graph))


def private_accesses(source: str, label: str) -> list[str]:
    """``obj._name`` where ``obj`` is not ``self``/``cls`` (dunder names and ``sys._getframe`` aside)."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls", "sys", "os"):
                continue
            if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                continue  # a subclass extending its own base class's hook
            hits.append(f"{label}:{node.lineno}: .{node.attr}")
    return hits


def test_drivers_use_only_the_public_api() -> None:
    files = [p for d in DRIVERS for p in ((PACKAGE / d).rglob("*.py") if (PACKAGE / d).is_dir() else [PACKAGE / d])]
    assert len(files) > 10
    hits = [hit for path in files for hit in private_accesses(path.read_text(), str(path.relative_to(PACKAGE)))]
    assert not hits, "private members used across modules:\n" + "\n".join(hits)


def test_private_access_finder_sees_one() -> None:
    source = "def f(model, self):\n    self._ok = super()._ok\n    return model._lagged_gradients\n"
    assert private_accesses(source, "x.py") == ["x.py:3: ._lagged_gradients"]


#: the size budget of the algorithm's glue: SB3 glue and Algorithm 2's order of steps, the rest in modules of its own
BASE_CLASS_LINES, CLASS_LINES = 500, 400


def test_the_base_class_stays_glue_and_no_class_is_huge() -> None:
    base = PACKAGE / "common" / "base_class.py"
    assert len(base.read_text().splitlines()) <= BASE_CLASS_LINES
    huge = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > CLASS_LINES:
                huge.append(f"{path.relative_to(PACKAGE)}: {node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not huge, huge
