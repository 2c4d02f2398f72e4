"""The import structure of the package: layers that import only downwards, no loops, no private names.

Every ``import`` statement of ``mono_ssl``, ``backends`` and ``frontends`` counts, including those inside
functions (the CLI imports lazily so that ``--help`` is instant; laziness must not hide a wrong arrow).
The layers, lowest first (README, "Layout"):

0. contract: the types, errors, config schema, geometry, registry, paths and version;
1. components: the backends, the front-ends, the simulator, trajectories, readers of recordings and data sets;
2. runtime: the pipeline that streams audio through front-ends into backends;
3. applications: scenes, scoring, plots, training, evaluation;
4. interface: the command line.

The package face ``mono_ssl/__init__.py`` re-exports the contract and (lazily) the pipeline.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mono_ssl", "backends", "frontends")
LAYERS = [
    ("contract", ("mono_ssl._version", "mono_ssl.errors", "mono_ssl.config", "mono_ssl.types", "mono_ssl.geometry",
                  "mono_ssl.registry", "mono_ssl.paths")),
    ("components", ("backends", "frontends", "mono_ssl.sim", "mono_ssl.trajectories", "mono_ssl.io",
                    "mono_ssl.bags", "mono_ssl.datasets")),
    ("runtime", ("mono_ssl.pipeline",)),
    ("applications", ("mono_ssl.scene", "mono_ssl.comparison", "mono_ssl.scoring", "mono_ssl.plots",
                      "mono_ssl.training", "mono_ssl.evaluation", "mono_ssl.source_fix")),
    ("interface", ("mono_ssl.cli", "mono_ssl.__main__")),
]
FACE = "mono_ssl"


def modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(mods: dict[str, Path]) -> list[tuple[str, str, str | None]]:
    """(importer, imported module, imported name or None) for every import of a project module."""
    out = []
    for name, path in mods.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [(alias.name, None) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    here = name.split(".") if is_package else name.split(".")[:-1]
                    base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [(f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base, a.name) for a in node.names]
            else:
                continue
            for target, imported in targets:
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    out.append((name, target, imported))
    return out


def layer_of(module: str) -> int:
    for index, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return index
    raise AssertionError(f"module {module} belongs to no layer: add it to LAYERS and to the README's picture")


def test_every_module_has_a_layer_and_imports_only_its_own_layer_or_lower():
    mods = modules()
    wrong = []
    for importer, target, _ in imports(mods):
        if importer == FACE:
            continue
        if layer_of(target) > layer_of(importer):
            wrong.append(f"{importer} ({LAYERS[layer_of(importer)][0]}) imports {target} "
                         f"({LAYERS[layer_of(target)][0]})")
    for module in mods:
        if module != FACE:
            layer_of(module)
    assert not wrong, "\n".join(wrong)


def test_backends_and_frontends_do_not_import_each_other():
    crossing = [f"{a} imports {b}" for a, b, _ in imports(modules())
                if {a.split(".")[0], b.split(".")[0]} == {"backends", "frontends"}]
    assert not crossing, "\n".join(crossing)


def test_no_import_loops():
    graph: dict[str, set[str]] = defaultdict(set)
    for importer, target, _ in imports(modules()):
        graph[importer].add(target)
    # Tarjan's strongly connected components: a component of more than one module is a loop.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    loops: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                loops.append(sorted(component))

    for v in list(graph):
        if v not in index:
            visit(v)
    assert not loops, loops


def test_no_module_imports_another_modules_private_names():
    private = [f"{a} imports {name} from {b}" for a, b, name in imports(modules())
               if name and name.startswith("_") and not name.startswith("__")]
    assert not private, "\n".join(private)


def test_no_command_module_imports_another():
    commands = {m for m in modules() if m.startswith("mono_ssl.cli.")}
    crossing = [f"{a} imports {b}" for a, b, _ in imports(modules()) if a in commands and b in commands]
    assert not crossing, "\n".join(crossing)


def test_tests_benchmarks_and_examples_use_only_public_names_of_the_package():
    private = []
    for folder in ("tests", "benchmarks", "examples"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                ours = isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in PACKAGES
                if ours and not node.level:
                    private += [f"{path.relative_to(ROOT)} imports {a.name} from {node.module}" for a in node.names
                                if a.name.startswith("_") and not a.name.startswith("__")]
    assert not private, "\n".join(private)
