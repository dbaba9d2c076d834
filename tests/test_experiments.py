"""Experiments as a library feature: `mjx-robust matrix`, `plot` and `report` on run folders."""

import json

import numpy as np
import pytest

from mjx_robust.cli import main
from mjx_robust.experiments import collect, matrix_folder

SMALL = ["--set", "rounds=3", "--set", "substeps=3", "--set", "n_designs=4", "--set", "n_failures=4", "--set", "test_samples=16"]


def test_matrix_then_plot_then_report(tmp_path, capsys):
    runs = tmp_path / "runs"
    argv = ["matrix", "toy-gaussian", "--methods", "mala,dr", "--seeds", "0,1", "--runs", str(runs), "--stress-samples", "500", *SMALL]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "| mala | 2 |" in table and "| dr | 2 |" in table
    records = collect([runs])
    assert sorted((r.method, r.seed) for r in records) == [("dr", 0), ("dr", 1), ("mala", 0), ("mala", 1)]
    for r in records:
        assert r.stress["samples"] == 500 and "before_repair" in r.stress
        assert sum(r.stress["histogram"]["after"]) + r.stress["histogram"]["after_nonfinite"] == 500
        assert r.summary["failure_spread"] > 0  # the diversity of the failure population (claim 11)
    # a second call reruns nothing: the summaries are untouched
    stamp = {r.folder: (r.folder / "summary.json").stat().st_mtime_ns for r in records}
    assert main(argv) == 0
    assert all((f / "summary.json").stat().st_mtime_ns == t for f, t in stamp.items())

    png, hist = tmp_path / "curves.png", tmp_path / "hist.png"
    assert main(["plot", str(runs), "--out", str(png), "--histograms", str(hist)]) == 0
    for f in (png, hist):
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = tmp_path / "REPORT.md"
    assert main(["report", str(runs), "--out", str(report), "--figure", f"toy-gaussian:curves={png}"]) == 0
    text = report.read_text()
    assert "## toy-gaussian (toy-gaussian)" in text and f"![toy-gaussian:curves]({png})" in text
    for r in records:  # every run it used is listed
        assert f"`{r.folder}`" in text
    # the report's numbers are the runs' numbers
    mala0 = json.loads((matrix_folder(runs, "toy-gaussian", "mala", 0) / "summary.json").read_text())
    assert f"{mala0['final']['test_cost_mean']:.4g}" in text

    # report --plots draws each matrix's figures there and links them from the report's folder
    out = tmp_path / "rep"
    assert main(["report", str(runs), "--out", str(out / "REPORT.md"), "--plots", str(out / "figs")]) == 0
    text = (out / "REPORT.md").read_text()
    for kind in ("curves", "histograms"):
        assert f"![toy-gaussian:{kind}](figs/toy-gaussian_{kind}.png)" in text
        assert (out / "figs" / f"toy-gaussian_{kind}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # reproduce is matrix + plots + report in one call: on this finished matrix it runs nothing
    argv = ["reproduce", "toy-gaussian", "--methods", "mala,dr", "--seeds", "0,1", "--runs", str(runs), "--stress-samples", "500"]
    assert main([*argv, "--out", str(tmp_path / "re"), *SMALL]) == 0
    assert all((f / "summary.json").stat().st_mtime_ns == t for f, t in stamp.items())
    text = (tmp_path / "re" / "REPORT.md").read_text()
    assert "![toy-gaussian:curves](toy-gaussian_curves.png)" in text and (tmp_path / "re" / "toy-gaussian_histograms.png").exists()
    assert all(f"`{r.folder}`" in text for r in records)


def test_matrix_runs_in_parallel_processes_and_resumes(tmp_path):
    runs = tmp_path / "runs"
    argv = [
        "matrix",
        "toy-gaussian",
        "--methods",
        "rmh",
        "--seeds",
        "0,1",
        "--runs",
        str(runs),
        "--stress-samples",
        "0",
        "--jobs",
        "2",
        *SMALL,
    ]
    assert main(argv) == 0
    hist = [np.load(matrix_folder(runs, "toy-gaussian", "rmh", s) / "history.npz")["test_cost_mean"] for s in (0, 1)]
    assert all(h.shape == (3,) for h in hist) and not np.array_equal(hist[0], hist[1])


def test_matrix_and_report_refuse_bad_input(tmp_path, capsys):
    assert main(["matrix", "toy-gaussian", "--methods", "mala,sgd", "--runs", str(tmp_path)]) == 2
    assert "unknown methods" in capsys.readouterr().err
    assert main(["matrix", "toy-gaussian", "--seeds", "a,b", "--runs", str(tmp_path)]) == 2
    assert main(["matrix", "no-such", "--runs", str(tmp_path)]) == 2
    assert main(["report", str(tmp_path / "empty")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "no finished runs" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["--jobs=0", "--stress-samples=-1"])
def test_matrix_rejects_bad_numbers(tmp_path, bad):
    assert main(["matrix", "toy-gaussian", "--runs", str(tmp_path), bad]) == 2


def test_matrix_and_reproduce_stress_test_each_run_at_its_own_size(tmp_path, capsys):
    # no --stress-samples: the run's stress_samples (here set to 48), not the 100,000 of a scenario that says nothing
    runs = tmp_path / "runs"
    argv = ["matrix", "toy-gaussian", "--methods", "mala", "--seeds", "0", "--runs", str(runs), *SMALL, "--set", "stress_samples=48"]
    assert main(argv) == 0
    stress = matrix_folder(runs, "toy-gaussian", "mala", 0) / "stress_test.json"
    assert json.loads(stress.read_text())["samples"] == 48
    stamp = stress.stat().st_mtime_ns
    # reproduce resolves it the same way: the stress test of that size is already there, nothing is redone
    assert (
        main(
            [
                "reproduce",
                "toy-gaussian",
                "--methods",
                "mala",
                "--seeds",
                "0",
                "--runs",
                str(runs),
                "--out",
                str(tmp_path / "re"),
                *SMALL,
                "--set",
                "stress_samples=48",
            ]
        )
        == 0
    )
    assert stress.stat().st_mtime_ns == stamp
