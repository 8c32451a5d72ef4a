"""The configuration is a leaf of the import graph: it validates planner names from the
registry leaf and imports nothing that imports it back (no import circle)."""

import ast
import importlib.util
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "safetrack"


def safetrack_imports(path: Path) -> set[str]:
    """Every safetrack module ``path`` imports, at any level of the file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("safetrack"):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names if a.name.startswith("safetrack"))
    return names


def module_path(name: str) -> Path:
    return Path(importlib.util.find_spec(name).origin)


def test_config_imports_nothing_that_imports_it():
    for name in safetrack_imports(SRC / "config.py"):
        seen, todo = set(), [name]
        while todo:  # everything the imported module pulls in, transitively
            current = todo.pop()
            if current in seen:
                continue
            seen.add(current)
            assert current != "safetrack.config", f"config -> {name} -> ... -> config"
            todo.extend(safetrack_imports(module_path(current)) - {"safetrack"})


def test_the_registry_is_a_leaf_both_sides_use():
    assert safetrack_imports(SRC / "registry.py") == set()
    assert "safetrack.registry" in safetrack_imports(SRC / "config.py")
    assert "safetrack.registry" in safetrack_imports(SRC / "planning" / "__init__.py")
