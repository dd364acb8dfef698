"""The package's structure: its modules import one another without a cycle, and
its public API names no generated type.

Imports are read from the sources with ``ast``. Those under ``if
TYPE_CHECKING:`` count: they are what mypy and the reference resolve, and a
cycle through one is a design cycle that a later runtime import turns into an
ImportError. Imports inside functions count too, for the same reason. The
packages above a module are not edges: Python imports them before it anyway.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
from pathlib import Path

import action_priors

PACKAGE = Path(action_priors.__file__).parent


def module_name(path: Path, root: Path) -> str:
    """The dotted name of the module at ``path`` in the package at ``root``."""
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path, modules: set[str]) -> set[str]:
    """The package's modules that the source at ``path`` imports, wherever it does."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # `from . import x` imports the module x; `from .m import y` the module m.
            found.update(f"{base}.{alias.name}" for alias in node.names)
            found.add(base)
    # The packages above a module are imported before it whatever it says.
    ancestors = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
    return {m for m in found if m in modules and m != name and m not in ancestors}


def import_graph(root: Path) -> dict[str, set[str]]:
    sources = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    return {name: imported_modules(path, root, set(sources)) for name, path in sources.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected group of modules that import one another."""
    found: list[list[str]] = []
    done: set[str] = set()

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            found.append([*path[path.index(node):], node])
            return
        if node in done:
            return
        for target in sorted(graph[node]):
            visit(target, [*path, node])
        done.add(node)

    for node in sorted(graph):
        visit(node, [])
    return found


def test_the_package_imports_without_a_cycle() -> None:
    graph = import_graph(PACKAGE)
    assert "action_priors.client" in graph and graph["action_priors.client"], graph
    assert cycles(graph) == []


def test_a_cycle_through_a_type_checking_import_is_found(tmp_path: Path) -> None:
    package = tmp_path / "action_priors"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "client.py").write_text("from .explorer import Explorer\n")
    (package / "explorer.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import client\n"
    )
    (package / "gym.py").write_text("from action_priors.client import Client\n")

    assert cycles(import_graph(package)) == [
        ["action_priors.client", "action_priors.explorer", "action_priors.client"]
    ]


def public_objects() -> list[tuple[str, object]]:
    """Every name the package exports, and the public members of its classes."""
    objects: list[tuple[str, object]] = []
    modules = [action_priors, importlib.import_module("action_priors.gym"),
               importlib.import_module("action_priors.local")]
    for module in modules:
        for name in module.__all__:
            value = getattr(module, name)
            objects.append((f"{module.__name__}.{name}", value))
            if inspect.isclass(value):
                objects.extend(
                    (f"{module.__name__}.{name}.{member}", getattr(value, member))
                    for member in vars(value)
                    if not member.startswith("_") or member == "__init__"
                )
    return objects


def annotations_of(value: object) -> list[str]:
    """The annotations, as written, of a function's parameters and a dataclass's fields."""
    if inspect.isclass(value) and dataclasses.is_dataclass(value):
        return [str(f.type) for f in dataclasses.fields(value)]
    if isinstance(value, property) and value.fget is not None:
        value = value.fget
    if isinstance(value, (staticmethod, classmethod)):
        value = value.__func__
    if inspect.isfunction(value):
        return [str(a) for a in value.__annotations__.values()]
    return []


def test_the_public_api_names_no_generated_type() -> None:
    objects = public_objects()
    assert len(objects) > 100, "found too few public objects to check"
    leaks = [
        f"{name}: {annotation}"
        for name, value in objects
        for annotation in annotations_of(value)
        if "_pb2" in annotation or "_proto" in annotation
    ]
    assert leaks == []
