"""The import graph's rules (docs/architecture.md, "Import rules"), checked on the source.

Every ``import`` of ``dstdata``/``dsttrain`` code — at module level or inside a function (a lazy
import is still a dependency), but not under ``if TYPE_CHECKING:`` — is read from the syntax
tree, and:

* **layers**: a module's component (``core``, ``dstdata.store``, ``dstdata.ingest`` …, the
  longest matching entry of :data:`RULES`) imports only itself and the components its entry
  lists — so the core imports nothing of ours, the store only the core, no part of dstdata
  imports dsttrain, and dsttrain only dstdata's library components;
* **private names**: ``_name`` defined in a module is imported by no other module, and
  ``pkg._module`` by no module outside ``pkg``;
* **no circles** between modules.

A module outside every component fails too: a new top-level module or package gets an entry
here and a line in docs/architecture.md.
"""

from __future__ import annotations

import ast
import functools
import importlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("dstdata", "dsttrain")

#: dstdata's vocabulary: value types, errors and pure geometry; they import only each other.
CORE = (
    "dstdata._version",
    "dstdata.errors",
    "dstdata.types",
    "dstdata.imagefile",
    "dstdata.camera",
    "dstdata.lens",
    "dstdata.lidar",
    "dstdata.fov",
    "dstdata.schema_files",
)

_BASE = {"core", "dstdata.store"}
_DATA_LIB = {  # dstdata's library: what dsttrain may build on
    "core", "dstdata", "dstdata.store", "dstdata.scheduler", "dstdata.sources", "dstdata.synth",
    "dstdata.ingest", "dstdata.adjust", "dstdata.segment", "dstdata.motion",
}
_DATA_ALL = {
    "core", "dstdata.store", "dstdata.sources", "dstdata.synth", "dstdata.scheduler",
    "dstdata.ingest", "dstdata.adjust", "dstdata.segment", "dstdata.motion",
    "dstdata.layers_io", "dstdata.validate", "dstdata.view", "dstdata.repair", "dstdata.demo",
    "dstdata.cli_args", "dstdata.testing",
}

#: component → the components it may import (besides itself).
RULES: dict[str, set[str]] = {
    "core": set(),
    # storage, readers, synthetic datasets, the Dask runner: on the core only
    "dstdata.store": {"core"},
    "dstdata.sources": {"core"},
    "dstdata.synth": {"core"},
    "dstdata.scheduler": {"core"},
    "dstdata.testing": {"core", "dstdata.sources"},
    # the steps that write a store
    "dstdata.ingest": _BASE | {"dstdata.sources", "dstdata.scheduler"},
    "dstdata.adjust": _BASE | {"dstdata.scheduler"},
    "dstdata.segment": _BASE | {"dstdata.scheduler"},
    "dstdata.motion": _BASE | {"dstdata.scheduler"},
    "dstdata.layers_io": _BASE,
    # checking, repairing and looking at a store
    "dstdata.validate": _BASE,
    "dstdata.view": _BASE,
    "dstdata.repair": _BASE | {"dstdata.sources", "dstdata.ingest", "dstdata.validate"},
    # the shells
    "dstdata.demo": _BASE | {"dstdata.sources", "dstdata.synth", "dstdata.ingest",
                             "dstdata.adjust", "dstdata.validate", "dstdata.view"},
    "dstdata.cli_args": {"core", "dstdata.scheduler"},
    "dstdata.cli": _DATA_ALL,
    "dstdata": _BASE,  # the package's own API: open_store, Frame, …
    # dsttrain: plain-array cores, then streaming, training, evaluation, the recipe
    "dsttrain": {"dsttrain._version"},
    "dsttrain._version": set(),
    "dsttrain.scale": {"core"},
    "dsttrain.metrics": {"core"},
    "dsttrain.report": {"core", "dsttrain.scale", "dsttrain.metrics"},
    "dsttrain.nets": {"core"},
    "dsttrain.sampler": {"core"},
    "dsttrain.data": _BASE | {"dsttrain.sampler"},
    "dsttrain.train": _BASE | {"dsttrain.data", "dsttrain.sampler", "dsttrain.nets"},
    "dsttrain.predict": _BASE | {"dstdata.scheduler", "dsttrain.train", "dsttrain.data",
                                 "dsttrain.nets"},
    "dsttrain.segnet": _BASE | {"dstdata.segment", "dsttrain.train", "dsttrain.nets"},
    "dsttrain.store_eval": _BASE | {"dsttrain.scale", "dsttrain.metrics", "dsttrain.report"},
    "dsttrain.pipeline": _BASE | {"dstdata.sources", "dstdata.adjust", "dstdata.segment",
                                  "dstdata.motion", "dsttrain.data", "dsttrain.sampler",
                                  "dsttrain.train", "dsttrain.predict", "dsttrain.store_eval",
                                  "dsttrain.report", "dsttrain.metrics", "dsttrain.scale"},
    "dsttrain.demo": _DATA_LIB | {"dsttrain.pipeline", "dsttrain.report"},
    # the run/demo subcommands live beside the pipeline but are part of the CLI
    "dsttrain.pipeline.cli": set(),
    "dsttrain.cli": _DATA_LIB | {"dstdata.cli_args"} | {
        "dsttrain.scale", "dsttrain.metrics", "dsttrain.report", "dsttrain.nets",
        "dsttrain.sampler", "dsttrain.data", "dsttrain.train", "dsttrain.predict",
        "dsttrain.segnet", "dsttrain.store_eval", "dsttrain.pipeline", "dsttrain.demo",
        "dsttrain._version"},
}
#: modules that belong to another component than their path says
ALIASES = {"dsttrain.pipeline.cli": "dsttrain.cli"}


@dataclass(frozen=True)
class Import:
    """``importer`` imports ``target`` (a module), naming ``names`` from it (empty for a
    plain ``import``); at ``file:line``."""

    importer: str
    target: str
    names: tuple[str, ...]
    file: str
    line: int

    def __str__(self) -> str:
        what = f"from {self.target} import {', '.join(self.names)}" if self.names else (
            f"import {self.target}")
        return f"{self.file}:{self.line}: {what}"


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the two packages: dotted name → file."""
    return {_module_name(root, p): p for top in TOPS for p in sorted((root / top).rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _statements(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    pending: list[ast.AST] = list(tree.body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            pending.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        pending.extend(ast.iter_child_nodes(node))


def _file_imports(name: str, path: Path, rel: str, mods: dict[str, Path]) -> Iterator[Import]:
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in _statements(ast.parse(path.read_text(), filename=rel)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in TOPS:
                    yield Import(name, alias.name, (), rel, node.lineno)
            continue
        if node.level:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        if target.split(".")[0] not in TOPS:
            continue
        names = []
        for alias in node.names:
            if f"{target}.{alias.name}" in mods:
                yield Import(name, f"{target}.{alias.name}", (), rel, node.lineno)
            else:
                names.append(alias.name)
        if names:
            yield Import(name, target, tuple(names), rel, node.lineno)


@functools.cache
def imports(root: Path = ROOT) -> tuple[Import, ...]:
    """Every runtime import of our own code by our own code, resolved to modules:
    ``from pkg import sub`` where ``sub`` is a module is an import of ``pkg.sub``."""
    mods = modules(root)
    out = [imp for name, path in mods.items()
           for imp in _file_imports(name, path, str(path.relative_to(root)), mods)]
    return tuple(sorted(out, key=lambda i: (i.file, i.line)))


def unresolved(root: Path = ROOT, extra: tuple[str, ...] = ()) -> list[str]:
    """Imports of our code (by the packages and by the files under ``extra``: tests, bench)
    whose module or name does not exist — a lazy import left behind by a move fails only
    when it runs."""
    mods = modules(root)
    found = list(imports(root))
    for folder in extra:
        for path in sorted((root / folder).rglob("*.py")):
            rel = str(path.relative_to(root))
            found.extend(_file_imports(_module_name(root, path), path, rel, mods))
    out = []
    for imp in found:
        if imp.target not in mods:
            out.append(f"{imp}: no module {imp.target}")
            continue
        module = importlib.import_module(imp.target)
        out.extend(f"{imp}: {imp.target} has no {n!r}" for n in imp.names
                   if n != "*" and not hasattr(module, n))
    return out


def component(module: str) -> str | None:
    """The :data:`RULES` entry ``module`` belongs to (None: none)."""
    if module in CORE:
        return "core"
    parts = module.split(".")
    for n in range(len(parts), 1, -1):
        prefix = ".".join(parts[:n])
        if prefix in RULES:
            return ALIASES.get(prefix, prefix)
    return module if module in TOPS else None  # a package's API is its __init__ alone


def layer_violations(root: Path = ROOT) -> list[str]:
    out = []
    for imp in imports(root):
        src, dst = component(imp.importer), component(imp.target)
        if src is None or dst is None or src == dst:
            continue
        if dst not in RULES[src]:
            allowed = ", ".join(sorted(RULES[src])) or "nothing of ours"
            out.append(f"{imp}: {src} imports {dst} (it may import: {allowed})")
    return out


def unplaced_modules(root: Path = ROOT) -> list[str]:
    return sorted(m for m in modules(root) if component(m) is None)


def _private(part: str) -> bool:
    return part.startswith("_") and not part.startswith("__")


def private_violations(root: Path = ROOT) -> list[str]:
    """``from M import _x`` outside ``M``; ``P._m`` (or anything under it) outside ``P``."""
    mods = modules(root)
    out = []
    for imp in imports(root):
        parts = imp.target.split(".")
        for i, part in enumerate(parts):
            owner = ".".join(parts[:i])
            if _private(part) and not (imp.importer == owner
                                       or imp.importer.startswith(owner + ".")):
                out.append(f"{imp}: {imp.target} is private to {owner}")
        for n in imp.names:
            if not _private(n) or imp.importer == imp.target:
                continue
            is_package = mods[imp.target].name == "__init__.py" if imp.target in mods else False
            if is_package and imp.importer.startswith(imp.target + "."):
                continue
            out.append(f"{imp}: {n} is private to {imp.target}")
    return out


def cycles(root: Path = ROOT) -> list[list[str]]:
    """The import circles between modules (strongly connected sets of more than one)."""
    graph: dict[str, set[str]] = {m: set() for m in modules(root)}
    for imp in imports(root):
        if imp.target in graph and imp.target != imp.importer:
            graph[imp.importer].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                found.append(sorted(scc))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


# ------------------------------------------------------------------------------- the rules


def test_every_module_has_a_component() -> None:
    missing = unplaced_modules()
    assert not missing, (
        f"{missing}: in no component of tests/test_import_rules.py RULES; add an entry (what "
        "it may import) and a line in docs/architecture.md")


def test_every_import_resolves() -> None:
    bad = unresolved(extra=("tests", "bench"))
    assert not bad, "imports of modules or names that do not exist:\n" + "\n".join(bad)


def test_layers() -> None:
    bad = layer_violations()
    assert not bad, "imports across the layers that the rules forbid:\n" + "\n".join(bad)


def test_no_private_name_imported_from_another_module() -> None:
    bad = private_violations()
    assert not bad, "private names imported from outside their owner:\n" + "\n".join(bad)


def test_no_import_circles() -> None:
    found = cycles()
    assert not found, "import circles:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_the_rules_name_real_components() -> None:
    known = set(RULES) | {"core"}
    for name, allowed in RULES.items():
        assert allowed <= known, f"{name} names unknown components {allowed - known}"
    names = set(modules())
    for name in set(RULES) - {"core"}:
        assert any(m == name or m.startswith(name + ".") for m in names), f"{name}: no module"


# ------------------------------------------------------------- the checker on planted faults


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_checker_finds_planted_faults(tmp_path) -> None:
    root = _tree(tmp_path, {
        "dstdata/__init__.py": "from dstdata.store import open_store\n",
        "dstdata/errors.py": "",
        # the core importing the store, lazily: a layer fault
        "dstdata/types.py": "def f():\n    from dstdata.store import open_store\n",
        "dstdata/store/__init__.py": "from dstdata.store.store import open_store\n",
        "dstdata/store/_fs.py": "x = 1\n",
        # a private module inside its own package: fine; a type-only import: not counted
        "dstdata/store/store.py": (
            "from typing import TYPE_CHECKING\nfrom dstdata.store._fs import x\n"
            "if TYPE_CHECKING:\n    from dstdata.ingest import engine\n"
            "def open_store():\n    pass\n"),
        "dstdata/ingest/__init__.py": "",
        "dstdata/ingest/engine.py": "from dstdata.ingest.cluster import run\ndef _load():\n"
                                    "    pass\n",
        # a circle, and a private name taken from a sibling module
        "dstdata/ingest/cluster.py": "from dstdata.ingest.engine import _load\ndef run():\n"
                                     "    pass\n",
        "dstdata/cli.py": "def _add_scheduler():\n    pass\n",
        # dsttrain: a private name of dstdata.cli, a private module of dstdata.store, and the
        # dstdata CLI itself (not part of dstdata's library)
        "dsttrain/__init__.py": "",
        "dsttrain/predict.py": "from dstdata.cli import _add_scheduler\n"
                               "from dstdata.store import _fs\n",
        "dsttrain/report.py": "",
    })
    assert unplaced_modules(root) == []
    assert layer_violations(root) == [
        "dstdata/types.py:2: from dstdata.store import open_store: core imports dstdata.store "
        "(it may import: nothing of ours)",
        "dsttrain/predict.py:1: from dstdata.cli import _add_scheduler: dsttrain.predict "
        "imports dstdata.cli (it may import: core, dstdata.scheduler, dstdata.store, "
        "dsttrain.data, dsttrain.nets, dsttrain.train)",
    ]
    assert private_violations(root) == [
        "dstdata/ingest/cluster.py:1: from dstdata.ingest.engine import _load: _load is "
        "private to dstdata.ingest.engine",
        "dsttrain/predict.py:1: from dstdata.cli import _add_scheduler: _add_scheduler is "
        "private to dstdata.cli",
        "dsttrain/predict.py:2: import dstdata.store._fs: dstdata.store._fs is private to "
        "dstdata.store",
    ]
    assert cycles(root) == [["dstdata.ingest.cluster", "dstdata.ingest.engine"]]
    (root / "dstdata" / "browse.py").write_text("")
    assert unplaced_modules(root) == ["dstdata.browse"]
