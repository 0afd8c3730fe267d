"""The package's imports: no circle between modules, and every import runs down the layers.

Every import counts, also one inside a function: an import deferred to run time only to
dodge a circle is still a circle. ``LAYERS`` is the declared flow
signals → data → physics | ml → fusion → sensor → evaluation → cli (README,
"Architecture"): a package imports only packages of lower layers, never one of its own
layer (physics and ml never import each other).
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import uahl

#: Lowest first; the packages (or top-level modules) of ``uahl`` in each layer.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("uahl", "errors"),
    ("atomic", "config", "metrics", "progress", "signals", "timing"),
    ("data",),
    ("physics", "ml"),
    ("fusion", "simulate"),
    ("sensor",),
    ("evaluation",),
    ("demo",),
    ("cli",),
)
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _module_names(root: Path, package: str) -> dict[str, Path]:
    """Dotted module name → file, for every module under ``root / package``."""
    names = {}
    for path in (root / package).rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The dotted names an import statement asks for (``from a import b`` → ``a.b``, which
    is a module or a name defined in module ``a``)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative: from the module's package upwards
        parts = module.split(".")[: len(module.split(".")) - node.level + is_package]
        base = ".".join([*parts, base] if base else parts)
    return [f"{base}.{alias.name}" for alias in node.names] + [base]


def import_graph(root: Path, package: str = "uahl") -> dict[str, set[str]]:
    """Module → the modules of ``package`` it imports anywhere in its file."""
    modules = _module_names(root, package)
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            names = _imported(node, module, path.stem == "__init__")
            if isinstance(node, ast.ImportFrom):  # `from a import b`: a.b if a module, else a
                *subs, base = names
                names = [n for n in subs if n in modules] or [base]
            deps |= {n for n in names if n in modules and n != module}
        graph[module] = deps
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while (w := stack.pop()) != v:
                group.append(w)
            if group:
                found.append(sorted([v, *group]))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _layer_key(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def against_the_layers(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a package of the same or a higher layer (``a -> b``)."""
    wrong = []
    for module, deps in sorted(graph.items()):
        mine = _layer_key(module)
        for dep in sorted(deps):
            theirs = _layer_key(dep)
            if theirs != mine and LAYER_OF[theirs] >= LAYER_OF[mine]:
                wrong.append(f"{module} -> {dep}")
    return wrong


SRC = Path(uahl.__file__).parent.parent
GRAPH = import_graph(SRC)


def test_every_package_of_uahl_has_a_layer():
    assert {_layer_key(m) for m in GRAPH} == set(LAYER_OF)


def test_no_import_circle_in_uahl():
    found = circles(GRAPH)
    assert not found, f"modules that import each other: {found}"
    graphlib.TopologicalSorter(GRAPH).prepare()  # the same check by the standard library


def test_every_import_runs_down_the_layers():
    wrong = against_the_layers(GRAPH)
    assert not wrong, f"imports against the layer order: {wrong}"


def test_the_checks_find_a_circle_and_an_arrow_up(tmp_path):
    """On a package made for it: a lazy import that closes a circle, a relative import,
    and an import from a lower layer of a higher one."""
    pkg = tmp_path / "uahl"
    for folder in ("data", "ml", "sensor"):
        (pkg / folder).mkdir(parents=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "data" / "a.py").write_text("from uahl.data import b\n")
    (pkg / "data" / "b.py").write_text("def f():\n    from .a import g\n")
    (pkg / "ml" / "m.py").write_text("from uahl.data.a import x\nfrom uahl.sensor import s\n")
    (pkg / "sensor" / "s.py").write_text("import uahl.ml.m\n")
    graph = import_graph(tmp_path)
    assert graph["uahl.data.a"] == {"uahl.data.b"} and graph["uahl.data.b"] == {"uahl.data.a"}
    assert circles(graph) == [["uahl.data.a", "uahl.data.b"], ["uahl.ml.m", "uahl.sensor.s"]]
    assert against_the_layers(graph) == ["uahl.ml.m -> uahl.sensor.s"]
