"""The rooms of docs/design.md ("The rooms"), checked on the source: who may import whom.

Every module under app/, tracer/ and metric/ is parsed (not imported) with ``ast``; an import
inside a function counts like one at the top of the file, since deferring an import (to keep
``pic --help`` fast, or numba unloaded) does not remove the dependency.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "tracer", "metric")
GL = ("moderngl", "glfw", "imgui_bundle", "imgui", "OpenGL", "glcontext")
CLI = "app.cli"
COMMANDS = "app.cli.commands"
# Modules that only re-export names defined elsewhere, for users (the README's Python API).
FACADES = ("app.session",)


@dataclass(frozen=True)
class Import:
    importer: str
    target: str  # the module imported (a project module where the name is one), or a third-party name
    name: str | None  # for `from target import name`: the name, unless it is a submodule
    line: int
    deferred: bool  # inside a function

    def __str__(self) -> str:
        what = f"from {self.target} import {self.name}" if self.name else f"import {self.target}"
        return f"{self.importer}:{self.line}: {what}"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    return {module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _nodes_with_depth(tree: ast.Module):
    """(node, inside a function) for every node of the module."""
    stack = [(node, False) for node in tree.body]
    while stack:
        node, deferred = stack.pop()
        yield node, deferred
        inner = deferred or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        stack.extend((child, inner) for child in ast.iter_child_nodes(node))


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node, deferred in _nodes_with_depth(tree):
        if isinstance(node, ast.Import):
            found += [Import(module, a.name, None, node.lineno, deferred) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for a in node.names:
                sub = f"{source}.{a.name}"
                if sub in modules:
                    found.append(Import(module, sub, None, node.lineno, deferred))
                else:
                    found.append(Import(module, source, a.name, node.lineno, deferred))
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, list[Import]]:
    modules = project_modules()
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def in_package(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def offending(graph, importers: str, forbidden: tuple[str, ...], *, outside: str | None = None) -> list[str]:
    """Imports by modules of package ``importers`` (not inside ``outside``) of anything in ``forbidden``."""
    return [str(i) for m, found in graph.items() if in_package(m, importers)
            and not (outside and in_package(m, outside))
            for i in found if any(in_package(i.target, f) for f in forbidden)]


def test_metric_imports_neither_tracer_app_numba_nor_gl(graph):
    found = offending(graph, "metric", ("tracer", "app", "numba", *GL))
    assert not found, "\n".join(found)


def test_tracer_imports_neither_app_nor_gl(graph):
    found = offending(graph, "tracer", ("app", *GL))
    assert not found, "\n".join(found)


def test_only_the_cli_imports_the_cli(graph):
    """The entry point, its argument helpers and the commands sit on top: no library room
    (session, viewer, measurement, observer, files) imports them, and the commands in
    particular are reached only through ``app.cli``."""
    commands = offending(graph, "app", (COMMANDS,), outside=CLI)
    assert not commands, "\n".join(commands)
    cli = offending(graph, "app", (CLI,), outside=CLI)
    assert not cli, "\n".join(cli)


# The rooms of app/ and the other rooms each may import (docs/design.md, "The rooms"); the CLI
# (app.cli, with its commands) sits on top and may import every room.
ROOMS = {
    "app.errors": ("tracer.errors", "metric.errors"),
    "app.files": ("app.errors", "metric.colour"),
    "app.kernels": ("tracer",),
    "app.denoise": ("tracer",),
    "app.interactive": ("app.errors", "app.files", "app.denoise", "tracer", "metric"),
    "app.viewer": ("app.errors", "app.files", "app.interactive", "tracer", "metric.colour"),
    "app.measure": ("app.errors", "app.files", "app.denoise", "app.interactive", "app.viewer.composite", "tracer",
                    "metric"),
    "app.observe": ("app.errors", "app.files", "app.kernels", "app.measure.bench", "tracer", "metric"),
    "app.session": ("app.interactive.session",),
    "app.cli": ("app", "tracer", "metric"),
}


def room_of(module: str) -> str | None:
    return next((r for r in ROOMS if in_package(module, r)), None)


def test_every_module_of_app_is_in_a_room():
    assert [m for m in project_modules() if in_package(m, "app") and m != "app" and room_of(m) is None] == []


def test_each_room_imports_only_the_rooms_it_stands_on(graph):
    found = [f"{i}  (room {room_of(m)})" for m, imports in graph.items() if room_of(m) for i in imports
             if i.target.split(".")[0] in PACKAGES and room_of(i.target) != room_of(m)
             and not any(in_package(i.target, allowed) for allowed in ROOMS[room_of(m)])]
    assert not found, "\n".join(found)


def test_only_the_viewer_imports_gl(graph):
    found = offending(graph, "app", GL, outside="app.viewer")
    assert not found, "\n".join(found)


def _edges(graph, *, deferred: bool) -> dict[str, set[str]]:
    """Project module -> project modules its import runs: the target and the target's packages
    that are not the importer's own (those are initialised before the importer)."""
    edges: dict[str, set[str]] = {m: set() for m in graph}
    for m, found in graph.items():
        for i in found:
            if i.target not in graph or (i.deferred and not deferred):
                continue
            parts = i.target.split(".")
            for n in range(1, len(parts) + 1):
                ancestor = ".".join(parts[:n])
                if ancestor != m and not in_package(m, ancestor) and ancestor in graph:
                    edges[m].add(ancestor)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_cycles_finds_a_circle_and_no_false_one():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []


def test_no_import_circle_at_module_level(graph):
    found = cycles(_edges(graph, deferred=False))
    assert not found, found


def test_no_import_circle_in_app_and_metric_counting_deferred_imports(graph):
    """tracer/ is held to the module-level rule only: tracer/scene.py defers its import of
    tracer/environment.py, which imports tracer/scene.py."""
    edges = _edges({m: f for m, f in graph.items() if not in_package(m, "tracer")}, deferred=True)
    found = cycles(edges)
    assert not found, found


def _defined_names(path: Path) -> set[str]:
    """Names a module binds itself at its top level (not by importing them)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.If, ast.Try, ast.With)):
            stack += [n for field in ("body", "orelse", "finalbody", "handlers") for n in getattr(node, field, [])]
        elif isinstance(node, ast.ExceptHandler):
            stack += node.body
    return names


def test_app_imports_each_name_from_where_it_is_defined(graph):
    """No re-export chains: ``from m import name`` in app/ finds ``name`` defined in ``m``, unless
    ``m`` is a package (whose __init__ is its face). The user's facades are not used inside app/."""
    modules = project_modules()
    relayed = [str(i) for m, found in graph.items() if in_package(m, "app") and m not in FACADES
               for i in found if i.name and i.target in modules and modules[i.target].name != "__init__.py"
               and i.name not in _defined_names(modules[i.target])]
    assert not relayed, "\n".join(relayed)
    found = offending(graph, "app", FACADES)
    assert not found, "\n".join(found)


def test_the_camera_path_is_plain_python(graph):
    """tracer/camera_path.py (read by the viewer, ``pic bench --camera-path`` and users' scripts)
    and what importing it runs use numpy and the standard library only: no kernels (numba), no
    GL, nothing of app/.  (The modules it imports are followed through their module-level
    imports; the package's ``__init__`` is the tracer's, which loads the kernels anyway.)"""
    seen, todo, outside = set(), ["tracer.camera_path"], set()
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        for i in graph[module]:
            if i.deferred and module != "tracer.camera_path":
                continue
            if i.target in graph:
                todo.append(i.target)
            else:
                outside.add(i.target.split(".")[0])
    assert not [m for m in seen if in_package(m, "app")], sorted(seen)
    assert not outside & {"numba", "embreex", *GL}, sorted(outside)
