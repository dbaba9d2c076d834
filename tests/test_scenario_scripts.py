"""Every script in scenarios/ answers --help (its docstring and its options) before any JAX work."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.py"))


def test_there_are_scripts_and_a_readme_row_for_each():
    readme = (SCRIPTS[0].parent / "README.md").read_text()
    assert len(SCRIPTS) >= 5
    for script in SCRIPTS:
        assert f"`{script.name}`" in readme, f"scenarios/README.md does not list {script.name}"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_help(script, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)  # a script that did work would write under runs/ here
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(script), run_name="__main__")
    assert exc.value.code == 0
    out = capsys.readouterr().out
    first_line = runpy.run_path(str(script))["__doc__"].strip().splitlines()[0]
    assert out.startswith("usage:") and first_line in out
    assert list(tmp_path.iterdir()) == []
