"""The package's import graph, read from the source with :mod:`ast` (nothing is imported).

Prints (or, with ``--out``, writes) a markdown page: the module-level arrows between
``mjx_robust`` modules, grouped by package; the import cycles among them (there should be
none); and every import made inside a function, with the reason it stays there. The one
accepted reason is keeping ``mjx-robust list`` and ``--help`` free of JAX and MuJoCo: the
function-level import loads a scenario family lazily, or a heavy package (JAX, MuJoCo, rerun,
SciPy, PYPOWER) that the importing module does not load at module level already. Anything else
is listed with the reason ``none`` (``tests/test_layout.py`` asserts there is none).

    python scripts/import_graph.py [--root .] [--out benchmarks/layout.md]
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "mjx_robust"
#: third-party packages whose import is what ``mjx-robust list`` must not pay for
HEAVY = ("jax", "jaxlib", "blackjax", "mujoco", "dm_control", "mink", "rerun", "scipy", "pypower", "matplotlib")


@dataclass
class Import:
    importer: str
    target: str  # an mjx_robust module, or a top-level external package
    line: int
    function: str | None  # enclosing function (None: module level)
    internal: bool


@dataclass
class Graph:
    modules: dict[str, Path]
    imports: list[Import] = field(default_factory=list)

    def module_edges(self) -> dict[str, set[str]]:
        """Module-level arrows between package modules (a package's ``__init__`` counts as the package)."""
        edges: dict[str, set[str]] = {m: set() for m in self.modules}
        for imp in self.imports:
            if imp.internal and imp.function is None and imp.target != imp.importer:
                edges[imp.importer].add(imp.target)
        return edges

    def external_at_module_level(self) -> dict[str, set[str]]:
        out: dict[str, set[str]] = {m: set() for m in self.modules}
        for imp in self.imports:
            if not imp.internal and imp.function is None:
                out[imp.importer].add(imp.target)
        return out

    def closure(self, module: str) -> set[str]:
        """Package modules loaded (at module level, transitively, parents included) by importing ``module``."""
        edges = self.module_edges()
        seen: set[str] = set()
        todo = [module]
        while todo:
            m = todo.pop()
            for name in [m, *_parents(m)]:
                if name in self.modules and name not in seen:
                    seen.add(name)
                    todo.extend(edges[name])
        return seen

    def heavy(self, module: str) -> set[str]:
        """The heavy packages importing ``module`` loads."""
        ext = self.external_at_module_level()
        return {p for m in self.closure(module) for p in ext[m] if p in HEAVY}

    def all_edges(self) -> dict[str, set[str]]:
        """Every arrow between package modules, module-level and inside functions."""
        edges: dict[str, set[str]] = {m: set() for m in self.modules}
        for imp in self.imports:
            if imp.internal and imp.target != imp.importer:
                edges[imp.importer].add(imp.target)
        return edges

    def cycles(self) -> list[list[str]]:
        """Strongly connected components with more than one module of the graph of every arrow
        (module-level and inside functions: a function-level import closes a cycle as well)."""
        edges = self.all_edges()
        index: dict[str, int] = {}
        low: dict[str, int] = {}
        stack: list[str] = []
        on: set[str] = set()
        out: list[list[str]] = []
        counter = [0]

        def visit(v: str) -> None:  # Tarjan, recursive (the package has < 200 modules)
            index[v] = low[v] = counter[0]
            counter[0] += 1
            stack.append(v)
            on.add(v)
            for w in sorted(edges[v]):
                if w not in index:
                    visit(w)
                    low[v] = min(low[v], low[w])
                elif w in on:
                    low[v] = min(low[v], index[w])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in edges[v]:
                    out.append(sorted(comp))

        for v in sorted(self.modules):
            if v not in index:
                visit(v)
        return sorted(out)

    def function_imports(self) -> list[tuple[Import, str]]:
        """Every import inside a function, with the reason it stays there (``none`` if it has none)."""
        rows, seen = [], set()
        for imp in self.imports:
            key = (imp.importer, imp.function, imp.target)
            if imp.function is None or key in seen:  # one row per (module, function, target)
                continue
            seen.add(key)
            rows.append((imp, self.reason(imp)))
        return rows

    def reason(self, imp: Import) -> str:
        own_family = _family(imp.importer)
        if imp.internal:
            family = _family(imp.target)
            if family is not None and family != own_family:
                return f"lazy family: {family}"
            brings = self.heavy(imp.target) - self.heavy(imp.importer)
        else:
            brings = {imp.target} & set(HEAVY) - self.heavy(imp.importer)
        if brings:
            return "lazy heavy package: " + ", ".join(sorted(brings))
        return "none"


def _parents(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(len(parts) - 1, 0, -1)]


def _family(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) >= 3 and parts[:2] == [PACKAGE, "systems"] and parts[2] != "common":
        return parts[2]
    return None


def _module_name(root: Path, path: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(modules: dict[str, Path], name: str) -> str | None:
    """The longest package module that ``name`` (dotted) names or lies in."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        candidate = ".".join(parts[:i])
        if candidate in modules:
            return candidate
    return None


class _Visitor(ast.NodeVisitor):
    def __init__(self, graph: Graph, module: str, is_package: bool) -> None:
        self.graph, self.module, self.is_package = graph, module, is_package
        self.function: list[str] = []
        self.type_checking = 0

    def _function(self, node) -> None:
        self.function.append(node.name)
        self.generic_visit(node)
        self.function.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = _function

    def visit_Lambda(self, node) -> None:
        self.function.append("<lambda>")
        self.generic_visit(node)
        self.function.pop()

    def visit_If(self, node: ast.If) -> None:
        test = node.test
        if (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
            isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
        ):
            for child in node.orelse:
                self.visit(child)
            return  # imports for type checkers only: never run
        self.generic_visit(node)

    def _add(self, target: str, line: int) -> None:
        func = ".".join(self.function) if self.function else None
        internal = target.split(".")[0] == PACKAGE
        if internal:
            resolved = _resolve(self.graph.modules, target)
            if resolved is None or resolved == PACKAGE:
                return  # the top package's lazy __init__ (PEP 562): it imports nothing itself
            target = resolved
        else:
            target = target.split(".")[0]
        self.graph.imports.append(Import(self.module, target, line, func, internal))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.module.split(".")
            if not self.is_package:
                base = base[:-1]
            base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        if prefix == "__future__":
            return
        for alias in node.names:
            full = f"{prefix}.{alias.name}"
            if prefix.split(".")[0] == PACKAGE and full in self.graph.modules:
                self._add(full, node.lineno)  # from package import submodule
            else:
                self._add(prefix, node.lineno)


def analyse(root: str | os.PathLike = ".") -> Graph:
    """Parse every module of the package under ``root``."""
    root = Path(root)
    paths = sorted((root / PACKAGE).rglob("*.py"))
    graph = Graph(modules={_module_name(root, p): p for p in paths})
    for module, path in graph.modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        _Visitor(graph, module, path.name == "__init__.py").visit(tree)
    return graph


def _short(module: str) -> str:
    return module[len(PACKAGE) + 1 :] if module.startswith(PACKAGE + ".") else module


def _group(module: str) -> str:
    parts = module.split(".")
    if len(parts) >= 3 and parts[1] == "systems" and parts[2] != "common":
        return f"{PACKAGE}.systems.{parts[2]}"
    if len(parts) >= 3 and parts[1] == "mjx":
        return f"{PACKAGE}.mjx"
    return PACKAGE


def markdown(graph: Graph) -> str:
    edges = graph.module_edges()
    cycles = graph.cycles()
    rows = graph.function_imports()
    lines = [
        "# The package's layout: its import graph",
        "",
        "Generated by `python scripts/import_graph.py --out benchmarks/layout.md` from the source (stdlib",
        "`ast`; nothing is imported); `tests/test_layout.py` checks it. Arrows are module-level imports",
        "between `mjx_robust` modules (names without the `mjx_robust.` prefix); a package's `__init__`",
        "is the package. Heavy packages: " + ", ".join(HEAVY) + ".",
        "",
        f"{len(graph.modules)} modules, {sum(len(v) for v in edges.values())} module-level arrows, "
        f"{len(cycles)} cycles, {len(rows)} imports inside functions "
        f"({sum(r == 'none' for _, r in rows)} without a reason).",
        "",
        "## Cycles",
        "",
    ]
    lines += [" -> ".join(_short(m) for m in c) for c in cycles] or ["none"]
    lines += ["", "## Module-level arrows", ""]
    groups: dict[str, list[str]] = {}
    for m in sorted(graph.modules):
        groups.setdefault(_group(m), []).append(m)
    for g in sorted(groups):
        lines += [f"### {g}", "", "| module | imports | heavy packages it loads |", "|---|---|---|"]
        for m in groups[g]:
            targets = ", ".join(_short(t) for t in sorted(edges[m])) or "-"
            heavy = ", ".join(sorted(graph.heavy(m))) or "-"
            lines.append(f"| {_short(m)} | {targets} | {heavy} |")
        lines.append("")
    lines += [
        "## Imports inside functions",
        "",
        "The one accepted reason for an import to stay inside its function is keeping `mjx-robust list`",
        "and `--help` from loading JAX and MuJoCo: it loads a scenario family lazily, or a heavy package",
        "that its module does not load already (rerun is optional besides: the GPU machines run",
        "without it, `--no-record`). A row whose reason is `none` has no such reason: it",
        "should move to module level.",
        "",
        "| module | function | imports | reason |",
        "|---|---|---|---|",
    ]
    for imp, why in sorted(rows, key=lambda r: (r[0].importer, r[0].function, r[0].target)):
        lines.append(f"| {_short(imp.importer)} | {imp.function} | {_short(imp.target)} | {why} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=".", help="repository root (holds mjx_robust/)")
    parser.add_argument("--out", help="write the markdown here instead of printing it")
    args = parser.parse_args(argv)
    text = markdown(analyse(args.root))
    if args.out:
        out = Path(args.out)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
