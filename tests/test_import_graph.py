"""No import cycle among crossview's, server's and worker's modules, and imports run one way between
the packages and between the server's layers (docs/architecture.md "Layers").

The graph is read from the source with ``ast``, nothing is imported (so this test needs no torch):
every ``import`` and ``from ... import`` statement counts, at module level and inside functions
alike, because an import inside a function that dodges a cycle is still a cycle, only one that
fails later, at the first call. Relative imports are resolved against the importing module's
package, and a name taken from a package (``from crossview.geometry import shape_transfer``)
leads to the module that defines it, following the package ``__init__``'s re-exports: importing
a re-exported name runs the defining module, not just the ``__init__``. Importing a module also
runs its parent packages' ``__init__`` first; that edge is left out (a package's ``__init__``
importing its own submodules is how packages are built, and Python runs it first whatever the
import order).
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def module_files(root: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file under ``root`` (the folder of ``package``)."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = [package, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


class ImportGraph:
    """Who imports whom among the modules of one or more package trees, read with ``ast``."""

    def __init__(self, *trees: tuple[Path, str]):
        self.files = {}
        for root, package in trees:
            self.files.update(module_files(root, package))
        self.trees = {name: ast.parse(path.read_text(), str(path)) for name, path in self.files.items()}
        self.edges = {name: sorted(self._imports_of(name)) for name in self.files}

    def is_package(self, module: str) -> bool:
        return self.files[module].name == "__init__.py"

    def _absolute(self, module: str, node: ast.ImportFrom) -> str:
        """The module named by ``from <node.module> import ...``, relative levels resolved."""
        if not node.level:
            return node.module or ""
        base = module.split(".")
        if not self.is_package(module):
            base.pop()  # a plain module's level 1 is its package
        base = base[:len(base) - (node.level - 1)]
        return ".".join(base + ([node.module] if node.module else []))

    def defining_module(self, package: str, name: str, seen: frozenset = frozenset()) -> str:
        """Where ``from package import name`` leads: the submodule ``package.name``, or the module
        the package's ``__init__`` re-exports ``name`` from (followed further), else the package."""
        if f"{package}.{name}" in self.files:
            return f"{package}.{name}"
        if package not in self.files or not self.is_package(package) or package in seen:
            return package
        for node in self.trees[package].body:  # re-exports sit at the __init__'s top level
            if isinstance(node, ast.ImportFrom):
                source = self._absolute(package, node)
                for alias in node.names:
                    if (alias.asname or alias.name) == name and source in self.files:
                        return self.defining_module(source, alias.name, seen | {package})
        return package

    def _imports_of(self, module: str) -> set[str]:
        found = set()
        for node in ast.walk(self.trees[module]):  # every statement, function bodies included
            if isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names if alias.name in self.files)
            elif isinstance(node, ast.ImportFrom):
                source = self._absolute(module, node)
                if source not in self.files:
                    continue
                for alias in node.names:
                    found.add(source if alias.name == "*" else self.defining_module(source, alias.name))
        found.discard(module)
        return found

    def cycles(self) -> list[tuple[list[str], list[str]]]:
        """The strongly connected components with more than one module (Tarjan), sorted: each as
        its sorted members and one shortest cycle through the first of them."""
        index, low, stack, on_stack, components = {}, {}, [], set(), []

        def visit(node: str) -> None:
            index[node] = low[node] = len(index)
            stack.append(node)
            on_stack.add(node)
            for succ in self.edges[node]:
                if succ not in index:
                    visit(succ)
                    low[node] = min(low[node], low[succ])
                elif succ in on_stack:
                    low[node] = min(low[node], index[succ])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))

        for node in sorted(self.edges):
            if node not in index:
                visit(node)
        return sorted((component, self._cycle_through(component)) for component in components)

    def _cycle_through(self, component: list[str]) -> list[str]:
        """One closed path start -> ... -> start inside a strongly connected component."""
        members, start = set(component), component[0]
        # Breadth-first from start's successors back to start: the shortest such path.
        parents = {succ: start for succ in self.edges[start] if succ in members}
        frontier = list(parents)
        while start not in parents:
            nxt = []
            for node in frontier:
                for succ in self.edges[node]:
                    if succ in members and succ not in parents:
                        parents[succ] = node
                        nxt.append(succ)
            frontier = nxt
        path, node = [start], parents[start]
        while node != start:
            path.append(node)
            node = parents[node]
        return [start, *reversed(path[1:]), start]


# Each top-level folder and the package it is imported as (pyproject.toml's package-dir; the
# checkout maps the same names, crossview/__init__.py).
PACKAGES = {"crossview": "crossview", "server": "crossview.server", "worker": "crossview.worker"}
LIBRARY, SERVER, WORKER = PACKAGES["crossview"], PACKAGES["server"], PACKAGES["worker"]


def graph_of(root: Path) -> ImportGraph:
    return ImportGraph(*((root / folder, package) for folder, package in PACKAGES.items()))


def project_graph() -> ImportGraph:
    return graph_of(REPO)


def test_the_project_has_no_import_cycle():
    graph = project_graph()
    for module in ("crossview.geometry.camera", "crossview.server.api.app", "crossview.worker.agent"):
        assert module in graph.edges  # the walk found each package
    cycles = graph.cycles()
    assert not cycles, "import cycles:\n" + "\n".join(
        f"{', '.join(members)} (e.g. {' -> '.join(cycle)})" for members, cycle in cycles)


def write_package(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_walk_finds_cycles_hidden_in_functions_relative_imports_and_re_exports(tmp_path):
    # pkg.a imports pkg.b at module level; pkg.b imports pkg.a back inside a function, through
    # a relative import of a name pkg/__init__ re-exports from pkg.a.
    pkg = write_package(tmp_path / "pkg", {
        "__init__.py": "from pkg.a import helper\n",
        "a.py": "from pkg.b import other\n\ndef helper():\n    return other()\n",
        "b.py": "def other():\n    from . import helper\n    return helper\n",
        "sub/__init__.py": "",
        "sub/c.py": "from ..b import other\nimport pkg.a\n",
    })
    graph = ImportGraph((pkg, "pkg"))
    assert graph.edges["pkg.b"] == ["pkg.a"]  # through the re-export, not to pkg's __init__
    assert graph.edges["pkg.sub.c"] == ["pkg.a", "pkg.b"]  # `..` from a subpackage's module
    assert graph.cycles() == [(["pkg.a", "pkg.b"], ["pkg.a", "pkg.b", "pkg.a"])]
    # Imports that run one way are no cycle, and a name the __init__ defines itself leads there.
    write_package(pkg, {"b.py": "def other():\n    return 1\n", "sub/c.py": "from pkg import VERSION\n",
                        "__init__.py": "from pkg.a import helper\nVERSION = 1\n"})
    graph = ImportGraph((pkg, "pkg"))
    assert graph.edges["pkg.sub.c"] == ["pkg"]
    assert graph.cycles() == []


# The server's layers, lowest first: a module may import modules of its own layer and of the layers
# below it, never above (docs/architecture.md "Layers"). Adding a layer is one entry here.
SERVER_LAYERS = ("crossview.server.core", "crossview.server.store", "crossview.server.services", "crossview.server.api", "crossview.server.cli")

# What of the library the server may use: geometry, file formats (crossview.formats; crossview.masks,
# the labeling tools' mask files) and the data-only modules (specs, the check, the comparison's label
# draw, the worker protocol's shapes, the threads per local worker, the names rule). Never the
# training loop, the model or the losses: the server process stays light and never trains.
SERVER_MAY_USE = ("crossview.geometry", "crossview.formats", "crossview.masks", "crossview.errors",
                  "crossview.names", "crossview.check", "crossview.compare", "crossview.train.spec", "crossview.wire",
                  "crossview.threads", "crossview.classes")  # classes: a rig's class names and colours (issue 25)

# The one door from the library to the service and the worker: the `crossview` command line, which
# hands `serve`, `token` and `worker` to their process entry points.
COMMAND_LINE = "crossview.cli"
ENTRY_POINTS = ("crossview.server.cli", "crossview.worker.cli")


def under(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in ([prefixes] if isinstance(prefixes, str) else prefixes))


def layer_of(module: str) -> int | None:
    for i, layer in enumerate(SERVER_LAYERS):
        if under(module, layer):
            return i
    return None


def package_of(module: str) -> str:
    """SERVER, WORKER or LIBRARY: the server and the worker may live inside the library's package."""
    return next(p for p in (SERVER, WORKER, LIBRARY) if under(module, p))


def forbidden_edges(graph: ImportGraph) -> list[str]:
    """Every import that runs against the arrows, as 'importer -> imported: why'."""
    found = []
    for module, targets in graph.edges.items():
        for target in targets:
            why = None
            mine, theirs = package_of(module), package_of(target)
            if mine == theirs == SERVER:
                low, high = layer_of(module), layer_of(target)
                if low is None or high is None:
                    why = "every server module lives in a layer's folder"
                elif high > low:
                    why = f"{SERVER_LAYERS[low]} imports the layer above it, {SERVER_LAYERS[high]}"
            elif (mine, theirs) == (SERVER, WORKER):
                why = "the server never imports the worker"
            elif (mine, theirs) == (SERVER, LIBRARY) and not under(target, SERVER_MAY_USE):
                why = "the server uses the library's geometry, formats and specs only, never its training"
            elif (mine, theirs) == (WORKER, SERVER):
                why = "the worker talks to the server over HTTP only"
            elif mine == LIBRARY and theirs in (SERVER, WORKER):
                if module != COMMAND_LINE or not under(target, ENTRY_POINTS):
                    why = "the library imports neither server nor worker (but its command line their entry points)"
            if why:
                found.append(f"{module} -> {target}: {why}")
    return sorted(found)


def test_imports_run_one_way_between_packages_and_server_layers():
    graph = project_graph()
    # Every subcommand's module is a real import of the command line, so its edges are seen.
    assert {"crossview.server.cli.serve", "crossview.server.cli.token", "crossview.worker.cli"} <= set(graph.edges[COMMAND_LINE])
    assert not forbidden_edges(graph), "imports against the arrows:\n" + "\n".join(forbidden_edges(graph))


def test_the_layer_rule_finds_upward_and_cross_package_edges(tmp_path):
    files = {
        "server/__init__.py": "", "server/core/__init__.py": "", "server/store/__init__.py": "",
        "server/api/__init__.py": "", "server/loose.py": "",
        "server/core/domain.py": "",
        # a store that imports the API layer above it (the kind of edge the layers forbid)
        "server/store/runs.py": "from crossview.server.api.app import make\nfrom crossview.server.core.domain import x\n",
        "server/api/app.py": "from crossview.server.store.runs import RunStore\nimport crossview.worker.job\n\ndef make():\n    pass\n",
        "worker/__init__.py": "", "worker/job.py": "from crossview.server.store import runs\n",
        "crossview/__init__.py": "", "crossview/cli.py": "import crossview.server.api.app\n",
        "crossview/train/__init__.py": "", "crossview/train/loop.py": "",
        "server/core/uses.py": "from crossview.train import loop\nimport crossview.server.loose\n",
    }
    write_package(tmp_path, files)
    graph = graph_of(tmp_path)
    assert forbidden_edges(graph) == sorted([
        "crossview.cli -> crossview.server.api.app: the library imports neither server nor worker (but its command line their entry points)",
        "crossview.server.api.app -> crossview.worker.job: the server never imports the worker",
        "crossview.server.core.uses -> crossview.train.loop: the server uses the library's geometry, formats and specs only, never its training",
        "crossview.server.core.uses -> crossview.server.loose: every server module lives in a layer's folder",
        "crossview.server.store.runs -> crossview.server.api.app: crossview.server.store imports the layer above it, crossview.server.api",
        "crossview.worker.job -> crossview.server.store.runs: the worker talks to the server over HTTP only",
    ])


def test_the_servers_calibration_checks_and_token_commands_load_without_torch(tmp_path):
    """The server's domain and manifest validate cameras with crossview.geometry's Camera and ROI,
    and `crossview token` refuses a bad name through them: neither may pay torch's import (about
    3 s of CPU per process; ~100 test call sites start such a process)."""
    import subprocess
    import sys

    code = ("import sys, crossview.server.core.domain, crossview.server.core.manifest, crossview.geometry; "
            "from crossview.geometry import Camera, ROI, Rig; assert 'torch' not in sys.modules, 'torch loaded'; "
            "crossview.geometry.shape_transfer; assert 'torch' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp_path,
                   env={**__import__("os").environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
