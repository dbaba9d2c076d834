"""Fault injection on run folders: every file of a finished and of an interrupted run is
truncated, bit-flipped, deleted or made unreadable, then every command is run on a copy. Each must
either work (and give the undamaged run's result) or end in one line and exit 2; none may change a
result the finished run already had, and none may end in a traceback.

The cases run in-process through ``mjx_robust.cli.main`` on copies of one shared finished run
(``finished_run`` in conftest.py). With ``MJX_ROBUST_FAULT_TABLE=DIR`` set, the test also writes
its table to ``DIR/fault_table.md`` and ``DIR/fault_table.json``: ``scripts/fault_table.py`` does that
for ``benchmarks/faults/``.
"""

from __future__ import annotations

import contextlib
import io as _io
import json
import os
import shutil
import time
import traceback
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_RUN

from mjx_robust import runfolder as io
from mjx_robust.cli import main
from mjx_robust.recording import entity_paths

VOLATILE = {"wall_time_s", "main_wall_time_s", "resumed_at_round", "device", "phases", "compilation_cache"}
FINISHED_FILES = ("run.json", "history.npz", "populations.npz", "summary.json", "stress_test.json", "failures.rrd")
INTERRUPTED_FILES = ("run.json", "checkpoint.npz", "rounds.jsonl")
DAMAGES = ("truncate", "flip", "delete", "unreadable")
RESULTS = ("run.json", "summary.json", "history.npz", "populations.npz")  # what a finished run has and no command may change
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


pytestmark = pytest.mark.usefixtures("xla_cache")  # ~130 commands rebuild the same few XLA programs


def commands(folder: Path, state: str) -> dict[str, list[str]]:
    cmds = {
        "run --resume": ["run", *TINY_RUN, "--out", str(folder), "--resume"],
        "run": ["run", *TINY_RUN, "--out", str(folder)],
        "stress-test": ["stress-test", str(folder), "--samples", "64"],
    }
    if state == "finished":
        cmds["record"] = ["record", str(folder)]
    return cmds


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flip":
        buf = bytearray(data)
        for pos in (len(buf) // 3, len(buf) // 2, (2 * len(buf)) // 3):
            buf[pos] ^= 0xFF
        path.write_bytes(bytes(buf))
    elif how == "delete":
        path.unlink()
    elif how == "unreadable":
        if AS_ROOT:  # root reads a mode-000 file: a folder in its place is what root cannot read as a file
            path.unlink()
            path.mkdir()
        else:
            path.chmod(0)
    else:  # pragma: no cover
        raise ValueError(how)


def call(argv: list[str]) -> tuple[int | str, str, str]:
    """(exit code or 'TRACEBACK', stdout, stderr) of the CLI run in-process."""
    out, err = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc: int | str = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - a traceback is the outcome under test
            rc = "TRACEBACK"
            err.write(traceback.format_exc())
    return rc, out.getvalue(), err.getvalue()


def _strip(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in VOLATILE}


def _stress_view(path: Path) -> dict:
    """The stress test's results without its timings and device (top level and the failure-mode pass)."""
    view = {k: v for k, v in io.read_json(path).items() if k not in ("wall_time_s", "device", "phases")}
    if isinstance(view.get("failure_modes"), dict):
        view["failure_modes"] = {k: v for k, v in view["failure_modes"].items() if k != "wall_time_s"}
    return view


def _arrays_equal(a: Path, b: Path, skip=("wall_time",)) -> bool:
    x, y = io.read_npz(a), io.read_npz(b)
    return set(x) == set(y) and all(np.array_equal(x[k], y[k]) for k in x if k not in skip)


class Reference:
    """The undamaged runs and what each command gives on them."""

    def __init__(self, finished: Path, interrupted: Path, resume_stdout: str):
        self.finished, self.interrupted, self.resume_stdout = finished, interrupted, resume_stdout
        self.summary = _strip(io.read_json(finished / "summary.json"))
        self.stress = _stress_view(finished / "stress_test.json")
        self.bytes = {name: (finished / name).read_bytes() for name in RESULTS}


def judge(ref: Reference, state: str, folder: Path, file: str, command: str, rc, stdout: str, stderr: str) -> tuple[str, list[str]]:
    """(outcome for the table, problems: empty when the outcome is acceptable)."""
    problems = []
    lines = [line for line in stderr.splitlines() if line.strip()]
    if rc == "TRACEBACK" or "Traceback" in stderr:
        return "TRACEBACK " + (lines[-1] if lines else ""), ["traceback"]
    # results the finished run had stay as they were (the damaged file aside)
    if state == "finished":
        for name in RESULTS:
            p = folder / name
            if name != file and (not p.is_file() or p.read_bytes() != ref.bytes[name]):
                problems.append(f"{name} changed")
    if rc == 2:
        if len(lines) != 1 or not lines[0].startswith("mjx-robust: error: "):
            problems.append(f"exit 2 without exactly one error line: {stderr!r}")
        msg = lines[0].removeprefix("mjx-robust: error: ") if lines else ""
        return "exit 2: " + msg.replace(str(folder), "DIR"), problems
    if rc != 0:
        return f"exit {rc}: {stderr.strip()}", problems + [f"exit code {rc}"]
    # exit 0: the result must be the undamaged run's
    if command == "run --resume":
        done = io.read_json(folder / "summary.json")
        if _strip(done) != ref.summary:
            problems.append("summary differs from the uninterrupted run's")
        if state == "interrupted":
            for name in ("history.npz", "populations.npz"):
                if not _arrays_equal(folder / name, ref.finished / name):
                    problems.append(f"{name} differs from the uninterrupted run's")
            if (folder / "checkpoint.npz").exists() or (folder / "rounds.jsonl").exists():
                problems.append("checkpoint left behind")
        elif stdout != ref.resume_stdout:
            problems.append(f"reported {stdout!r}, not {ref.resume_stdout!r}")
        return "ok (same result)", problems
    if command == "stress-test":
        if _stress_view(folder / "stress_test.json") != ref.stress:
            problems.append("stress test differs from the undamaged run's")
        return "ok (same result)", problems
    if command == "record":
        if "/curves/test_cost_mean" not in entity_paths(folder / "failures.rrd"):
            problems.append("recording incomplete")
        return "ok (recording rewritten)", problems
    return "ok", problems + [f"{command} succeeded where it must not"]


def fault_matrix(finished: Path, interrupted: Path, work: Path) -> list[dict]:
    """Every (state, file, damage, command) case; rows with outcome and problems."""
    rc, resume_stdout, _ = call(commands(shutil.copytree(finished, work / "ref"), "finished")["run --resume"])
    assert rc == 0
    ref = Reference(finished, interrupted, resume_stdout.replace(str(work / "ref"), "DIR"))
    rows = []
    n = 0
    for state, src, files in (("finished", finished, FINISHED_FILES), ("interrupted", interrupted, INTERRUPTED_FILES)):
        for file in files:
            for how in DAMAGES:
                for command in commands(src, state):
                    n += 1
                    folder = shutil.copytree(src, work / f"case{n}")
                    damage(folder / file, how)
                    t0 = time.perf_counter()
                    rc, stdout, stderr = call(commands(folder, state)[command])
                    seconds = time.perf_counter() - t0
                    if command == "run --resume" and state == "finished":
                        stdout = stdout.replace(str(folder), "DIR")
                    outcome, problems = judge(ref, state, folder, file, command, rc, stdout, stderr)
                    rows.append(
                        {
                            "state": state,
                            "file": file,
                            "damage": how,
                            "command": command,
                            "outcome": outcome,
                            "problems": problems,
                            "s": seconds,
                        }
                    )
                    for p in folder.rglob("*"):  # let pytest remove it (mode-000 files)
                        with contextlib.suppress(OSError):
                            p.chmod(0o755 if p.is_dir() else 0o644)
    return rows


def markdown(rows: list[dict]) -> str:
    head = "| run | file | damage | command | outcome |\n|---|---|---|---|---|\n"
    body = "".join(
        f"| {r['state']} | `{r['file']}` | {r['damage']} | `{r['command']}` | {r['outcome'].replace('|', '/')}"
        + (f" **PROBLEM: {'; '.join(r['problems'])}**" if r["problems"] else "")
        + " |\n"
        for r in rows
    )
    return head + body


def write_table(rows: list[dict], folder: Path) -> None:
    import platform
    import sys

    counts: dict[str, int] = {}
    for r in rows:
        kind = "ok" if r["outcome"].startswith("ok") else r["outcome"].split(":")[0]
        counts[kind] = counts.get(kind, 0) + 1
    unreadable = "replaced by a folder (the tests ran as root, who reads mode-000 files)" if AS_ROOT else "chmod 000"
    head = (
        "# Fault injection on run folders\n\n"
        "Generated by `tests/test_runfolder_faults.py` (`python scripts/fault_table.py`). Each case: a copy of a tiny finished "
        "(or, after 2 of 4 rounds, interrupted) toy-gaussian run, one file damaged, one command run in-process through "
        "`mjx_robust.cli.main`. Damages: truncate = first half kept; flip = 3 bytes XOR 0xFF at 1/3, 1/2, 2/3 of the file; "
        f"delete; unreadable = {unreadable}. `ok (same result)`: exit 0 and the result equals the undamaged run's "
        "(an interrupted run resumed equals the uninterrupted one). `exit 2: ...`: the one line on stderr (DIR = the run folder). "
        "In every case the finished run's `run.json`, `summary.json`, `history.npz` and `populations.npz` are byte-identical "
        "afterwards unless they were the damaged file.\n\n"
        f"{len(rows)} cases: "
        + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        + "; no traceback, no exit 0 with a different result.\n"
        f"Python {platform.python_version()} on {sys.platform}.\n\n"
    )
    folder.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(folder / "fault_table.md", (head + markdown(rows)).encode())
    io.write_json(folder / "fault_table.json", {"cases": [{k: v for k, v in r.items() if k != "s"} for r in rows], "counts": counts})


def test_every_damaged_file_gives_the_right_result_or_one_line_and_exit_2(finished_run, interrupted_run, tmp_path):
    rows = fault_matrix(finished_run, interrupted_run, tmp_path)
    assert len(rows) == (len(FINISHED_FILES) * 4 + len(INTERRUPTED_FILES) * 3) * len(DAMAGES)
    bad = [r for r in rows if r["problems"]]
    print("\n" + markdown(rows))
    if os.environ.get("MJX_ROBUST_FAULT_TABLE"):
        write_table(rows, Path(os.environ["MJX_ROBUST_FAULT_TABLE"]))
    assert not bad, json.dumps(bad, indent=1)
    # the damage is noticed where it matters: a damaged result file is never silently reported as fine
    for r in rows:
        if r["file"] in ("summary.json",) and r["damage"] != "delete" and r["command"] != "run":
            assert r["outcome"].startswith("exit 2"), r
        if r["file"] == "populations.npz" and r["command"] in ("stress-test", "record", "run --resume"):
            assert r["outcome"].startswith("exit 2"), r
    # an interrupted run whose checkpoint is gone restarts from round 0 and gives the same result
    gone = [r for r in rows if r["state"] == "interrupted" and r["file"] == "checkpoint.npz" and r["damage"] == "delete"]
    assert [r["outcome"] for r in gone if r["command"] == "run --resume"] == ["ok (same result)"]
