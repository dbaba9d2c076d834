"""Run folders under hostile and faulty conditions, one test per row: the defect rows D1-D27 and the
hostile inputs H1-H13 (outputs onto a run's
own files, SIGHUP to a matrix, lengthened resumes, a full disk while plotting, deep folder trees, deep
and huge JSON and round logs, huge estimator and sanity sizes, a missing JAX backend, ASCII-only
output, a stale modes recording, a resume on another device count); each command as a user would
type it, on tiny toy-gaussian runs.

Each ends as the README promises: one line and exit 2 (or the right result), nothing lost, nothing
silently wrong, no hang. Signals and races are made deterministic with hooks (events, files), not
timing. With ``MJX_ROBUST_FAULT_TABLE=DIR`` set, the rows each test saw are written to
``DIR/hostile_table.md`` and ``DIR/hostile_table.json`` (``scripts/fault_table.py``).
"""

from __future__ import annotations

import contextlib
import io as _io
import json
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_RUN

from mjx_robust import runfolder as io
from mjx_robust import runner
from mjx_robust.cli import main, parse_sets
from mjx_robust.recording import entity_paths

AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
pytestmark = pytest.mark.usefixtures("xla_cache")

ROWS: list[dict] = []  # (row, case, outcome) for the table


@pytest.fixture(scope="module", autouse=True)
def _table():
    yield
    folder = os.environ.get("MJX_ROBUST_FAULT_TABLE")
    if folder and ROWS:
        write_table(Path(folder))


def call(argv: list[str]) -> tuple[int | str, str, str]:
    """(exit code, stdout, stderr) of the CLI in-process; a traceback is 'TRACEBACK'."""
    import traceback

    out, err = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc: int | str = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - a traceback is an outcome under test
            rc = "TRACEBACK"
            err.write(traceback.format_exc())
    return rc, out.getvalue(), err.getvalue()


def refused(row: str, case: str, argv: list[str], needle: str, where: Path | None = None) -> str:
    """Run ``argv``: exit 2 with one error line containing ``needle``; the row goes to the table."""
    rc, out, err = call(argv)
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith("mjx-robust: error: ") and needle in lines[0], lines[0]
    shown = lines[0].removeprefix("mjx-robust: error: ")
    if where is not None:
        shown = shown.replace(str(where), "DIR")
    ROWS.append({"row": row, "case": case, "outcome": "exit 2: " + shown})
    return lines[0]


def works(row: str, case: str, argv: list[str], outcome: str = "ok") -> str:
    rc, out, err = call(argv)
    assert rc == 0 and "Traceback" not in err, (rc, err)
    ROWS.append({"row": row, "case": case, "outcome": outcome})
    return out


def tiny(*changes: str) -> list[str]:
    """TINY_RUN with ``seed=``/``key=value`` changes."""
    args = list(TINY_RUN)
    for item in changes:
        if item.startswith("seed="):
            args[2] = item.split("=", 1)[1]
            continue
        key = item.split("=", 1)[0]
        hits = [i for i, a in enumerate(args) if a.startswith(key + "=")]
        if hits:
            args[hits[0]] = item
        else:
            args += ["--set", item]
    return args


def sets(*changes: str) -> dict[str, str]:
    argv = tiny(*changes)
    return parse_sets([a for a in argv[argv.index("--quiet") + 1 :] if a != "--set"])


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and not p.is_symlink()}


def interrupt_after(out: Path, rounds_done: int, *changes: str, seed: int = 2) -> None:
    """A tiny run into ``out`` stopped (Ctrl-C) after ``rounds_done`` rounds."""

    def stop(k, total, hist):
        if k == rounds_done - 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runner.run_scenario("toy-gaussian", out, seed=seed, overrides=sets(*changes), on_round=stop, record=False)


@contextlib.contextmanager
def file_size_limit(kib: int):
    """``ulimit -f KIB`` for this process (Python ignores SIGXFSZ: a write past it fails with EFBIG)."""
    import jax

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    cache = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # the XLA cache's own files would be cut too
    resource.setrlimit(resource.RLIMIT_FSIZE, (kib * 1024, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        jax.config.update("jax_enable_compilation_cache", cache)


@contextlib.contextmanager
def no_hang(seconds: int = 120):
    """Fail (instead of hanging the suite) if the block takes longer than ``seconds``."""

    def boom(signum, frame):
        raise TimeoutError(f"hung for more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def readable_recording(path: Path) -> bool:
    """rerun's reader can read the recording (through an ASCII-named copy: it takes UTF-8 paths only)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "copy.rrd"
        shutil.copyfile(path, copy)
        return "/curves/test_cost_mean" in entity_paths(copy)


# -- security ----------------------------------------------------------------------------------------
def test_d1_a_run_folder_names_no_code_to_run(finished_run, tmp_path, monkeypatch):
    out = shutil.copytree(finished_run, tmp_path / "d1")
    marker = tmp_path / "ran"
    payload = f"open({str(marker)!r}, 'a').write('x')\n"
    (out / "payload.py").write_text(payload)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "payload.py").write_text(payload)
    summary = io.read_json(out / "summary.json")
    summary["imports"] = [str(out / "payload.py"), "payload.py", "payload"]
    io.write_json(out / "summary.json", summary)
    works("D1", "summary.json imports a payload; stress-test", ["stress-test", str(out), "--samples", "16"], "ok, nothing imported")
    works("D1", "... record", ["record", str(out)], "ok, nothing imported")
    works(
        "D1", "... estimate --method mc --budget 100", ["estimate", str(out), "--method", "mc", "--budget", "100"], "ok, nothing imported"
    )
    refused("D1", "... validate", ["validate", str(out)], "no validation on another back end", out)
    assert not marker.exists(), "the folder's payload ran"
    # a folder of a scenario nobody registered: one line saying how to bring the plugin in
    summary["scenario"] = "my-unregistered-scenario"
    io.write_json(out / "summary.json", summary)
    for cmd in (["stress-test", str(out)], ["record", str(out)], ["estimate", str(out)], ["validate", str(out)]):
        refused("D1", f"unregistered scenario; {cmd[0]}", cmd, "pass --import MODULE", out)
    assert not marker.exists()


def test_d2_report_and_sanity_never_replace_a_device_or_a_link(finished_run, tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    targets = []
    if AS_ROOT:
        os.mknod(w / "null", stat.S_IFCHR | 0o666, os.makedev(1, 3))
        os.mknod(w / "null3", stat.S_IFCHR | 0o666, os.makedev(1, 3))
        targets += [w / "null"]
    os.mkfifo(w / "fifo")
    (w / "stdout").symlink_to("/proc/self/fd/1")
    targets += [w / "fifo", w / "stdout"]
    before = {p.name: os.lstat(p) for p in w.iterdir()}
    for target in targets:
        refused("D2", f"report --out {target.name}", ["report", str(finished_run), "--out", str(target)], "refusing to replace it", w)
    sanity_target = w / ("null3" if AS_ROOT else "fifo")
    refused(
        "D2",
        f"sanity --json {sanity_target.name}",
        ["sanity", "toy-gaussian", "--samples", "10", "--json", str(sanity_target)],
        "refusing to replace it",
        w,
    )
    after = {p.name: os.lstat(p) for p in w.iterdir()}
    assert {n: (s.st_ino, stat.S_IFMT(s.st_mode)) for n, s in after.items()} == {
        n: (s.st_ino, stat.S_IFMT(s.st_mode)) for n, s in before.items()
    }
    assert not [p for p in w.iterdir() if p.name.endswith(".tmp")]


def _bomb(path: Path, n: int) -> None:
    """history.npz with a deflated ``n``-float ``test_cost_mean`` of zeros (a compression bomb)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("test_cost_mean.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
            chunk, left = bytes(1 << 24), n * 8
            while left > 0:
                fh.write(chunk[: min(left, len(chunk))])
                left -= len(chunk)


def test_d23_a_compression_bomb_is_refused_before_it_is_inflated(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d23")
    _bomb(out / "history.npz", 125_000_000)  # 1 GB inflated, a few MB on disk
    assert (out / "history.npz").stat().st_size < 10_000_000
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    refused("D23", "1 GB deflated history.npz; report", ["report", str(out), "--out", str(tmp_path / "r.md")], "would inflate", out)
    refused("D23", "... plot", ["plot", str(out), "--out", str(tmp_path / "p.png")], "MJX_ROBUST_MAX_NPZ_BYTES", out)
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0
    assert grown_kib < 200_000, f"max RSS grew by {grown_kib} KiB"


# -- recordings cut short --------------------------------------------------------------------------
def test_d3_a_recording_cut_by_a_file_size_limit_keeps_the_old_one(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d3")
    good = (out / "failures.rrd").read_bytes()
    assert len(good) > 24 * 1024
    for kib in (24, 20):
        with file_size_limit(kib):
            rc, _, err = call(["record", str(out)])
        lines = [line for line in err.splitlines() if line.strip()]
        assert rc == 2 and len(lines) == 1 and "File too large" in lines[0], err
        ROWS.append({"row": "D3", "case": f"(ulimit -f {kib}; record DIR)", "outcome": "exit 2: " + lines[0][19:].replace(str(out), "DIR")})
        assert (out / "failures.rrd").read_bytes() == good  # the good recording is kept
        assert not list(out.glob("*.tmp"))


def test_d4_the_same_cut_during_run_and_estimate_leaves_no_torn_file(finished_run, tmp_path):
    out = tmp_path / "d4"
    with file_size_limit(24):
        rc, _, err = call(["run", *tiny("seed=0"), "--out", str(out)])
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "failures.rrd" in lines[0] and "--resume" in lines[0], err
    ROWS.append({"row": "D4", "case": "(ulimit -f 24; run ... T)", "outcome": "exit 2: " + lines[0][19:].replace(str(out), "DIR")})
    assert not (out / "failures.rrd").exists() and not (out / "summary.json").exists() and not list(out.glob("*.tmp"))
    works("D4", "then run ... --resume without the limit", ["run", *tiny("seed=0"), "--out", str(out), "--resume"], "ok, finished")
    assert readable_recording(out / "failures.rrd") and (out / "summary.json").exists()

    est = shutil.copytree(finished_run, tmp_path / "d4e")
    with file_size_limit(24):
        rc, _, err = call(["estimate", str(est), "--method", "smc", "--budget", "3000"])
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "modes.rrd" in lines[0], err
    ROWS.append(
        {
            "row": "D4",
            "case": "(ulimit -f 24; estimate --method smc --budget 3000)",
            "outcome": "exit 2: " + lines[0][19:].replace(str(est), "DIR"),
        }
    )
    assert not (est / "modes.rrd").exists() and not (est / "estimate.json").exists() and not list(est.glob("*.tmp"))


def test_d5_a_full_disk_during_the_recording_is_one_line_not_a_crash_or_a_hang(finished_run, tmp_path):
    out = tmp_path / "d5"
    with no_hang(), file_size_limit(16):
        rc, _, err = call(["run", *tiny("seed=0"), "--out", str(out)])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    ROWS.append({"row": "D5", "case": "(ulimit -f 16; run ... T)", "outcome": "exit 2: " + err.strip()[19:].replace(str(out), "DIR")})
    done = shutil.copytree(finished_run, tmp_path / "d5r")
    good = (done / "failures.rrd").read_bytes()
    for kib in (8, 12, 16):
        with no_hang(), file_size_limit(kib):
            rc, _, err = call(["record", str(done)])
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        ROWS.append(
            {"row": "D5", "case": f"(ulimit -f {kib}; record DIR)", "outcome": "exit 2: " + err.strip()[19:].replace(str(done), "DIR")}
        )
    assert (done / "failures.rrd").read_bytes() == good and not list(done.glob("*.tmp"))
    works("D5", "then run --resume (space again)", ["run", *tiny("seed=0"), "--out", str(out), "--resume"], "ok, finished")
    assert readable_recording(out / "failures.rrd")


# -- one writer at a time ----------------------------------------------------------------------------
class Paused:
    """A run in a thread, paused at a hook until :meth:`go` (deterministic: no timing)."""

    def __init__(self, target):
        self.reached, self.released, self.error = threading.Event(), threading.Event(), None
        self.thread = threading.Thread(target=self._run, args=(target,), daemon=True)

    def hook(self, *a, **k):
        if threading.current_thread() is self.thread and not self.reached.is_set():
            self.reached.set()
            assert self.released.wait(120)

    def _run(self, target):
        try:
            target()
        except BaseException as exc:  # noqa: BLE001 - reported by join()
            self.error = exc

    def start(self):
        self.thread.start()
        assert self.reached.wait(120), self.error
        return self

    def go(self):
        self.released.set()
        self.thread.join(120)
        assert not self.thread.is_alive() and self.error is None, self.error


def test_d6_two_runs_into_one_new_folder_one_refuses_naming_the_holder(tmp_path, monkeypatch):
    out = tmp_path / "d6"
    first = Paused(lambda: runner.run_scenario("toy-gaussian", out, seed=0, overrides=sets(), record=False))
    real_prepare = io.RunFolder.prepare

    def prepare(self):  # the first run stops here: it holds the lock, has checked the folder, wrote nothing yet
        first.hook()
        return real_prepare(self)

    monkeypatch.setattr(io.RunFolder, "prepare", prepare)
    first.start()
    assert [p.name for p in out.iterdir()] == [io.LOCK_FILE]  # the second run's checks find a new folder
    refused(
        "D6", "run --seed 0 and run --seed 7 into one new folder", ["run", *tiny("seed=7"), "--out", str(out)], f"pid {os.getpid()}", out
    )
    first.go()
    request, summary = io.read_json(out / "run.json"), io.read_json(out / "summary.json")
    assert request["seed"] == summary["seed"] == 0 and not (out / io.LOCK_FILE).exists()


def test_d7_the_same_resume_twice_one_refuses_and_a_killed_holder_releases_the_lock(interrupted_run, tmp_path, monkeypatch):
    out = shutil.copytree(interrupted_run, tmp_path / "d7")
    first = Paused(
        lambda: runner.run_scenario("toy-gaussian", out, seed=2, overrides=sets(), resume=True, record=False, on_round=first.hook)
    )
    first.start()  # the first resume is in its round 2 (holding the lock)
    before = snapshot(out)
    refused(
        "D7",
        "the same run --resume started twice",
        ["run", *TINY_RUN, "--out", str(out), "--resume", "--no-record"],
        "being written by another process",
        out,
    )
    assert snapshot(out) == before
    first.go()
    assert io.read_npz(out / "history.npz")["round"].tolist() == [1, 2, 3, 4]  # one writer's rounds, in order

    # an OS lock: a holder killed with SIGKILL releases it
    again = shutil.copytree(interrupted_run, tmp_path / "d7k")
    code = (
        "import sys, time; from mjx_robust.runfolder import RunFolder; held = RunFolder(sys.argv[1]).lock('holder'); "
        "held.__enter__(); print('held', flush=True); time.sleep(600)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(again)], stdout=subprocess.PIPE, env=ENV)
    try:
        assert holder.stdout.readline().strip() == b"held"
        refused(
            "D7",
            "a writer while another process holds the lock",
            ["run", *TINY_RUN, "--out", str(again), "--resume"],
            f"pid {holder.pid}",
            again,
        )
    finally:
        holder.kill()
        holder.wait()
    works(
        "D7",
        "the holder killed (SIGKILL), then run --resume",
        ["run", *TINY_RUN, "--out", str(again), "--resume", "--no-record"],
        "ok, resumed",
    )
    assert io.read_json(again / "summary.json")["resumed_at_round"] == 2


def test_d8_matrix_refuses_a_repeated_seed_or_method(tmp_path):
    base = ["matrix", "toy-gaussian", "--runs", str(tmp_path / "W"), "--jobs", "2", "--stress-samples", "0", *TINY_RUN[4:]]
    for methods, seeds in (("mala", "0,00"), ("mala", "0,0"), ("mala,mala", "0")):
        refused("D8", f"matrix --methods {methods} --seeds {seeds}", [*base, "--methods", methods, "--seeds", seeds], "more than once")
    assert not (tmp_path / "W").exists()


def signal_matrix(tmp_path: Path, sig: int) -> tuple[int, list[Path], str]:
    """``matrix --jobs 2`` of two long runs, sent ``sig`` once both have checkpointed a round; returns
    the matrix's exit code, the run folders and its stderr, after checking that no run outlived it."""
    runs = tmp_path / "W"
    cmd = [sys.executable, "-m", "mjx_robust.cli", "matrix", "toy-gaussian", "--methods", "mala", "--seeds", "0,1", "--runs", str(runs)]
    cmd += ["--jobs", "2", "--stress-samples", "0", *tiny("rounds=100000")[4:]]
    matrix = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, text=True)
    folders = [runs / "toy-gaussian" / f"mala-s{s}" for s in (0, 1)]
    try:
        deadline = time.monotonic() + 240  # both runs have checkpointed a round: they are running
        while not all((f / "checkpoint.npz").exists() for f in folders):
            assert time.monotonic() < deadline and matrix.poll() is None, "the runs did not start"
            time.sleep(0.2)
        matrix.send_signal(sig)
        _, err = matrix.communicate(timeout=120)
    finally:
        if matrix.poll() is None:
            matrix.kill()
    pids = [int(line.split("(pid ")[1].split(")")[0]) for line in err.splitlines() if "(pid " in line]
    assert len(pids) == 2, err
    for pid in pids:  # no orphan: each run has ended (a zombie is reaped by init, so ask /proc)
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower(), pid
    assert all(not (f / io.LOCK_FILE).exists() or _unlocked(f) for f in folders)
    stamps = {p: p.stat().st_mtime_ns for f in folders for p in f.iterdir()}
    time.sleep(1.0)  # nothing writes into the folders after the matrix has ended
    assert {p: p.stat().st_mtime_ns for f in folders for p in f.iterdir()} == stamps
    for f in folders:  # each run was stopped with Ctrl-C (it checkpointed and said so), not killed
        log = (f.parent / f"{f.name}.log").read_text()
        assert "interrupted; finished rounds are checkpointed" in log, log[-2000:]
        assert (f / "checkpoint.npz").exists() and not (f / "summary.json").exists()
    return matrix.returncode, folders, err


def test_d9_sigterm_to_a_matrix_stops_its_runs(tmp_path):
    rc, _, err = signal_matrix(tmp_path, signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM, err
    ROWS.append({"row": "D9", "case": "SIGTERM to matrix --jobs 2", "outcome": f"exit {rc}; both runs stopped, resumable"})


def test_h2_sighup_to_a_matrix_stops_its_runs_before_it_exits(tmp_path):
    rc, _, err = signal_matrix(tmp_path, signal.SIGHUP)  # a closed terminal or ssh session
    assert rc == 128 + signal.SIGHUP, err
    ROWS.append(
        {
            "row": "H2",
            "case": "SIGHUP to matrix --jobs 2 (a closed terminal)",
            "outcome": f"exit {rc}; both runs stopped with Ctrl-C (checkpointed, resumable), none left running",
        }
    )


def test_d6_d9_every_writer_takes_the_lock(finished_run, interrupted_run, tmp_path):
    """run, --resume, stress-test, record, estimate and validate each refuse while another holds the lock (as a
    re-run matrix's runs do while the first matrix's still go), and change nothing."""
    done, part = shutil.copytree(finished_run, tmp_path / "done"), shutil.copytree(interrupted_run, tmp_path / "part")
    commands = {
        "run --resume": (part, ["run", *TINY_RUN, "--out", str(part), "--resume"]),
        "stress-test": (done, ["stress-test", str(done), "--samples", "16"]),
        "record": (done, ["record", str(done)]),
        "estimate": (done, ["estimate", str(done), "--method", "mc", "--budget", "100"]),
        "validate": (done, ["validate", str(done)]),
    }
    for name, (folder, argv) in commands.items():
        before = snapshot(folder)
        with io.RunFolder(folder).lock("another writer"):
            refused("D6-D9", f"{name} while another process writes the folder", argv, "(pid ", folder)
        assert snapshot(folder) == before


def _unlocked(folder: Path) -> bool:
    with contextlib.suppress(io.RunDirError), io.RunFolder(folder).lock("check"):
        return True
    return False


# -- checkpoints carry the run's identity ---------------------------------------------------------
def test_d10_resume_refuses_a_checkpoint_of_another_seed(interrupted_run, tmp_path):
    out = shutil.copytree(interrupted_run, tmp_path / "d10")
    request = io.read_json(out / "run.json")
    request["seed"] = 5
    io.write_json(out / "run.json", request)
    before = snapshot(out)
    refused(
        "D10",
        "run.json's seed edited to 5, --seed 5 --resume",
        ["run", *tiny("seed=5"), "--out", str(out), "--resume"],
        "seed=2, not 5",
        out,
    )
    assert snapshot(out) == before
    other = tmp_path / "seed3"
    interrupt_after(other, 2, seed=3)
    copied = shutil.copytree(interrupted_run, tmp_path / "d10c")
    for name in ("checkpoint.npz", "rounds.jsonl"):
        shutil.copy(other / name, copied / name)
    refused(
        "D10",
        "another seed's checkpoint copied in, --resume",
        ["run", *TINY_RUN, "--out", str(copied), "--resume"],
        "seed=3, not 2",
        copied,
    )


def test_d11_resume_after_editing_rounds_with_tempering_is_refused(tmp_path):
    out = tmp_path / "d11"
    interrupt_after(out, 4, "rounds=10", "tempering=3")
    request = io.read_json(out / "run.json")
    request["config"]["rounds"], request["overrides"]["rounds"] = 20, "20"
    io.write_json(out / "run.json", request)
    refused(
        "D11",
        "rounds 10 -> 20 in run.json, tempering=3, --resume",
        ["run", *tiny("rounds=20", "tempering=3"), "--out", str(out), "--resume"],
        "rounds=10, not 20",
        out,
    )
    # without tempering the rounds before the last do not depend on K: lengthening stays allowed (O3)
    plain = tmp_path / "o3"
    interrupt_after(plain, 2)
    request = io.read_json(plain / "run.json")
    request["config"]["rounds"], request["overrides"]["rounds"] = 6, "6"
    io.write_json(plain / "run.json", request)
    works(
        "D11", "the same with tempering 0 (O3)", ["run", *tiny("rounds=6"), "--out", str(plain), "--resume", "--no-record"], "ok, resumed"
    )
    fresh = tmp_path / "fresh"
    assert main(["run", *tiny("rounds=6"), "--out", str(fresh), "--no-record"]) == 0
    a, b = io.read_npz(plain / "populations.npz"), io.read_npz(fresh / "populations.npz")
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)


# -- values -----------------------------------------------------------------------------------------
def test_d12_step_sizes_outside_float32_are_refused_and_adaptation_to_zero_stops_cleanly(tmp_path):
    for value in ("step_size_design=1e-46", "step_size_failure=1e39"):
        out = tmp_path / value.split("=")[0]
        refused("D12", f"--set {value}", ["run", *tiny(value), "--out", str(out)], "outside float32's range")
        assert not out.exists()
    # adaptation is clamped to [MIN_STEP, MAX_STEP]: a violent adapt_rate cannot drive tau to 0 or inf
    from mjx_robust.engine import MAX_STEP, MIN_STEP

    out = tmp_path / "adapt"
    argv = ["run", *tiny("rounds=8", "adapt_step_size=true", "adapt_rate=200"), "--out", str(out), "--no-record"]
    works("D12", "--set adapt_step_size=true --set adapt_rate=200", argv, "ok: tau clamped")
    hist = io.read_npz(out / "history.npz")
    for k in ("step_size_design", "step_size_failure"):
        assert np.all((hist[k] >= np.float32(MIN_STEP) * 0.999) & (hist[k] <= np.float32(MAX_STEP) * 1.001)), hist[k]
    start = io.read_json(out / "run.json")["config"]["step_size_failure"]
    assert np.any(hist["step_size_failure"] != np.float32(start))  # it did adapt
    works("D12", "... then --resume (finished)", [*argv, "--resume"], "ok")  # its own folder is accepted


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_d13_non_finite_parameters_are_refused(tmp_path, value):
    out = tmp_path / "d13"
    refused("D13", f"--set design_mean={value}", ["run", *tiny(f"design_mean={value}"), "--out", str(out)], "must be a finite number")
    assert not out.exists()


def test_d13_the_checkpoint_identity_tells_nan_inf_and_minus_inf_apart():
    from mjx_robust.config import RunConfig

    class Stand:  # what run_identity reads of a scenario
        name, config = "toy-gaussian", RunConfig()

        def __init__(self, value):
            self.value = value

        def params_dict(self):
            return {"design_mean": self.value}

    values = (float("nan"), float("inf"), float("-inf"))
    assert len({runner.run_identity(Stand(v), 0) for v in values}) == 3
    assert len({json.dumps(io.jsonable({"a": v})) for v in values}) == 1  # run.json's null for all three: why the identity is needed


def test_d14_huge_sizes_are_refused_before_allocating_and_a_failed_start_does_not_poison(interrupted_run, tmp_path):
    cases = ["rounds=1000000000", "rounds=1000000000000", "test_samples=1000000000", "n_designs=1000000000", "n_failures=1000000000"]
    for change in cases:
        out = tmp_path / change.replace("=", "_")
        with no_hang(60):
            refused("D14", f"--set {change}", ["run", *tiny(change), "--out", str(out)], "MJX_ROBUST_NO_SIZE_LIMITS=1")
        assert not out.exists()
    # a folder holding only run.json (a start that failed before its first round) is not poisoned
    out = shutil.copytree(interrupted_run, tmp_path / "started")
    (out / "checkpoint.npz").unlink()
    (out / "rounds.jsonl").unlink()
    request = io.read_json(out / "run.json")
    request["config"]["test_samples"], request["overrides"]["test_samples"] = 1000000000, "1000000000"
    io.write_json(out / "run.json", request)
    works("D14", "after a failed start (run.json only): the corrected command", ["run", *TINY_RUN, "--out", str(out), "--no-record"], "ok")
    assert io.read_json(out / "run.json")["config"]["test_samples"] == 8


def test_d15_stress_test_with_huge_samples_or_batch_is_refused_up_front(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d15")
    before = snapshot(out)
    for extra, needle in (
        (["--samples", "1000000000000"], "more than this version can count"),
        (["--samples", "5000000000", "--batch", "5000000000"], "more than this version can count"),
        (["--samples", "1000000000", "--batch", "1000000000"], "MJX_ROBUST_NO_SIZE_LIMITS=1"),
    ):
        with no_hang(60):
            refused("D15", "stress-test " + " ".join(extra), ["stress-test", str(out), *extra], needle, out)
    assert snapshot(out) == before


def test_d16_estimate_with_a_huge_budget_is_one_line(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d16")
    before = snapshot(out)
    for method, budget in (
        ("mc", "5000000000"),
        ("is", "1000000000000"),
        ("smc", "1000000000000"),
        ("subset", "1000000000000"),
        ("smc", "10000000000"),
    ):
        refused(
            "D16",
            f"estimate --method {method} --budget {budget}",
            ["estimate", str(out), "--method", method, "--budget", budget],
            "budget=",
            out,
        )
    assert snapshot(out) == before


def test_d17_estimate_options_of_the_wrong_kind_are_one_line(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d17")
    cases = [("is", "defensive=abc"), ("is", "scale=abc"), ("is", "seed=abc"), ("is", "seed=1.5"), ("is", "seed=-1")]
    cases += [("smc", "ess_fraction=abc"), ("smc", "step_size=abc"), ("smc", "max_levels=abc")]
    cases += [("subset", "p0=abc"), ("subset", "step_size=abc"), ("subset", "max_levels=abc")]
    for method, option in cases:
        name = option.split("=")[0]
        argv = ["estimate", str(out), "--method", method, "--budget", "2000", "--set", option]
        refused("D17", f"estimate --method {method} --set {option}", argv, f"{method}: {name} must be", out)
    assert not (out / "estimate.json").exists()


def test_d18_a_run_with_a_negative_seed_can_be_estimated(tmp_path):
    out = tmp_path / "d18"
    works("D18", "run --seed -1", ["run", *tiny("seed=-1"), "--out", str(out), "--no-record"], "ok")
    works("D18", "estimate --method mc --budget 1000", ["estimate", str(out), "--method", "mc", "--budget", "1000", "--no-record"], "ok")
    assert io.read_json(out / "estimate.json")["run_seed"] == -1
    works("D18", "estimate --seed -5", ["estimate", str(out), "--method", "mc", "--budget", "1000", "--seed", "-5", "--no-record"], "ok")
    assert io.read_json(out / "estimate.json")["estimate_seed"] == -5


def test_d19_importance_sampling_without_a_failure_gives_an_interval_that_admits_failures(tmp_path):
    # a design that (almost) never fails: failure_level 30 on the toy, so the budgets draw no failure
    out = tmp_path / "d19"
    works("D19", "run with --set failure_level=30", ["run", *tiny("failure_level=30"), "--out", str(out), "--no-record"])
    for budget in ("10", "30"):
        works("D19", f"estimate --method is --budget {budget}", ["estimate", str(out), "--method", "is", "--budget", budget, "--no-record"])
        est = io.read_json(out / "estimate.json")
        assert est["diagnostics"]["failures_drawn"] == 0 and est["p"] == 0  # the case of the row
        lo, hi = est["interval"]
        assert lo == 0 and hi > 0.05, est["interval"]  # 0 of 10: at least as wide as mc's Clopper-Pearson bound
        ROWS[-1]["outcome"] = f"ok: P 0 [0, {hi:.3g}] ({est['interval_kind']})"


def test_d20_a_non_utf8_byte_in_out_works(finished_run, tmp_path, capsys):
    out = tmp_path / os.fsdecode(b"bad\xffname")
    works("D20", "run --out W/bad\\xffname", ["run", *tiny("seed=0"), "--out", str(out)], "ok")
    assert (out / "summary.json").exists() and readable_recording(out / "failures.rrd")
    works("D20", "record on it", ["record", str(out)], "ok")
    assert b"bad\xffname" in os.listdir(os.fsencode(str(tmp_path)))  # the name as given, byte for byte


D21_CASES = [
    ("summary.json", lambda d: d.pop("predicted_failure_costs"), "report", "lacks 'predicted_failure_costs'"),
    ("summary.json", lambda d: d.update(predicted_failure_costs=None), "report", "predicted_failure_costs must be"),
    ("summary.json", lambda d: d.update(device="gpu"), "report", "device must be"),
    ("stress_test.json", lambda d: d.update(observed=None), "report", "observed must be"),
    ("stress_test.json", lambda d: d.pop("observed"), "report", "lacks 'observed'"),
    ("stress_test.json", lambda d: d.update(device="gpu"), "report", "device must be"),
    ("estimate.json", lambda d: d.update(interval=5), "report", "interval must be"),
    ("stress_test.json", lambda d: d["histogram"].update(edges="x"), "plot", "edges must be"),
    ("history.npz", "2-D", "plot", "must be a 1-D array of numbers"),
    ("history.npz", "strings", "plot", "must be a 1-D array of numbers"),
    ("history.npz", "strings", "record", "must be a 1-D array of numbers"),
]


def test_d21_valid_files_with_the_wrong_contents_are_one_line(finished_run, tmp_path):
    for i, (name, edit, cmd, needle) in enumerate(D21_CASES):
        out = shutil.copytree(finished_run, tmp_path / f"d21-{i}")
        if name == "estimate.json":
            io.write_json(out / name, {"method": "mc", "p": 0.1, "interval": [0, 1]})
        if name.endswith(".json"):
            data = io.read_json(out / name)
            edit(data)
            io.write_json(out / name, data)
            what = name
        else:
            hist = io.read_npz(out / name)
            hist["test_cost_mean"] = np.zeros((4, 2)) if edit == "2-D" else np.asarray(["a", "b", "c", "d"])
            io.write_npz(out / name, hist)
            what = f"history.npz {edit}"
        argv = {
            "report": ["report", str(out), "--out", str(tmp_path / f"r{i}.md")],
            "plot": ["plot", str(out), "--out", str(tmp_path / f"p{i}.png"), "--histograms", str(tmp_path / f"h{i}.png")],
            "record": ["record", str(out)],
        }[cmd]
        refused("D21", f"{what} ({needle}); {cmd}", argv, needle, out)
    # summary.json's "imports" is no longer read at all (it was iterated character by character)
    out = shutil.copytree(finished_run, tmp_path / "d21-imports")
    for value in (5, "abc"):
        summary = io.read_json(out / "summary.json")
        summary["imports"] = value
        io.write_json(out / "summary.json", summary)
        works("D21", f"summary imports={value!r}; stress-test", ["stress-test", str(out), "--samples", "16"], "ok (imports ignored)")


def test_d22_a_fifo_in_place_of_a_run_file_is_refused_without_blocking(finished_run, interrupted_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d22")
    (out / "summary.json").unlink()
    os.mkfifo(out / "summary.json")
    with no_hang(60):
        refused("D22", "FIFO summary.json; stress-test", ["stress-test", str(out)], "a FIFO, not a regular file", out)
        refused("D22", "... report", ["report", str(out), "--out", str(tmp_path / "r.md")], "a FIFO, not a regular file", out)
        refused("D22", "... run --resume", ["run", *TINY_RUN, "--out", str(out), "--resume"], "a FIFO, not a regular file", out)
    part = shutil.copytree(interrupted_run, tmp_path / "d22i")
    for name in ("checkpoint.npz", "rounds.jsonl"):
        copy = shutil.copytree(part, tmp_path / f"d22-{name}")
        (copy / name).unlink()
        os.mkfifo(copy / name)
        with no_hang(60):
            refused(
                "D22", f"FIFO {name}; run --resume", ["run", *TINY_RUN, "--out", str(copy), "--resume"], "a FIFO, not a regular file", copy
            )


def test_d24_estimate_files_of_two_estimates_are_never_mixed(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d24")
    works("D24", "estimate --method mc --budget 100", ["estimate", str(out), "--method", "mc", "--budget", "100"])
    with file_size_limit(24):  # room for the samples, not for modes.rrd
        rc, _, err = call(["estimate", str(out), "--method", "smc", "--budget", "3000"])
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    ROWS.append(
        {
            "row": "D24",
            "case": "(ulimit -f 24; estimate --method smc --budget 3000)",
            "outcome": "exit 2: " + err.strip()[19:].replace(str(out), "DIR"),
        }
    )
    works("D24", "then stress-test --samples 2000", ["stress-test", str(out), "--samples", "2000"])
    modes = io.read_json(out / "stress_test.json")["failure_modes"]
    source = modes.get("source") or modes.get("why")
    est, samples = io.read_json(out / "estimate.json"), io.read_npz(out / "estimate_failures.npz")
    assert est["method"] == "mc"
    if str(samples["estimate_id"]) == est["samples_id"]:  # the smc samples never landed: the mc ones are used
        assert source == "estimate.json (mc failure samples)", modes
    else:  # they did: they are not taken for the mc estimate's samples
        assert not source.startswith("estimate.json"), modes
        assert "does not belong to estimate.json" in source or not modes["available"], modes
    ROWS[-1]["outcome"] = f"ok: modes from {source}"


def test_d25_temporaries_of_the_estimate_files_are_cleaned_up(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "d25")
    strays = ("estimate_failures.npz.k1ll.tmp", "modes.rrd.k1ll.tmp")
    for cmd in (["stress-test", str(out), "--samples", "16"], ["estimate", str(out), "--method", "mc", "--budget", "100"]):
        for stray in strays:
            (out / stray).write_bytes(b"half a file")
        works("D25", f"stray temporaries; {cmd[0]}", cmd, "ok, removed")
        assert not list(out.glob("*.tmp"))


def test_d26_plot_refuses_an_unknown_format_or_metric(finished_run, tmp_path):
    refused(
        "D26", "plot --out m4.xyz", ["plot", str(finished_run), "--out", str(tmp_path / "m4.xyz")], "unknown figure format .xyz", tmp_path
    )
    refused(
        "D26",
        "plot --metric nonexistent",
        ["plot", str(finished_run), "--out", str(tmp_path / "m1.png"), "--metric", "nonexistent"],
        "known: ",
    )
    assert not list(tmp_path.glob("m*"))


def test_d27_values_with_a_surprising_meaning_are_refused(finished_run, tmp_path):
    refused(
        "D27",
        "--set failure_level=none",
        ["run", *tiny("failure_level=none"), "--out", str(tmp_path / "n")],
        "failure_level must be a number",
    )
    assert not (tmp_path / "n").exists()
    base = ["matrix", "toy-gaussian", "--methods", "mala", "--seeds", "0", "--runs", str(tmp_path / "W"), "--stress-samples", "0"]
    refused("D27", "matrix --deadline-s nan", [*base, "--deadline-s", "nan"], "--deadline-s must be a finite number")
    out = shutil.copytree(finished_run, tmp_path / "d27")
    for option, needle in (
        ("step_size=inf", "step_size must be a finite number"),
        ("max_levels=-1", "max_levels must be an integer >= 1"),
        ("max_levels=0.5", "max_levels must be an integer"),
    ):
        refused(
            "D27",
            f"estimate --method smc --set {option}",
            ["estimate", str(out), "--method", "smc", "--budget", "2000", "--set", option],
            needle,
            out,
        )


# -- round two: outputs onto run files, orphans, documented resumes, deep and huge files -------------
def test_h1_an_output_never_replaces_a_run_folders_own_file(finished_run, interrupted_run, tmp_path):
    out, part = shutil.copytree(finished_run, tmp_path / "h1"), shutil.copytree(interrupted_run, tmp_path / "h1p")
    before, before_part = snapshot(out), snapshot(part)
    (tmp_path / "link").symlink_to(out)
    cases = [
        ("report RUN --out RUN/summary.json", ["report", str(out), "--out", str(out / "summary.json")]),
        ("report RUN --out LINK/history.npz (LINK -> RUN)", ["report", str(out), "--out", str(tmp_path / "link" / "history.npz")]),
        ("report RUN --out PART/checkpoint.npz (an unfinished run)", ["report", str(out), "--out", str(part / "checkpoint.npz")]),
        ("sanity --json RUN/populations.npz", ["sanity", "toy-gaussian", "--samples", "10", "--json", str(out / "populations.npz")]),
        ("sanity --json PART/run.json", ["sanity", "toy-gaussian", "--samples", "10", "--json", str(part / "run.json")]),
    ]
    for case, argv in cases:
        refused("H1", case, argv, "refusing to write over a run's own file", tmp_path)
    assert snapshot(out) == before and snapshot(part) == before_part  # nothing lost, nothing added
    works("H1", "report RUN --out RUN/REPORT.md (not a run file)", ["report", str(out), "--out", str(out / "REPORT.md")])
    assert (out / "REPORT.md").read_text().startswith("#")


def test_h3_an_unfinished_run_without_tempering_resumes_with_more_rounds(finished_run, tmp_path):
    out = tmp_path / "h3"
    interrupt_after(out, 2)  # 4 rounds asked, 2 done
    works(
        "H3",
        "interrupted at round 2 of 4; run --set rounds=6 --resume",
        ["run", *tiny("rounds=6"), "--out", str(out), "--resume", "--no-record"],
    )
    assert io.read_json(out / "run.json")["config"]["rounds"] == 6 and io.read_json(out / "summary.json")["resumed_at_round"] == 2
    fresh = tmp_path / "fresh"
    assert main(["run", *tiny("rounds=6"), "--out", str(fresh), "--no-record"]) == 0
    a, b = io.read_npz(out / "populations.npz"), io.read_npz(fresh / "populations.npz")
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)  # bit for bit the uninterrupted 6-round run
    # what stays refused: a finished run is the run of its own rounds; with tempering the schedule depends on them
    done = shutil.copytree(finished_run, tmp_path / "h3done")
    refused(
        "H3",
        "a finished 4-round run; --set rounds=6 --resume",
        ["run", *tiny("rounds=6"), "--out", str(done), "--resume"],
        "rounds=4, not 6",
        done,
    )
    tempered = tmp_path / "h3t"
    interrupt_after(tempered, 2, "tempering=3")
    argv = ["run", *tiny("rounds=6", "tempering=3"), "--out", str(tempered), "--resume"]
    refused("H3", "the same with tempering=3", argv, "rounds=4, not 6", tempered)


def test_h4_a_full_disk_while_plotting_leaves_no_partial_figure(finished_run, tmp_path):
    old = tmp_path / "p2.png"
    works(
        "H4",
        "plot --out p2.png --histograms h2.png",
        ["plot", str(finished_run), "--out", str(old), "--histograms", str(tmp_path / "h2.png")],
    )
    good = old.read_bytes()
    assert len(good) > 8 * 1024
    for target, hist in ((old, tmp_path / "h2.png"), (tmp_path / "p3.png", tmp_path / "h3.png")):
        with file_size_limit(4):
            rc, _, err = call(["plot", str(finished_run), "--out", str(target), "--histograms", str(hist)])
        lines = [line for line in err.splitlines() if line.strip()]
        assert rc == 2 and len(lines) == 1 and "File too large" in lines[0] and "Traceback" not in err, err
        ROWS.append(
            {
                "row": "H4",
                "case": f"(ulimit -f 4; plot --out {target.name})",
                "outcome": "exit 2: " + lines[0][19:].replace(str(tmp_path), "DIR"),
            }
        )
    assert old.read_bytes() == good  # the older figure stays
    assert not (tmp_path / "p3.png").exists() and not (tmp_path / "h3.png").exists() and not list(tmp_path.glob("*.tmp"))


def test_h5_a_folder_tree_deeper_than_the_limit_is_one_line(finished_run, tmp_path):
    deep = tmp_path / "deep"
    chain = [deep / "a"]
    for _ in range(999):  # one at a time: os.makedirs (and shutil.rmtree) recurse per level
        chain.append(chain[-1] / "a")
    deep.mkdir()
    try:
        for level in chain:
            level.mkdir()
        for cmd in (["report", str(deep), "--out", str(tmp_path / "r.md")], ["plot", str(deep), "--out", str(tmp_path / "p.png")]):
            refused("H5", f"{cmd[0]} over a folder tree 1,000 deep", cmd, f"more than {io.MAX_FOLDER_DEPTH} levels deep", tmp_path)
    finally:  # removed here, deepest first: pytest's clean-up of old temporary folders would recurse
        for level in reversed(chain):
            with contextlib.suppress(FileNotFoundError):
                level.rmdir()
    assert not (tmp_path / "r.md").exists() and not (tmp_path / "p.png").exists()
    nested = tmp_path / "nested"  # within the limit a run is found wherever it is
    shutil.copytree(finished_run, nested.joinpath(*["b"] * 6, "run"))
    works("H5", "report over a tree with a run 7 deep", ["report", str(nested), "--out", str(tmp_path / "n.md")], "ok, the run found")
    assert "mala" in (tmp_path / "n.md").read_text()


def test_h6_json_nested_past_the_limit_is_refused_before_parsing(finished_run, interrupted_run, tmp_path):
    deep = b"[" * 950 + b"0" + b"]" * 950
    out = shutil.copytree(finished_run, tmp_path / "h6")
    summary = (out / "summary.json").read_bytes()
    (out / "summary.json").write_bytes(summary.replace(b'"status": "complete"', b'"status": ' + deep, 1))
    needle = f"more than the {io.MAX_JSON_DEPTH}"
    refused("H6", "summary.json nested 950 deep; run --resume", ["run", *TINY_RUN, "--out", str(out), "--resume"], needle, out)
    refused("H6", "... report", ["report", str(out), "--out", str(tmp_path / "r.md")], needle, out)
    refused("H6", "... stress-test", ["stress-test", str(out), "--samples", "16"], needle, out)
    part = shutil.copytree(interrupted_run, tmp_path / "h6p")
    request = (part / "run.json").read_bytes()
    (part / "run.json").write_bytes(request.replace(b'"method":', b'"deep": ' + deep + b', "method":', 1))
    before = snapshot(part)
    refused("H6", "run.json nested 950 deep; run --resume", ["run", *TINY_RUN, "--out", str(part), "--resume"], needle, part)
    assert snapshot(part) == before
    assert io.json_depth(b'{"a": "[[[[", "b": [[1], {"c": "\\"]]"}]}') == 3  # brackets inside strings do not count


def test_h7_huge_json_and_round_logs_are_refused_by_their_size_unread(finished_run, interrupted_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "h7")
    with open(out / "summary.json", "r+b") as fh:
        fh.truncate(1 << 30)  # 1 GB, sparse: its text, then zeros
    part = shutil.copytree(interrupted_run, tmp_path / "h7p")
    with open(part / "rounds.jsonl", "r+b") as fh:
        fh.truncate(12 << 30)  # 12 GB, sparse
    before = {p.name: p.stat().st_size for p in part.iterdir()}  # (not read: 12 GB)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with no_hang(120):
        refused("H7", "a 1 GB sparse summary.json; report", ["report", str(out), "--out", str(tmp_path / "r.md")], "refused unread", out)
        refused("H7", "... stress-test", ["stress-test", str(out), "--samples", "16"], "MJX_ROBUST_MAX_JSON_BYTES", out)
        refused(
            "H7", "a 12 GB sparse rounds.jsonl; run --resume", ["run", *TINY_RUN, "--out", str(part), "--resume"], "refused unread", part
        )
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0
    assert grown_kib < 200_000, f"max RSS grew by {grown_kib} KiB"
    assert {p.name: p.stat().st_size for p in part.iterdir()} == before


def test_h8_huge_estimator_sizes_are_refused_before_allocating(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "h8")
    before = snapshot(out)
    cases = [
        ("mc", "1000000000", "batch=1000000000", "is more than the limit"),
        ("is", "1000000000", "keep=1000000000", "is more than the limit"),
        ("mc", "3000", "keep=100000000000000000000", "more than this version can count"),
        ("smc", "1000000000", "particles=100000000", "is more than the limit"),
        ("subset", "1000000000", "particles=3000000000", "more than this version can count"),
    ]
    for method, budget, option, needle in cases:
        argv = ["estimate", str(out), "--method", method, "--budget", budget, "--set", option]
        with no_hang(60):
            refused("H8", f"estimate --method {method} --budget {budget} --set {option}", argv, needle, out)
    assert snapshot(out) == before
    # 46,341 particles (n * n past int32) within the limits: an estimate, not an OverflowError
    argv = ["estimate", str(out), "--method", "smc", "--budget", "92682", "--set", "particles=46341", "--set", "moves=1", "--no-record"]
    works("H8", "estimate --method smc --set particles=46341 --set moves=1 --budget 92682", argv)
    assert io.read_json(out / "estimate.json")["options"]["particles"] == 46341


def test_h9_huge_sizes_in_sanity_are_refused_before_allocating(tmp_path):
    base = ["sanity", "toy-gaussian", "--samples", "10", "--json", str(tmp_path / "s.json")]
    for extra, needle in (
        (["--set", "rounds=1000000000"], "MJX_ROBUST_NO_SIZE_LIMITS=1"),
        (["--set", "test_samples=2000000000"], "MJX_ROBUST_NO_SIZE_LIMITS=1"),
        (["--set", "n_designs=1000000000"], "MJX_ROBUST_NO_SIZE_LIMITS=1"),
        (["--samples", "1000000000000"], "more than this version can count"),
    ):
        with no_hang(60):
            refused("H9", "sanity toy-gaussian " + " ".join(extra), [*base, *extra], needle)
    assert not (tmp_path / "s.json").exists()


def test_h10_a_jax_platform_this_machine_lacks_is_one_line(finished_run, tmp_path):
    import importlib.util

    has_cuda = any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jaxlib.cuda"))
    values = ["bogus"] if has_cuda else ["gpu", "cuda", "bogus"]
    procs = {}
    for value in values:  # a new run folder for each: nothing may be written
        argv = ["run", *tiny("seed=0"), "--out", str(tmp_path / f"run-{value}")]
        env = {**ENV, "JAX_PLATFORMS": value}
        procs[value] = subprocess.Popen(
            [sys.executable, "-m", "mjx_robust.cli", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True
        )
    for value, proc in procs.items():
        out, err = proc.communicate(timeout=180)
        lines = [line for line in err.splitlines() if line.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in err, (value, err[-3000:])
        assert lines[0].startswith(f"mjx-robust: error: JAX_PLATFORMS={value}: ") and "JAX_PLATFORMS=cpu" in lines[0], lines[0]
        if value in ("gpu", "cuda"):
            assert "no GPU backend" in lines[0], lines[0]
        assert not (tmp_path / f"run-{value}").exists()
        ROWS.append({"row": "H10", "case": f"JAX_PLATFORMS={value} run ... (no GPU here)", "outcome": "exit 2: " + lines[0][19:]})


def test_h11_output_that_cannot_encode_a_character_degrades_to_escapes(tmp_path):
    out = tmp_path / "Läufe"
    for argv, code, stream, escape in (
        (["run", *tiny("seed=0"), "--out", str(out), "--no-record"], 0, "stdout", "\\xe4"),
        (["stress-test", str(tmp_path / "Ümlaut-missing")], 2, "stderr", "\\xdc"),
    ):
        streams = {name: _io.TextIOWrapper(_io.BytesIO(), encoding="ascii") for name in ("stdout", "stderr")}  # as PYTHONIOENCODING=ascii
        with contextlib.redirect_stdout(streams["stdout"]), contextlib.redirect_stderr(streams["stderr"]):
            try:
                rc = main(argv)
            except BaseException as exc:  # noqa: BLE001 - a traceback is an outcome under test
                rc = f"TRACEBACK {type(exc).__name__}: {exc}"
        for wrapper in streams.values():
            wrapper.flush()
        text = {name: wrapper.buffer.getvalue().decode("ascii") for name, wrapper in streams.items()}
        assert rc == code, (rc, text)
        lines = [line for line in text[stream].splitlines() if line.strip()]
        if argv[0] == "run":  # the result's line, then the line of where the time went
            assert len(lines) == 2 and lines[1].startswith("time: "), text
            lines = lines[:1]
        assert len(lines) == 1 and escape in lines[0], text
        line = lines[0][len("mjx-robust: error: ") :] if rc else lines[0].split(";")[0] + " ... -> " + lines[0].rsplit(" -> ", 1)[-1]
        case = f"ASCII-only stdout and stderr; {argv[0]} of a non-ASCII folder name"
        ROWS.append({"row": "H11", "case": case, "outcome": f"exit {rc}: " + line.replace(str(tmp_path), "DIR")})
    assert (out / "summary.json").exists()


def test_h12_an_estimate_without_modes_removes_the_earlier_modes_recording(finished_run, tmp_path):
    out = shutil.copytree(finished_run, tmp_path / "h12")
    works("H12", "estimate --method mc --budget 3000 (draws failures)", ["estimate", str(out), "--method", "mc", "--budget", "3000"])
    assert (out / "modes.rrd").exists() and io.read_json(out / "estimate.json")["modes_recording"] == "modes.rrd"
    # one simulator call draws no failure with probability 1 - P(failure) (about 0.98 here): the first seed of a few that does
    for seed in range(8):
        argv = ["estimate", str(out), "--method", "mc", "--budget", "1", "--seed", str(seed)]
        works("H12", f"then estimate --method mc --budget 1 --seed {seed}", argv)
        est = io.read_json(out / "estimate.json")
        if est["n_failures"] == 0 and est["diagnostics"]["failures"] == 0 and "predicted_modes" not in est:
            break
    else:
        pytest.fail("no seed drew no failure")
    assert not (out / "modes.rrd").exists() and "modes_recording" not in est and not (out / "estimate_failures.npz").exists()
    ROWS[-1]["outcome"] = "ok: no failure drawn; the earlier modes.rrd and estimate_failures.npz removed"


def test_h13_a_resume_on_another_device_count_says_so(finished_run, tmp_path):
    out = tmp_path / "h13"
    code = (
        "import sys; from mjx_robust import runner; from mjx_robust.cli import parse_sets\n"
        "def stop(k, total, hist):\n    if k == 1: raise KeyboardInterrupt\n"
        "try:\n    runner.run_scenario('toy-gaussian', sys.argv[1], seed=2, overrides=parse_sets(sys.argv[2:]), on_round=stop, record=False)\n"
        "except KeyboardInterrupt:\n    print('stopped on', len(__import__('jax').devices()), 'devices')\n"
    )
    env = {**ENV, "XLA_FLAGS": (ENV.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()}
    first = subprocess.run(
        [sys.executable, "-c", code, str(out), *[a for a in tiny()[4:] if a != "--set"]],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert first.stdout.strip() == "stopped on 2 devices", first.stderr[-3000:]
    assert io.read_json(out / "run.json")["device_counts"] == [2]
    import jax

    here = len(jax.devices())
    assert here != 2  # this process: the default CPU device count
    rc, _, err = call(["run", *TINY_RUN, "--out", str(out), "--resume", "--no-record"])
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 0 and len(lines) == 1 and lines[0].startswith("mjx-robust: warning: "), (rc, err)
    assert f"ran on 2 device(s) and resumes on {here}" in lines[0] and "not bit-identical" in lines[0], lines[0]
    ROWS.append(
        {
            "row": "H13",
            "case": "run on 2 devices, killed at round 2, run --resume on 1",
            "outcome": "exit 0, one line: " + lines[0][21:].replace(str(out), "DIR"),
        }
    )
    summary = io.read_json(out / "summary.json")
    assert summary["device"]["device_counts"] == [2, here] and summary["resumed_at_round"] == 2
    a, b = io.read_npz(out / "populations.npz"), io.read_npz(finished_run / "populations.npz")  # the uninterrupted run on 1 device
    floats = [k for k in a if a[k].dtype.kind == "f"]
    assert floats and all(np.allclose(a[k], b[k], rtol=1e-4, atol=1e-5) for k in floats)  # float tolerance, as the line says


# -- the table ----------------------------------------------------------------------------------------
def write_table(folder: Path) -> None:
    import platform

    order = {**{f"D{i}": i for i in range(1, 28)}, **{f"H{i}": 100 + i for i in range(1, 14)}}
    rows = sorted(ROWS, key=lambda r: order.get(r["row"], 99))
    head = (
        "# Run folders under hostile conditions\n\n"
        "Generated by `tests/test_run_folder_hostile.py` (`python scripts/fault_table.py`): every defect row D1-D27 "
        "and the hostile inputs H1-H13, re-run as their commands on tiny "
        "toy-gaussian runs, in-process through `mjx_robust.cli.main` (D9, H2, H10 and the first half of H13 as processes). "
        "`exit 2: ...` is the one line on stderr (DIR = the run folder). "
        "Each test also checks that nothing was lost or changed (see the test of the row).\n\n"
        f"{len(rows)} cases over {len({r['row'] for r in rows})} rows; no traceback, no hang. Python {platform.python_version()} "
        f"on {sys.platform}{' as root' if AS_ROOT else ''}.\n\n"
        "| row | case | outcome |\n|---|---|---|\n"
    )
    body = "".join(f"| {r['row']} | {r['case'].replace('|', '/')} | {r['outcome'].replace('|', '/')} |\n" for r in rows)
    folder.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(folder / "hostile_table.md", (head + body).encode())
    io.write_json(folder / "hostile_table.json", {"cases": rows})
