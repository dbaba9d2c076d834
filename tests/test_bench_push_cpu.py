"""scripts/bench_push.py --cpu-episodes N: the CPU MuJoCo rows (they once crashed with
``TypeError: 'PushParams' object is not subscriptable``), on one episode and no MJX row."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_push.py"


def test_cpu_episode_rows_at_both_settings(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_push", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--cpu-episodes", "1", "--modes", "", "--sizes", "1", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench_push_cpu.json").read_text())
    rows = {r["mode"]: r for r in report["rows"]}
    assert set(rows) == {
        f"{kind}_{label}" for kind in ("episode_python_controller", "mj_step_only") for label in ("mjx_settings", "accurate_settings")
    }
    # the accurate settings are validation's (PushParams.cpu: 2 ms steps), the others the scene's (MJX's 10 ms)
    assert rows["episode_python_controller_accurate_settings"]["timestep"] == 0.002
    assert rows["episode_python_controller_mjx_settings"]["timestep"] == report["timestep"]
    episode_s = report["steps_per_episode"] * report["timestep"]
    for label in ("mjx_settings", "accurate_settings"):
        row = rows[f"episode_python_controller_{label}"]
        assert row["steps"] == round(episode_s / row["timestep"]) and row["steps_per_s"] > 0
