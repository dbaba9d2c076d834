"""A run folder written by an older version resumes (or reports) under this one where the settings
mean the same: a setting spelled the old way, or a setting added since at the value that behaves
as before. Anything else is still refused."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mjx_robust import runfolder as io
from mjx_robust import runner
from mjx_robust.cli import parse_sets
from mjx_robust.errors import RunDirError
from tests.conftest import TINY_RUN


def _again(folder, **extra):
    sets = [a for a in TINY_RUN[TINY_RUN.index("--quiet") + 1 :] if a != "--set"]
    return runner.run_scenario(TINY_RUN[0], folder, seed=int(TINY_RUN[2]), overrides={**parse_sets(sets), **extra}, resume=True)


def _edit(folder, fn):
    path = folder / "summary.json"
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def test_old_spelling_of_a_setting_is_the_same_run(tmp_path):
    folder = tmp_path / "run"
    _again(folder, adapt_step_size="none")  # a fresh tiny run that adapts nothing
    _edit(folder, lambda d: d["config"].__setitem__("adapt_step_size", False))  # as older versions wrote it
    assert _again(folder, adapt_step_size="none")["status"] == "complete"
    _edit(folder, lambda d: d["config"].__setitem__("adapt_step_size", True))  # 'both': another run
    with pytest.raises(RunDirError, match="adapt_step_size=True"):
        _again(folder, adapt_step_size="none")


def test_a_setting_added_since_resumes_at_its_old_behaviour_only(finished_run, tmp_path, monkeypatch):
    folder = tmp_path / "run"
    shutil.copytree(finished_run, folder)
    now = json.loads((folder / "summary.json").read_text())["config"]["grad_clip"]
    _edit(folder, lambda d: d["config"].pop("grad_clip"))  # as if the folder predates grad_clip
    with pytest.raises(RunDirError, match=r"grad_clip=\(absent\)"):
        _again(folder)
    monkeypatch.setitem(runner.ABSENT_MEANS, "config", {"grad_clip": now})  # grad_clip's value then behaved as now
    assert _again(folder)["status"] == "complete"
    monkeypatch.setitem(runner.ABSENT_MEANS, "config", {"grad_clip": now + 1.0})  # a different behaviour: refused
    with pytest.raises(RunDirError, match="grad_clip"):
        _again(folder)


def test_nested_parameters_compare_leaf_by_leaf():
    assert io.flat_tree({"a": {"b": 1, "c": {"d": 2}}, "e": 3}) == {"a.b": 1, "a.c.d": 2, "e": 3}


def test_a_checkpoint_written_before_a_setting_was_added_resumes_at_its_old_behaviour(interrupted_run, tmp_path, monkeypatch):
    """The checkpoint's own identity follows the same rule as run.json: an unfinished run whose
    identity lacks a setting added since resumes where that setting's value behaves as before."""
    folder = tmp_path / "run"
    shutil.copytree(interrupted_run, folder)
    request = json.loads((folder / "run.json").read_text())
    grad_clip = request["config"].pop("grad_clip")
    (folder / "run.json").write_text(json.dumps(request))
    ck = dict(np.load(folder / "checkpoint.npz"))
    identity = json.loads(str(ck["run_identity"]))
    del identity["config"]["grad_clip"]
    ck["run_identity"] = np.asarray(json.dumps(identity, sort_keys=True))
    np.savez(folder / "checkpoint.npz", **ck)
    with pytest.raises(RunDirError, match="grad_clip"):
        _again(folder)
    monkeypatch.setitem(runner.ABSENT_MEANS, "config", {"grad_clip": grad_clip})
    summary = _again(folder)
    assert summary["status"] == "complete" and summary["resumed_at_round"] == int(ck["next_round"])
