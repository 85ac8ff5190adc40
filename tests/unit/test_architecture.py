"""The import graph of the package: no circle, no arrow from a lower layer to a higher one, and
no private name taken from another module (docs/architecture.md).

Every module of ``prgcn_modules`` (``adapters/`` and ``integrations/`` under their installed
names ``prgcn_modules.adapters`` / ``.integrations``) is parsed with :mod:`ast`; every
``import`` and ``from ... import`` counts, the ones inside functions included (a function-level
import that reaches up a layer is still a circle). An import of a package's ``__init__`` counts
as an arrow to that package module; a name imported from a package that is a submodule
(``from . import train``) counts as an arrow to the submodule.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "prgcn_modules"
# pyproject's [tool.setuptools.package-dir]: import name -> folder
FOLDERS = {
    PACKAGE: ROOT / "prgcn_modules",
    f"{PACKAGE}.adapters": ROOT / "adapters",
    f"{PACKAGE}.integrations": ROOT / "integrations",
}

#: The layers, lowest first. A module may import its own layer and the layers below it, never
#: one above. The longest matching prefix names a module's layer.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    # what everything may use: the package root (version, lazy exports), errors, the input
    # checks, atomic files, the generic registry class, the hook specifications
    (
        "foundation",
        ("", "_lazy", "errors", "_validation", "io", "registry", "hookspecs"),
    ),
    # the library's registries and the plugin loader (the built-in plugin is loaded by name)
    ("plugins", ("plugins",)),
    ("ops", ("ops",)),
    # modules and what scores them: nn.Modules, losses, metrics, reports, export
    (
        "modules",
        ("nn", "losses", "metrics", "bop_metrics", "report", "export", "testing"),
    ),
    ("data", ("data",)),
    # host pipelines with PRN / MMF-GCN put in, glue for host codebases
    ("hosts", ("adapters", "integrations")),
    # training, evaluation, inference, studies, the tasks interface and the object task; the
    # engine never imports the hosts (test_the_engine_never_imports_the_hosts)
    ("engine", ("engine",)),
    # the built-in plugin: the factories it registers, the scene task (above the engine: they
    # use the hosts and the engine)
    ("builtin plugin", ("builtin",)),
    ("cli", ("cli",)),
]

#: Private modules that any module of the package may import (the shared input checks and the
#: lazy exports). Any other private module is imported only from its own package.
SHARED_PRIVATE_MODULES = {f"{PACKAGE}._validation", f"{PACKAGE}._lazy"}


def _modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: name -> (file, is a package ``__init__``)."""
    found = {}
    for package, folder in FOLDERS.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if package == PACKAGE and parts[0] in ("adapters", "integrations"):
                continue  # not there; the mapped folders are above
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            found[".".join([package, *parts])] = (path, is_package)
    return found


MODULES = _modules()


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


class Import:
    """One imported name: ``source`` imports ``name`` (or the module itself) from ``target``."""

    def __init__(self, source: str, target: str, name: str | None, line: int) -> None:
        self.source, self.target, self.name, self.line = source, target, name, line

    def __repr__(self) -> str:
        what = f"{self.name} from {self.target}" if self.name else self.target
        return f"{self.source}:{self.line} imports {what}"


def _imports() -> list[Import]:
    found = []
    for module, (path, is_package) in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == PACKAGE:
                        found.append(Import(module, alias.name, None, node.lineno))
            elif isinstance(node, ast.ImportFrom):
                target = _absolute(module, is_package, node)
                if target.split(".")[0] != PACKAGE:
                    continue
                for alias in node.names:
                    submodule = f"{target}.{alias.name}"
                    if submodule in MODULES:
                        found.append(Import(module, submodule, None, node.lineno))
                    else:
                        found.append(Import(module, target, alias.name, node.lineno))
    return found


IMPORTS = _imports()


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {module: set() for module in MODULES}
    for item in IMPORTS:
        if item.target in MODULES and item.target != item.source:
            graph[item.source].add(item.target)
    return graph


def layer_of(module: str) -> int:
    """The index in :data:`LAYERS` of ``module`` (a KeyError names a module no layer holds)."""
    short = module.removeprefix(PACKAGE).removeprefix(".")
    matches = [
        (len(prefix), index)
        for index, (_, prefixes) in enumerate(LAYERS)
        for prefix in prefixes
        if short == prefix or (prefix and short.startswith(prefix + "."))
    ]
    if not matches:
        raise KeyError(f"{module} is in no layer of LAYERS: add it where it belongs")
    return max(matches)[1]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(node: str) -> None:
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for other in sorted(graph[node]):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                other = stack.pop()
                on_stack.discard(other)
                component.append(other)
                if other == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_walk_sees_the_whole_package():
    assert {"prgcn_modules.nn.prgcn", "prgcn_modules.engine.train", "prgcn_modules.cli"} <= set(
        MODULES
    )
    assert {"prgcn_modules.adapters.densefusion", "prgcn_modules.integrations.mmengine"} <= set(
        MODULES
    )
    assert len(IMPORTS) > 200  # function-level imports included
    function_level = [i for i in IMPORTS if i.source == "prgcn_modules.engine.commands"]
    assert any(i.target == "prgcn_modules.engine.evaluate" for i in function_level)


def test_every_module_has_a_layer():
    missing = []
    for module in MODULES:
        try:
            layer_of(module)
        except KeyError as error:
            missing.append(str(error))
    assert not missing, "\n".join(missing)


def test_no_import_circle():
    cycles = _cycles(_graph())
    assert not cycles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_import_from_a_lower_layer_to_a_higher_one():
    upward = [
        f"{item!r}: layer {LAYERS[layer_of(item.source)][0]!r} -> "
        f"{LAYERS[layer_of(item.target)][0]!r}"
        for item in IMPORTS
        if item.target in MODULES and layer_of(item.target) > layer_of(item.source)
    ]
    assert not upward, "imports that reach up a layer:\n" + "\n".join(upward)


def test_the_engine_never_imports_the_hosts():
    """What differs between kinds of model is in their tasks: the engine reaches a host's
    pieces (the PVN3D-style scene task's) through the tasks registry, never by an import."""
    hosts = (f"{PACKAGE}.adapters", f"{PACKAGE}.integrations")
    found = [
        repr(item)
        for item in IMPORTS
        if item.source.startswith(f"{PACKAGE}.engine")
        and any(item.target == h or item.target.startswith(h + ".") for h in hosts)
    ]
    assert not found, "the engine imports a host:\n" + "\n".join(found)


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def test_no_private_name_is_taken_from_another_module():
    taken = [
        repr(item)
        for item in IMPORTS
        if item.name is not None and _is_private(item.name) and item.target != item.source
    ]
    assert not taken, "private names used outside their module:\n" + "\n".join(taken)


def test_a_private_module_is_imported_only_inside_its_package():
    outside = []
    for item in IMPORTS:
        if item.target not in MODULES or item.target in SHARED_PRIVATE_MODULES:
            continue
        if not _is_private(item.target.rpartition(".")[2]):
            continue
        home = item.target.rpartition(".")[0]
        if item.source != home and not item.source.startswith(home + "."):
            outside.append(repr(item))
    assert not outside, "private modules imported from another package:\n" + "\n".join(outside)


def test_no_private_attribute_of_an_imported_module():
    """``from . import train; train._move(...)`` is the same as importing ``_move``."""
    problems = []
    for module, (path, _) in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        aliases = {}
        for item in IMPORTS:
            if item.source == module and item.name is None and item.target in MODULES:
                aliases[item.target.rpartition(".")[2]] = item.target
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom | ast.Import):
                for alias in node.names:
                    if alias.asname:
                        full = [i for i in IMPORTS if i.source == module and i.line == node.lineno]
                        for item in full:
                            if item.name is None and item.target.endswith("." + alias.name):
                                aliases[alias.asname] = item.target
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and _is_private(node.attr)
                and aliases[node.value.id] != module
            ):
                problems.append(f"{module}:{node.lineno} uses {node.value.id}.{node.attr}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("low", "high"),
    [
        ("prgcn_modules.registry", "prgcn_modules.plugins"),
        ("prgcn_modules.plugins", "prgcn_modules.builtin.plugin"),
        ("prgcn_modules.engine.task", "prgcn_modules.builtin.scene"),
        ("prgcn_modules.export", "prgcn_modules.engine.commands"),
        ("prgcn_modules.adapters.densefusion", "prgcn_modules.engine.checkpoint"),
        ("prgcn_modules.nn.prgcn", "prgcn_modules.data.bop"),
    ],
)
def test_the_layers_order_the_modules_that_were_once_circles(low, high):
    assert layer_of(low) < layer_of(high)
