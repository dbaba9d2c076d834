"""Run-folder defects, one test each (each fails on the code before the fix).

Every test works on copies of the shared tiny runs (``finished_run``, ``interrupted_run`` in
conftest.py) and calls the CLI in-process.
"""

from __future__ import annotations

import os
import shutil
import signal
import stat
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_RUN

from mjx_robust import runfolder as io
from mjx_robust import runner
from mjx_robust.cli import main

AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
pytestmark = pytest.mark.usefixtures("xla_cache")  # the tiny run is compiled once for the module


def one_error_line(capsys, needle: str) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("mjx-robust: error: ") and needle in lines[0], lines[0]
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def tiny(*changes: str) -> list[str]:
    """TINY_RUN with ``--seed``/``--set`` changes (``key=value`` items replace the run's ones)."""
    args = list(TINY_RUN)
    for item in changes:
        if item.startswith("seed="):
            args[2] = item.split("=", 1)[1]
        elif item.startswith("method="):
            args += ["--method", item.split("=", 1)[1]]
        else:
            key = item.split("=", 1)[0]
            hits = [i for i, a in enumerate(args) if a.startswith(key + "=")]
            if hits:
                args[hits[0]] = item
            else:
                args += ["--set", item]
    return args


# -- defect 1: --resume on a finished run compared the command line only after returning ----------------
@pytest.mark.parametrize("change", ["seed=3", "method=rmh", "rounds=5", "n_failures=8", "a=0.3"])  # a: a scenario parameter
def test_resume_of_a_finished_run_refuses_other_settings(finished_run, tmp_path, capsys, change):
    out = shutil.copytree(finished_run, tmp_path / "r")
    before = snapshot(out)
    assert main(["run", *tiny(change), "--out", str(out), "--resume"]) == 2
    one_error_line(capsys, "it was started with")
    assert snapshot(out) == before


def test_resume_of_a_finished_run_reports_it_for_the_same_settings_spelled_differently(finished_run, tmp_path, capsys):
    out = shutil.copytree(finished_run, tmp_path / "r")
    before = snapshot(out)
    # the run used the scenario's default method (mala) and rounds=4: naming them is the same run
    assert main(["run", *tiny("method=mala", "rounds=4"), "--out", str(out), "--resume"]) == 0
    assert "toy-gaussian mala seed 2" in capsys.readouterr().out
    assert snapshot(out) == before


def test_an_unfinished_run_started_with_a_flag_resumes_without_it(tmp_path, capsys):
    out = tmp_path / "u"
    from mjx_robust.cli import parse_sets

    def stop(k, total, hist):
        raise KeyboardInterrupt

    sets = parse_sets([a for a in TINY_RUN[4:] if a != "--set"])
    with pytest.raises(KeyboardInterrupt):
        runner.run_scenario("toy-gaussian", out, method="mala", seed=2, overrides=sets, on_round=stop)
    assert main(["run", *TINY_RUN, "--out", str(out), "--resume", "--no-record"]) == 0  # no --method: the same run
    assert io.read_json(out / "summary.json")["resumed_at_round"] == 1


# -- defect 2: a checkpoint of the wrong shape was accepted -------------------------------------------------
@pytest.mark.parametrize(
    "key,value,needle",
    [
        ("designs/0", np.zeros((32, 1), np.float32), "designs/0 is float32[32, 1]"),
        ("designs/0", np.zeros((4, 2), np.float64), "designs/0 is float64[4, 2]"),
        ("failures/0", np.zeros((3, 2), np.float32), "failures/0 is float32[3, 2]"),
        ("best_index", np.asarray(7, np.int32), "best_index"),
        ("step_size_design", np.asarray(np.nan, np.float32), "step_size_design"),
        ("next_round", np.asarray(9), "next_round=9"),
    ],
)
def test_a_checkpoint_that_does_not_fit_the_scenario_is_refused(interrupted_run, tmp_path, capsys, key, value, needle):
    out = shutil.copytree(interrupted_run, tmp_path / "i")
    ck = io.read_npz(out / "checkpoint.npz")
    ck[key] = value
    io.write_npz(out / "checkpoint.npz", ck)
    before = snapshot(out)
    assert main(["run", *TINY_RUN, "--out", str(out), "--resume"]) == 2
    one_error_line(capsys, needle)
    assert snapshot(out) == before and not (out / "summary.json").exists()


def test_stored_populations_of_the_wrong_shape_are_refused_by_every_reader(finished_run, tmp_path, capsys):
    out = shutil.copytree(finished_run, tmp_path / "f")
    pops = io.read_npz(out / "populations.npz")
    pops["design/0"] = np.zeros((1, 2), np.float32)  # one design is (2,)
    io.write_npz(out / "populations.npz", pops)
    assert main(["stress-test", str(out), "--samples", "16"]) == 2
    one_error_line(capsys, "design/0 is float32[1, 2]")
    assert main(["record", str(out)]) == 2
    one_error_line(capsys, "design/0 is float32[1, 2]")


# -- defect 3: damaged .npz and malformed JSON were tracebacks ---------------------------------------------
@pytest.mark.parametrize("name,cmd", [("checkpoint.npz", "resume"), ("populations.npz", "stress-test"), ("populations.npz", "record")])
@pytest.mark.parametrize("how", ["truncate", "garbage"])
def test_a_damaged_npz_is_one_line(finished_run, interrupted_run, tmp_path, capsys, name, cmd, how):
    out = shutil.copytree(interrupted_run if cmd == "resume" else finished_run, tmp_path / "d")
    data = (out / name).read_bytes()
    (out / name).write_bytes(data[: len(data) // 2] if how == "truncate" else b"PK\x03\x04" + bytes(range(256)) * 4)
    argv = ["run", *TINY_RUN, "--out", str(out), "--resume"] if cmd == "resume" else [cmd, str(out)]
    assert main(argv) == 2
    one_error_line(capsys, "not a readable .npz file")


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda s: s.pop("seed"), "lacks seed"),
        (lambda s: s.pop("method"), "lacks method"),
        (lambda s: s.update(seed="zero"), "seed must be an integer"),
        (lambda s: s.update(seed=2**70), "the stress seed must be an integer"),
        (lambda s: s.update(overrides=[1]), "overrides must be a JSON object"),
        (lambda s: s.update(final=None), "final must be a JSON object"),
    ],
)
def test_a_summary_without_what_commands_need_is_one_line(finished_run, tmp_path, capsys, edit, needle):
    out = shutil.copytree(finished_run, tmp_path / "s")
    summary = io.read_json(out / "summary.json")
    edit(summary)
    io.write_json(out / "summary.json", summary)
    assert main(["stress-test", str(out), "--samples", "16"]) == 2
    one_error_line(capsys, needle)


def test_a_checkpoint_without_next_round_is_one_line(interrupted_run, tmp_path, capsys):
    out = shutil.copytree(interrupted_run, tmp_path / "c")
    ck = io.read_npz(out / "checkpoint.npz")
    del ck["next_round"]
    io.write_npz(out / "checkpoint.npz", ck)
    assert main(["run", *TINY_RUN, "--out", str(out), "--resume"]) == 2
    one_error_line(capsys, "lacks 'next_round'")


# -- defect 4: a run that failed at start-up had already written run.json -------------------------------------
@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--seed", "99999999999999999999999"], "--seed must be an integer in"),
        (["--devices", "7"], "devices=7"),
        (["--devices", "zero"], "devices"),
    ],
)
def test_a_request_that_fails_at_start_up_leaves_no_trace(tmp_path, capsys, extra, needle):
    out = tmp_path / "new"
    assert main(["run", *TINY_RUN, "--out", str(out), *extra]) == 2
    one_error_line(capsys, needle)
    assert not out.exists()
    if extra[0] == "--seed":  # the corrected command then runs without --resume
        assert main(["run", *TINY_RUN, "--out", str(out), "--no-record"]) == 0


# -- defect 5: file-system errors were tracebacks, a read-only run folder failed after the computation ---------
def test_out_under_a_regular_file_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["run", *TINY_RUN, "--out", str(tmp_path / "file" / "run")]) == 2
    one_error_line(capsys, "cannot create folder")
    assert main(["run", *TINY_RUN, "--out", str(tmp_path / "file")]) == 2
    one_error_line(capsys, "exists and is not a folder")


def _deny_writes_in(monkeypatch, folder: Path):
    """Make ``folder`` read-only for this process: chmod where that binds, else (root) refuse
    new files in it at the system-call wrappers the library uses."""
    if not AS_ROOT:
        folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
        return
    import tempfile

    real_mkstemp, real_mkdir = tempfile.mkstemp, Path.mkdir

    def mkstemp(*args, dir=None, **kw):
        if dir is not None and Path(dir).resolve() == folder.resolve():
            raise PermissionError(13, "Permission denied", str(dir))
        return real_mkstemp(*args, dir=dir, **kw)

    def mkdir(self, *args, **kw):
        if self.resolve().parent == folder.resolve() and not self.exists():
            raise PermissionError(13, "Permission denied", str(self))
        return real_mkdir(self, *args, **kw)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(Path, "mkdir", mkdir)


def test_out_in_a_read_only_folder_is_one_line(tmp_path, capsys, monkeypatch):
    parent = tmp_path / "ro"
    parent.mkdir()
    _deny_writes_in(monkeypatch, parent)
    assert main(["run", *TINY_RUN, "--out", str(parent / "run")]) == 2
    one_error_line(capsys, "Permission denied")


def test_stress_test_of_a_read_only_run_folder_fails_before_computing(finished_run, tmp_path, capsys, monkeypatch):
    out = shutil.copytree(finished_run, tmp_path / "ro")
    before = snapshot(out)
    calls = []
    monkeypatch.setattr(runner, "stress_test", lambda *a, **k: calls.append(1) or {})
    _deny_writes_in(monkeypatch, out)
    assert main(["stress-test", str(out), "--samples", "16"]) == 2
    one_error_line(capsys, f"cannot write in {out}")
    assert calls == [] and snapshot(out) == before
    out.chmod(0o755)


# -- defect 6: Ctrl-C during a checkpoint write; the --resume hint for commands that have none -----------------
def test_ctrl_c_during_a_checkpoint_write_finishes_the_write_then_exits_130(tmp_path, capsys, monkeypatch):
    out = tmp_path / "k"
    real_savez, writes, held = np.savez, [], []
    real_signal = signal.signal
    # the precondition of holding Ctrl-C: SIGINT has Python's own handler, at the C level too (a
    # native library loaded by an earlier test in this process may have put its own there, and then
    # no Python handler would ever see the signal); signal.signal re-installs it with sigaction
    real_signal(signal.SIGINT, signal.default_int_handler)

    def spy_signal(signum, handler):  # sees the handler the write installs to hold Ctrl-C
        if signum == signal.SIGINT and callable(handler) and handler is not signal.default_int_handler:

            def holding(sig, frame, _inner=handler):
                held.append(sig)
                return _inner(sig, frame)

            return real_signal(signum, holding)
        return real_signal(signum, handler)

    def savez(file, **arrays):
        writes.append(int(arrays.get("next_round", -1)))
        if writes[-1] == 2:  # Ctrl-C arrives in the middle of round 2's checkpoint
            # sent to this (the main) thread, then waited for: the write goes on only once the
            # handler has seen the signal, however loaded the machine (no race with the run)
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
            deadline = time.monotonic() + 60
            while not held and time.monotonic() < deadline:
                time.sleep(0.01)
            assert held, "the SIGINT was not delivered within 60 s"
        return real_savez(file, **arrays)

    monkeypatch.setattr(signal, "signal", spy_signal)
    monkeypatch.setattr(np, "savez", savez)
    assert main(["run", *tiny("rounds=6"), "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "interrupted" in err and "--resume" in err and "Traceback" not in err
    assert held == [signal.SIGINT]  # held by the write, not raised in its middle
    assert int(io.read_npz(out / "checkpoint.npz")["next_round"]) == 2  # the write under way was completed
    assert not list(out.glob("*.tmp"))
    monkeypatch.setattr(np, "savez", real_savez)
    assert main(["run", *tiny("rounds=6"), "--out", str(out), "--resume", "--no-record"]) == 0
    assert io.read_json(out / "summary.json")["resumed_at_round"] == 2


@pytest.mark.parametrize("cmd", ["stress-test", "record"])
def test_ctrl_c_in_commands_without_resume_gives_no_resume_hint(finished_run, tmp_path, capsys, monkeypatch, cmd):
    out = shutil.copytree(finished_run, tmp_path / "h")

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "stress_test" if cmd == "stress-test" else "_write_recording", interrupt)
    assert main([cmd, str(out)]) == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("mjx-robust: interrupted") and "--resume" not in err and "\n" not in err


# -- defect 7: quadratic checkpoints, --batch 0, runs into someone else's folder ------------------------------
def test_the_checkpoint_does_not_grow_with_the_rounds(tmp_path):
    from mjx_robust.cli import parse_sets

    out, sizes = tmp_path / "g", []

    def on_round(k, total, hist):
        sizes.append(((out / "checkpoint.npz").stat().st_size, len((out / "rounds.jsonl").read_text().splitlines())))

    sets = parse_sets([a for a in tiny("rounds=40")[4:] if a != "--set"])
    runner.run_scenario("toy-gaussian", out, seed=2, overrides=sets, record=False, on_round=on_round)
    assert len(sizes) == 40
    assert {s for s, _ in sizes} == {sizes[0][0]}, "the checkpoint grew with the rounds"  # the state only
    assert [n for _, n in sizes] == list(range(1, 41))  # one appended line per round
    assert not (out / "checkpoint.npz").exists() and not (out / "rounds.jsonl").exists()
    assert io.read_npz(out / "history.npz")["round"].tolist() == list(range(1, 41))


@pytest.mark.parametrize("batch", ["0", "-3"])
def test_stress_batch_must_be_positive(finished_run, tmp_path, capsys, batch):
    out = shutil.copytree(finished_run, tmp_path / "b")
    before = snapshot(out)
    assert main(["stress-test", str(out), "--batch", batch]) == 2
    one_error_line(capsys, "--batch must be >= 1")
    assert snapshot(out) == before


def test_run_refuses_a_folder_with_other_files(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    for resume in ([], ["--resume"]):
        assert main(["run", *TINY_RUN, "--out", str(out), *resume]) == 2
        one_error_line(capsys, "is not empty and not a run folder (it holds notes.txt)")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


# -- defect 8: write hygiene ------------------------------------------------------------------------------------
def test_writes_fsync_the_folder_after_the_rename(tmp_path, monkeypatch):
    synced, real = [], os.fsync

    def fsync(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    io.write_json(tmp_path / "a.json", {"x": 1})
    assert synced == [False, True]  # the file, then its folder


def test_temporaries_left_by_a_kill_are_removed_on_the_next_start(interrupted_run, finished_run, tmp_path):
    out = shutil.copytree(interrupted_run, tmp_path / "t")
    for stray in ("checkpoint.npz.k1ll3d.tmp", "rounds.jsonl.x.tmp"):
        (out / stray).write_bytes(b"half a file")
    assert main(["run", *TINY_RUN, "--out", str(out), "--resume", "--no-record"]) == 0
    assert not list(out.glob("*.tmp"))
    done = shutil.copytree(finished_run, tmp_path / "f")
    (done / "stress_test.json.abc.tmp").write_bytes(b"")
    assert main(["stress-test", str(done), "--samples", "16"]) == 0
    assert not list(done.glob("*.tmp"))


def test_files_respect_the_umask(tmp_path):
    old = os.umask(0o077)
    try:
        out = tmp_path / "m"
        assert main(["run", *TINY_RUN, "--out", str(out)]) == 0
        os.umask(0o002)
        io.write_json(out / "stress_test.json", {"x": 1})
        io.RunFolder(out).append_round(0, {"round": 1.0})
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert set(modes) >= {"run.json", "summary.json", "history.npz", "populations.npz", "failures.rrd"}
    assert {m for n, m in modes.items() if n not in ("stress_test.json", "rounds.jsonl")} == {0o600}, modes
    assert modes["stress_test.json"] == modes["rounds.jsonl"] == 0o664
