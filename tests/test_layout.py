"""The package's layout: no import cycles, the run folder a leaf, ``mjx-robust list`` light, and the
generated files (benchmarks/layout.md, mjx_robust/builtin_listing.py) in step with the source."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


import_graph = _script("import_graph")
GRAPH = import_graph.analyse(ROOT)


def test_the_analysis_sees_the_package():
    assert {"mjx_robust.runfolder", "mjx_robust.engine", "mjx_robust.scenarios", "mjx_robust.systems.push.scenarios"} <= set(GRAPH.modules)
    edges = GRAPH.module_edges()
    assert "mjx_robust.engine" in edges["mjx_robust.runner"] and "mjx_robust.runfolder" in edges["mjx_robust.runner"]


def _package(root, files: dict[str, str]):
    """A small ``mjx_robust`` package under ``root`` with the given modules, analysed."""
    pkg = root / "mjx_robust"
    pkg.mkdir()
    for name, text in {"__init__.py": "", **files}.items():
        (pkg / name).write_text(text)
    return import_graph.analyse(root)


def test_the_analysis_finds_a_cycle_through_a_function_level_import(tmp_path):
    """The check could fail: a cycle closed by an import inside a function is found."""
    graph = _package(tmp_path, {"a.py": "from mjx_robust import b\n", "b.py": "def f():\n    from mjx_robust.a import g\n"})
    assert graph.cycles() == [["mjx_robust.a", "mjx_robust.b"]]
    ((imp, why),) = graph.function_imports()
    assert imp.importer == "mjx_robust.b" and imp.target == "mjx_robust.a" and why == "none"


def test_no_import_cycles():
    assert GRAPH.cycles() == []


def _function_import_rows(text):
    """The rows (module, function, imports, reason) of the table "Imports inside functions" of a layout page."""
    section = text.split("## Imports inside functions", 1)[1]
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in section.splitlines() if line.startswith("| ")]
    assert cells and cells[0] == ["module", "function", "imports", "reason"], cells[:1]
    return cells[1:]


def test_every_function_level_import_has_a_reason():
    """An import stays inside a function only to keep ``mjx-robust list`` and ``--help`` free of JAX and
    MuJoCo (a lazy family, or a heavy package its module does not load already); any other moves to module level."""
    unexplained = [
        f"{imp.importer}:{imp.line} ({imp.function}) imports {imp.target}" for imp, why in GRAPH.function_imports() if why == "none"
    ]
    assert not unexplained, unexplained
    rows = _function_import_rows((ROOT / "benchmarks" / "layout.md").read_text())
    assert len(rows) == len(GRAPH.function_imports())
    assert not [r for r in rows if r[3] == "none"]
    assert all(r[3].startswith(("lazy family: ", "lazy heavy package: ")) for r in rows), [r for r in rows if not r[3].startswith("lazy ")]


def test_a_function_level_import_without_a_reason_is_reported(tmp_path):
    """The check could fail: a light import inside a function gets the reason ``none`` in the table."""
    graph = _package(
        tmp_path,
        {"errors.py": "", "a.py": "import jax\n\ndef f():\n    import os\n    import scipy\n    from mjx_robust.errors import E\n"},
    )
    rows = _function_import_rows(import_graph.markdown(graph))
    assert rows == [["a", "f", "errors", "none"], ["a", "f", "os", "none"], ["a", "f", "scipy", "lazy heavy package: scipy"]]


def _internal(module):
    return {imp.target for imp in GRAPH.imports if imp.importer == module and imp.internal}


def test_runfolder_imports_only_leaf_helpers():
    """The store reads and writes arrays and JSON: it imports (at module level or inside a function)
    only leaf helpers of the package -- the errors, or a format helper that itself imports nothing
    of the package but the errors -- so nothing below it reaches back up to the engine or the registry."""
    mine = _internal("mjx_robust.runfolder")
    assert "mjx_robust.errors" in mine
    not_leaves = {m for m in mine if not _internal(m) <= {"mjx_robust.errors"}}
    assert not not_leaves, not_leaves
    assert not mine & {"mjx_robust.engine", "mjx_robust.scenarios", "mjx_robust.runner", "mjx_robust.recording", "mjx_robust.sharding"}


def test_the_core_imports_nothing_of_the_paper_package():
    """The paper's experiments (mjx_robust.paper) read what the core writes; no module outside it imports
    it, at module level or inside a function, except the command line that offers its commands."""
    users = {
        imp.importer
        for imp in GRAPH.imports
        if imp.internal and (imp.target == "mjx_robust.paper" or imp.target.startswith("mjx_robust.paper."))
    }
    outside = {m for m in users if m != "mjx_robust.cli" and not m.startswith("mjx_robust.paper")}
    assert not outside, outside
    assert "mjx_robust.cli" in users  # the scan sees the package's imports of it
    assert {"mjx_robust.paper.claims", "mjx_robust.paper.sanity", "mjx_robust.paper.efficacy", "mjx_robust.paper.coverage"} <= set(
        GRAPH.modules
    )


@pytest.mark.parametrize("argv", [["list"], ["list", "--json"], ["--help"], ["run", "--help"]])
def test_list_and_help_import_neither_jax_nor_mujoco(argv):
    """``python -m mjx_robust.cli list`` (and ``--help``) in a fresh process: JAX, MuJoCo and the families stay unloaded."""
    code = (
        "import runpy, sys\n"
        f"sys.argv = ['mjx-robust', *{argv!r}]\n"
        "try:\n"
        "    runpy.run_module('mjx_robust.cli', run_name='__main__', alter_sys=True)\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "print('loaded:' + ','.join(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'mujoco') or m.startswith('mjx_robust.systems'))))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-800:]
    assert proc.stdout.strip().splitlines()[-1] == "loaded:", proc.stdout[-500:]
    if argv[0] == "list":
        assert "toy-gaussian" in proc.stdout and "push-franka" in proc.stdout


def test_every_family_is_reached_only_through_the_registry_map():
    """The core imports no family at module level; families are loaded by name (the registry's map)."""
    edges = GRAPH.module_edges()
    core = [m for m in GRAPH.modules if not m.startswith("mjx_robust.systems")]
    reach = {m: {t for t in edges[m] if t.startswith("mjx_robust.systems.") and t != "mjx_robust.systems.common"} for m in core}
    assert not {m: r for m, r in reach.items() if r}


def test_layout_md_is_what_the_script_writes():
    assert (ROOT / "benchmarks" / "layout.md").read_text() == import_graph.markdown(GRAPH), (
        "benchmarks/layout.md is out of date: python scripts/import_graph.py --out benchmarks/layout.md"
    )


@pytest.mark.slow
def test_the_generated_listing_matches_the_specs():
    """``mjx-robust list`` shows what each family's spec states (description, failure, dims)."""
    from mjx_robust import builtin_listing, scenarios

    assert sorted(builtin_listing.LISTING) == sorted(scenarios.BUILTIN)
    assert (ROOT / "mjx_robust" / "builtin_listing.py").read_text() == scenarios.listing_source(), (
        "mjx_robust/builtin_listing.py is out of date: python scripts/scenario_listing.py"
    )
