"""scripts/campaign.py: the plan of a campaign's runs, one GPU job's processes, and the archives it packs and unpacks.

Run folders here are the shared tiny toy-gaussian run (conftest's ``finished_run``) and folders made
by hand with the real file names (``run.json``, ``summary.json``, ``checkpoint.npz`` with its
``next_round`` and ``elapsed``, ``stress_test.json``), so nothing here compiles more than that run.
"""

from __future__ import annotations

import importlib.util
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("campaign", ROOT / "scripts" / "campaign.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["campaign"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


campaign = _load()

#: the --set keys of conftest's TINY_RUN: plan and next expect runs of these sizes
SETS = {"rounds": "4", "substeps": "2", "n_designs": "4", "n_failures": "4", "test_samples": "8", "before_rounds": "1"}
SET_ARGS = [a for k, v in SETS.items() for a in ("--set", f"{k}={v}")]


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _checkpoint(folder: Path, next_round: int, elapsed: float) -> None:
    buf = io.BytesIO()
    np.savez(buf, next_round=np.asarray(next_round), elapsed=np.asarray(elapsed), designs__0=np.zeros(3))
    (folder / "checkpoint.npz").write_bytes(buf.getvalue())


def _partial_from(finished: Path, folder: Path, seed: int, next_round: int, elapsed: float) -> None:
    """A partial run of ``seed``: the finished run's request with the seed changed, and a checkpoint."""
    request = json.loads((finished / "run.json").read_text())
    _write_json(folder / "run.json", {**request, "seed": seed})
    _checkpoint(folder, next_round, elapsed)


def _method(finished: Path) -> str:
    return json.loads((finished / "summary.json").read_text())["method"]


@pytest.fixture
def runs(tmp_path, finished_run):
    """A runs folder: seed 2 finished (stress test of 64 samples), seed 3 partial at round 2 of 4,
    seed 4 started (run.json only), seed 5 absent."""
    m = _method(finished_run)
    root = tmp_path / "runs"
    shutil.copytree(finished_run, root / "toy-gaussian" / f"{m}-s2")
    _partial_from(finished_run, root / "toy-gaussian" / f"{m}-s3", 3, 2, 5.0)
    request = json.loads((finished_run / "run.json").read_text())
    _write_json(root / "toy-gaussian" / f"{m}-s4" / "run.json", {**request, "seed": 4})
    return root


def _rows(sources, m, sets=SETS, variant="defaults"):
    versions = campaign.read_versions(sources)
    rows = campaign.plan_rows(versions, variant, ["toy-gaussian"], [m], [2, 3, 4, 5], sets)
    return {r["seed"]: r for r in rows}


def test_plan_classifies_finished_partial_and_missing(runs, finished_run):
    m = _method(finished_run)
    rows = _rows([runs], m)
    assert [rows[k]["state"] for k in (2, 3, 4, 5)] == ["finished", "partial", "missing", "missing"]
    assert (rows[3]["round"], rows[3]["rounds"]) == (2, 4)
    assert rows[3]["seconds"] == 5.0
    # the stress test has 64 samples, the run's own size is the scenario's: not the right size
    assert rows[2]["stress"] == 64 and rows[2]["stress_wanted"] != 64 and not rows[2]["stress_ok"]
    # the real run's record is what the code builds with the same keys: not stale; with other keys it is
    assert rows[2]["stale"] is None and rows[3]["stale"] is None
    other = _rows([runs], m, sets={**SETS, "rounds": "5"})
    assert "rounds=4" in other[2]["stale"] and "5" in other[2]["stale"]
    # the paper's settings are another variant: none of these runs is one of its runs
    assert {r["state"] for r in _rows([runs], m, variant="paper").values()} == {"missing"}


def test_plan_from_an_archive_matches_the_folder_and_unpacks_nothing(runs, finished_run, tmp_path, capsys):
    m = _method(finished_run)
    archive = tmp_path / "arch" / "runs.tar.gz"
    archive.parent.mkdir()
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(runs, arcname="claims")  # another layout: the plan reads the runs' own records
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    from_archive, from_folder = _rows([archive], m), _rows([runs], m)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    keys = ("state", "round", "rounds", "stress", "stress_ok", "stale")
    assert {k: [from_archive[s][k] for s in (2, 3, 4, 5)] for k in keys} == {k: [from_folder[s][k] for s in (2, 3, 4, 5)] for k in keys}
    assert from_archive[2]["source"].endswith(f"claims/toy-gaussian/{m}-s2")
    # the command line: a table, or JSON with the counts
    argv = ["plan", "--runs", str(runs), "--scenarios", "toy-gaussian", "--methods", m, "--seeds", "2,3,4,5", *SET_ARGS]
    assert campaign.main([*argv, "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)["defaults"]["counts"]
    assert (counts["finished"], counts["partial"], counts["missing"], counts["finished_without_stress_test"]) == (1, 1, 2, 1)
    assert campaign.main(argv) == 0
    out = capsys.readouterr().out
    assert "partial 2/4" in out and "1 of 4 expected runs finished, 1 partial, 2 missing" in out


def _tar(path: Path, folders: dict[str, Path]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(path, "w:gz") as tf:
        for arcname, folder in folders.items():
            tf.add(folder, arcname=arcname)
    return path


def _numbers(folder: Path) -> tuple[int, float]:
    with np.load(folder / "checkpoint.npz") as z:
        return int(z["next_round"]), float(z["elapsed"])


def test_unpack_keeps_the_copy_furthest_along(tmp_path, finished_run, capsys):
    m = _method(finished_run)
    src = tmp_path / "src"
    no_stress = src / "a2"
    shutil.copytree(finished_run, no_stress)
    (no_stress / "stress_test.json").unlink()
    _partial_from(finished_run, src / "a3", 3, 2, 5.0)  # round 2
    _partial_from(finished_run, src / "b3", 3, 1, 9.0)  # round 1: behind
    _partial_from(finished_run, src / "c3", 3, 2, 7.0)  # round 2 again: a tie, the first copy stays
    _partial_from(finished_run, src / "b4", 4, 1, 1.0)
    _partial_from(finished_run, src / "a5", 5, 1, 2.0)
    _partial_from(finished_run, src / "b5", 5, 3, 6.0)  # a later archive's copy further along: it wins
    a = _tar(tmp_path / "a.tar.gz", {"x/toy-gaussian/r2": no_stress, "x/toy-gaussian/r3": src / "a3", "x/r5": src / "a5"})
    b = _tar(tmp_path / "b.tar.gz", {"runs/t/r2": finished_run, "runs/t/r3": src / "b3", "runs/t/r4": src / "b4", "runs/t/r5": src / "b5"})
    c = _tar(tmp_path / "c.tar.gz", {"c/r3": src / "c3"})
    runs = tmp_path / "runs"
    _partial_from(finished_run, runs / "toy-gaussian" / f"{m}-s4", 4, 3, 3.0)  # already here, further along than b's
    counts = campaign.unpack([a, b, c], runs, log=lambda msg: None)
    here = runs / "toy-gaussian"
    assert (here / f"{m}-s2" / "stress_test.json").exists()  # b's copy: it has its stress test
    assert not (here / f"{m}-s2" / "failures.rrd").exists()  # recordings do not travel
    assert _numbers(here / f"{m}-s3") == (2, 5.0)  # a's: b's is behind, c's only ties
    assert _numbers(here / f"{m}-s4") == (3, 3.0)  # the folder's own copy is further along than b's
    assert _numbers(here / f"{m}-s5") == (3, 6.0)  # b's: further along than a's
    assert counts["finished"] == 1 and counts["partial"] == 3 and counts["kept"] == 1
    assert sorted(p.name for p in here.iterdir()) == [f"{m}-s2", f"{m}-s3", f"{m}-s4", f"{m}-s5"]
    # unpacking again changes nothing
    assert campaign.unpack([a, b, c], runs, log=lambda msg: None)["unpacked"] == 0


def _fake_run(root: Path, scenario: str, seed: int, payload: int, rng) -> Path:
    """A finished run folder made by hand: the real file names, an incompressible populations.npz."""
    from mjx_robust.config import config_defaults

    folder = root / scenario / f"mala-s{seed}"
    config = {**config_defaults(), "rounds": 4, "stress_samples": 64}
    record = {"scenario": scenario, "method": "mala", "seed": seed, "config": config, "params": {}}
    _write_json(folder / "run.json", record)
    _write_json(folder / "summary.json", {**record, "overrides": {}, "final": {}, "wall_time_s": 10.0 + seed})
    _write_json(folder / "stress_test.json", {"samples": 64})
    (folder / "populations.npz").write_bytes(rng.bytes(payload))
    (folder / "failures.rrd").write_bytes(b"recording")
    (folder / ".lock").write_bytes(b"")
    return folder


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_pack_respects_its_limits_and_round_trips_through_unpack(tmp_path, capsys):
    rng = np.random.default_rng(0)
    runs = tmp_path / "runs"
    for scenario in ("alpha", "beta", "gamma"):
        for seed in range(5):
            _fake_run(runs, scenario, seed, 20_000, rng)
    out = tmp_path / "campaign"
    max_mib = 0.1  # 104,857 bytes: each scenario's 5 runs (about 100 kB packed) do not fit in one file
    written = campaign.pack(runs, out, max_files=8, max_mib=max_mib)
    assert 3 < len(written) <= 8
    assert all(p.stat().st_size <= max_mib * (1 << 20) for p in written)
    assert sorted(out.iterdir()) == sorted(written)  # no temporaries left
    for path in written:  # split by scenario: no file holds two scenarios' runs while each has files of its own
        with tarfile.open(path) as tf:
            names = tf.getnames()
        assert not any(n.endswith((".rrd", ".lock")) for n in names)
        assert len({n.split("/")[1] for n in names}) == 1
    text = capsys.readouterr().out
    assert "15 runs finished, 0 partial" in text and "alpha mala seed 4: finished, 14 s" in text
    # the same runs pack to the same bytes
    first = {p.name: p.read_bytes() for p in written}
    again = campaign.pack(runs, out, max_files=8, max_mib=max_mib, log=lambda msg: None)
    assert {p.name: p.read_bytes() for p in again} == first
    # the inverse: every run file back (not the recordings, not the locks)
    back = tmp_path / "back"
    campaign.unpack(written, back, log=lambda msg: None)
    expected = {k: v for k, v in _files(runs).items() if not k.endswith((".rrd", ".lock"))}
    assert _files(back) == expected
    # too few files for these limits: refused, and the archives already there stay
    with pytest.raises(campaign.CampaignError, match="need"):
        campaign.pack(runs, out, max_files=3, max_mib=max_mib, log=lambda msg: None)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first
    # a run larger than a file: refused
    with pytest.raises(campaign.CampaignError, match="alone packs to"):
        campaign.pack(runs, out, max_files=8, max_mib=0.01, log=lambda msg: None)


def test_pack_merges_small_scenarios_when_files_are_few_and_replaces_the_earlier_files(tmp_path):
    rng = np.random.default_rng(1)
    runs = tmp_path / "runs"
    for scenario, size in (("alpha", 40_000), ("beta", 10_000), ("gamma", 10_000)):
        _fake_run(runs, scenario, 0, size, rng)
    out = tmp_path / "campaign"
    three = campaign.pack(runs, out, max_files=8, max_mib=1.0, log=lambda msg: None)
    assert sorted(p.name for p in three) == ["campaign-alpha.tar.gz", "campaign-beta.tar.gz", "campaign-gamma.tar.gz"]
    two = campaign.pack(runs, out, max_files=2, max_mib=1.0, log=lambda msg: None)
    assert sorted(p.name for p in two) == ["campaign-alpha.tar.gz", "campaign-beta+gamma.tar.gz"]  # the two smallest share one
    assert sorted(out.iterdir()) == sorted(two)  # the earlier pack's beta and gamma files are gone


def _job_rows(runs: Path, m: str):
    versions = campaign.read_versions([runs])
    return versions, campaign.plan_rows(versions, "defaults", ["toy-gaussian"], [m], [2, 3, 4, 5], SETS)


@pytest.mark.parametrize("seconds", [120, 300, 540, 600])
def test_next_stays_within_its_seconds(runs, finished_run, seconds):
    m = _method(finished_run)
    versions, rows = _job_rows(runs, m)
    job = campaign.next_job(rows, versions, seconds=seconds, runs="R", tail_s=60, card_gib=80, sets=SETS)
    procs = job["processes"]
    assert [p["kind"] for p in procs] == ["resume", "stress", "new"]  # the partial run first
    assert [p["seeds"] for p in procs] == [[3], [2], [4, 5]]
    for p in procs:
        assert p["timeout_s"] + campaign.KILL_GRACE_S <= seconds - 60
        assert 0 < p["deadline_s"] < p["timeout_s"]
        cmd = p["command"]
        assert f"timeout -s INT -k {campaign.KILL_GRACE_S} {p['timeout_s']} " in cmd and f"--deadline-s {p['deadline_s']}" in cmd
        assert f"matrix toy-gaussian --methods {m} --seeds {','.join(map(str, p['seeds']))} --runs R --batch" in cmd
        assert f"XLA_PYTHON_CLIENT_MEM_FRACTION={p['fraction']:.3f}" in cmd and "--set rounds=4" in cmd
        assert "GUESS" in p["memory"] and not p["measured"]  # nothing measured for toy-gaussian
    assert sum(p["gib"] for p in procs) <= 0.9 * 80
    text = campaign.job_text(job)
    assert text.count("\n# ") >= 3 and all(p["command"] in text for p in procs)


def test_next_takes_measured_peaks_and_leaves_out_what_the_card_cannot_hold(runs, finished_run, tmp_path, capsys):
    m = _method(finished_run)
    versions, rows = _job_rows(runs, m)
    log = [{"scenario": "toy-gaussian", "platform": "gpu", "seeds_batched": 1, "peak_bytes": 2 * campaign.GIB}]
    job = campaign.next_job(rows, versions, seconds=300, runs="R", memory_log=log, card_gib=80)
    for p in job["processes"]:
        assert p["measured"] and p["memory"].startswith("measured")
        assert p["gib"] >= 1.3 * 2 * len(p["seeds"])  # never below the measured peak, scaled by the seeds batched
    # a card of 5 GiB holds 4.5: the resume (2.6 GiB) and not the stress process's 2.6 beside it
    small = campaign.next_job(rows, versions, seconds=300, runs="R", memory_log=log, card_gib=5)
    assert [p["kind"] for p in small["processes"]] == ["resume"]
    assert {p["kind"] for p in small["left_out"]} == {"stress", "new"} and all("GiB" in p["why"] for p in small["left_out"])
    with pytest.raises(campaign.CampaignError, match="too little"):
        campaign.next_job(rows, versions, seconds=100, runs="R", tail_s=60)
    # at the command line: bad input is one line and exit code 2
    argv = ["next", "--runs", str(runs), "--scenarios", "toy-gaussian", "--methods", m, "--seeds", "2,3", *SET_ARGS]
    assert campaign.main([*argv, "--seconds", "50"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("campaign.py: error:") and err.count("\n") == 1
    assert campaign.main([*argv, "--methods", "nuts"]) == 2
    assert "unknown nuts" in capsys.readouterr().err


def test_measure_runs_the_command_and_logs_its_line(tmp_path, capsys):
    log = tmp_path / "memory.jsonl"
    assert campaign.main(["measure", "--log", str(log), "--", "mjx-robust", "defaults", "methods"]) == 0
    assert campaign.main(["measure", "--log", str(log), "--", "mjx-robust", "matrix", "no-such-scenario", "--seeds", "0,1"]) == 2
    first, second = (json.loads(line) for line in log.read_text().splitlines())
    assert first["command"] == "defaults" and first["exit"] == 0 and not first["out_of_memory"]
    assert second["scenario"] == "no-such-scenario" and second["exit"] == 2 and second["seeds_batched"] == 2
    assert campaign.read_memory_log(log)[0]["scenario"] == "no-such-scenario"  # lines of a matrix only


def test_gpu_matrix_sh_unpacks_plans_and_packs(tmp_path, finished_run):
    """The GPU job's wiring, DRY_RUN: unpack an archive, the plan and next's commands in the log, the pack into OUT."""
    m = _method(finished_run)
    archive = _tar(tmp_path / "in" / "runs.tar.gz", {"runs/toy-gaussian/r2": finished_run})
    out, work = tmp_path / "out", tmp_path / "work"
    env = {
        **os.environ,
        "NO_WHEELS": "1",
        "DRY_RUN": "1",
        "OUT": str(out),
        "WORK": str(work),
        "DEADLINE": "400",
        "CAMPAIGN_ARCHIVES": str(archive),
        "SCENARIOS": "toy-gaussian",
        "METHODS": m,
        "SEEDS": "2,3",
        "CARD_GIB": "80",
        "GPU_ENV_PYTHON": sys.executable,
    }
    proc = subprocess.run(["bash", "scripts/gpu_matrix.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["campaign-toy-gaussian.tar.gz", "gpu_matrix.log", "memory.jsonl"] and len(names) <= 8
    log = (out / "gpu_matrix.log").read_text()
    assert "1 of 2 expected runs finished, 0 partial, 1 missing" in log
    # the finished run is stale against the defaults (it has tiny sizes): left alone, and seed 3 is new
    assert "stale, left alone" in log and f"--methods {m} --seeds 3 --runs {work}/runs --batch" in log
    assert "1 runs finished, 0 partial" in log


def test_a_partial_copy_the_code_can_resume_wins_over_a_stale_one(tmp_path, finished_run):
    m = _method(finished_run)
    config, params = campaign.expected_record("toy-gaussian", m, "defaults", {})
    record = {"scenario": "toy-gaussian", "method": m, "seed": 7, "config": campaign._plain(config.to_dict()), "params": params}
    fresh, stale = tmp_path / "fresh", tmp_path / "stale"
    _write_json(fresh / "run.json", record)
    _checkpoint(fresh, 1, 1.0)
    _write_json(stale / "run.json", {**record, "params": {**params, "gone": 1}})  # a parameter today's code does not have
    _checkpoint(stale, 3, 9.0)
    old = _tar(tmp_path / "old.tar.gz", {"runs/toy-gaussian/r7": stale})
    new = _tar(tmp_path / "new.tar.gz", {"runs/toy-gaussian/r7": fresh})
    (best,) = campaign.merge_versions(campaign.read_versions([old, new])).values()
    assert best.source == str(new) and best.next_round == 1  # round 1 it can resume beats round 3 it cannot
    # the stale copy alone: the plan says why
    assert campaign.plan_rows(campaign.read_versions([old]), "defaults", ["toy-gaussian"], [m], [7])[0]["stale"].startswith(
        "recorded with gone=1"
    )
    # unpack --drop-stale leaves the stale copy out, so the run starts again
    counts = campaign.unpack([old], tmp_path / "runs", drop_stale=True, log=lambda msg: None)
    assert counts["dropped"] == 1 and counts["unpacked"] == 0 and not (tmp_path / "runs" / "toy-gaussian").exists()
    assert campaign.unpack([old], tmp_path / "runs", log=lambda msg: None)["unpacked"] == 1
