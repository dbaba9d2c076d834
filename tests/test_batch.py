"""mjx_robust.batch and ``mjx-robust matrix --batch``: seeds as a vmapped axis of one compiled round,
the same run folders as separate runs, equal results to float tolerance."""

import json

import numpy as np
import pytest

from mjx_robust import runfolder as io
from mjx_robust.batch import run_batch
from mjx_robust.cli import main
from mjx_robust.errors import ConfigError, RunDirError
from mjx_robust.runner import run_scenario

SETS = {
    "rounds": "4",
    "substeps": "2",
    "n_designs": "4",
    "n_failures": "4",
    "test_samples": "8",
    "before_rounds": "1",
    "quench_rounds": "1",
}
SEEDS = [0, 1]


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    separate = [root / f"separate-{s}" for s in SEEDS]
    for folder, seed in zip(separate, SEEDS):
        run_scenario("toy-gaussian", folder, method="mala", seed=seed, overrides=dict(SETS), record=False)
    batched = [root / f"batched-{s}" for s in SEEDS]
    summaries = run_batch("toy-gaussian", batched, SEEDS, method="mala", overrides=dict(SETS))
    return separate, batched, summaries


def test_batched_runs_equal_separate_runs(both):
    separate, batched, summaries = both
    for a, b, summary in zip(separate, batched, summaries):
        pa, pb = io.read_npz(a / "populations.npz"), io.read_npz(b / "populations.npz")
        assert sorted(pa) == sorted(pb)
        for name in pa:
            if pa[name].dtype.kind in "fc":
                np.testing.assert_allclose(pb[name], pa[name], rtol=1e-5, atol=1e-6, err_msg=name)
            else:
                np.testing.assert_array_equal(pb[name], pa[name], err_msg=name)
        ha, hb = io.read_npz(a / "history.npz"), io.read_npz(b / "history.npz")
        assert sorted(ha) == sorted(hb)
        for name in ha:
            if name != "wall_time":
                np.testing.assert_allclose(hb[name], ha[name], rtol=1e-5, atol=1e-6, err_msg=name)
        sa, sb = io.read_json(a / "summary.json"), io.read_json(b / "summary.json")
        for key in ("scenario", "method", "seed", "config", "params", "overrides", "dims", "status"):
            assert sa[key] == sb[key], key
        np.testing.assert_allclose(sb["predicted_failure_costs"]["values"], sa["predicted_failure_costs"]["values"], rtol=1e-5, atol=1e-6)
        assert sb["resumed_at_round"] is None and sb["batch"]["seeds"] == SEEDS and sb == summary
        assert io.read_json(a / "run.json") == io.read_json(b / "run.json")
        # nothing of the batch's bookkeeping is left behind
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())


def test_the_seeds_differ_so_the_batch_axis_is_real(both):
    _, batched, _ = both
    finals = [io.read_npz(b / "populations.npz")["design/0"] for b in batched]
    assert not np.allclose(finals[0], finals[1])


def test_finished_folders_are_reported_and_bad_requests_refused(both, tmp_path):
    _, batched, summaries = both
    again = run_batch("toy-gaussian", batched, SEEDS, method="mala", overrides=dict(SETS))
    assert again == summaries  # finished: read back, not run again
    with pytest.raises(RunDirError, match="seed"):  # a finished folder of another seed
        run_batch("toy-gaussian", [tmp_path / "x", batched[1]], [5, 6], method="mala", overrides=dict(SETS))
    assert not (tmp_path / "x").exists()  # checked before anything was written
    with pytest.raises(ConfigError, match="one folder per seed"):
        run_batch("toy-gaussian", [tmp_path / "a"], [0, 1])
    with pytest.raises(ConfigError, match="distinct folders"):
        run_batch("toy-gaussian", [tmp_path / "a", tmp_path / "a"], [0, 1])


def test_matrix_batch_runs_each_method_as_one_batch(tmp_path, capsys):
    sets = [x for k, v in SETS.items() for x in ("--set", f"{k}={v}")]
    args = ["matrix", "toy-gaussian", "--methods", "mala,dr", "--seeds", "0,1", "--runs", str(tmp_path), "--stress-samples", "0"]
    assert main([*args, "--batch", *sets]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("batch of 2 runs") == 2 and "4 of 4 runs finished" in captured.out
    assert main([*args, "--batch", "--jobs", "2", *sets]) == 2  # a batch runs in this process
    for method in ("mala", "dr"):
        for seed in (0, 1):
            summary = json.loads((tmp_path / "toy-gaussian" / f"{method}-s{seed}" / "summary.json").read_text())
            assert summary["method"] == method and summary["seed"] == seed and summary["batch"]["seeds"] == [0, 1]


def test_an_interrupted_batch_resumes_from_its_checkpoints(both, tmp_path, monkeypatch):
    import mjx_robust.batch as batch_module

    separate, _, _ = both
    folders = [tmp_path / f"s{s}" for s in SEEDS]
    real = batch_module._round_args

    def interrupt(engine, keys, k, axes):
        if k == 2:
            raise KeyboardInterrupt
        return real(engine, keys, k, axes)

    monkeypatch.setattr(batch_module, "_round_args", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_batch("toy-gaussian", folders, SEEDS, method="mala", overrides=dict(SETS))
    monkeypatch.undo()
    for folder in folders:  # each folder is an ordinary unfinished run at round 2
        assert (folder / "checkpoint.npz").exists() and not (folder / "summary.json").exists()
        assert int(io.read_npz(folder / "checkpoint.npz")["next_round"]) == 2
        assert len((folder / "rounds.jsonl").read_text().splitlines()) == 2
    summaries = run_batch("toy-gaussian", folders, SEEDS, method="mala", overrides=dict(SETS))
    for a, b, summary in zip(separate, folders, summaries):
        assert summary["resumed_at_round"] == 2 and summary["batch"]["from_round"] == 2
        pa, pb = io.read_npz(a / "populations.npz"), io.read_npz(b / "populations.npz")
        for name in pa:
            if pa[name].dtype.kind in "fc":
                np.testing.assert_allclose(pb[name], pa[name], rtol=1e-5, atol=1e-6, err_msg=name)
        ha, hb = io.read_npz(a / "history.npz"), io.read_npz(b / "history.npz")
        np.testing.assert_allclose(hb["test_cost_mean"], ha["test_cost_mean"], rtol=1e-5, atol=1e-6)
        assert not (b / "checkpoint.npz").exists() and not (b / "rounds.jsonl").exists()
