"""Helpers of ``scripts/gpu_targets.sh``: the scenarios' smoke settings, and the summary.

    python scripts/gpu_targets.py smoke-sets SCENARIO
    python scripts/gpu_targets.py summary WORK --out DIR [--total-s S] [--smoke 0|1] [--rows "push f16 ..."]
        [--stress-scenarios "..."] [--deadline-s S]

``summary`` reads what the script left in WORK (``timings.jsonl``, one line per part; the run
folders under ``runs/``; ``bench/bench_push_*.json`` and ``bench/bench_round.json``;
``device.txt``; ``logs/``) and writes ``DIR/summary.json`` (``device``, ``smoke``, ``checks``:
one entry per GPU target with ``target``, ``limit_s``, ``measured_s``, ``status`` and
``card``, the card that measured it) and ``DIR/README.md`` (the same as a table). A row that did
not run is listed with the reason, never filled in.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
from pathlib import Path
from typing import Any

import numpy as np

PUSH_LIMIT_S = 180.0
F16_LIMIT_S = 60.0
ROUND_LIMIT_S = 0.1
STRESS_LIMIT_S = 5.0
FORWARD_STEPS_PER_S = 1e6  # push forward throughput target at B=4096
FORWARD_BATCH = 4096


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def smoke_sets(name: str) -> str:
    """``--set key=value ...`` of the scenario's tiny settings (its ``smoke``; ``method`` left out)."""
    from mjx_robust.scenarios import spec

    smoke = dict(spec(name).smoke)
    smoke.pop("method", None)
    return " ".join(f"--set {k}={v}" for k, v in smoke.items())


# --- reading the parts -------------------------------------------------------------------------


def _last_line(log: Path) -> str:
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return lines[-1][:240] if lines else "empty log"


def _card(device: Any, fallback: str) -> str:
    if isinstance(device, dict) and device.get("kind"):
        n = device.get("devices_used") or device.get("count")
        return f"{device['kind']} ({device.get('platform', '?')}{f' x{n}' if n and n != 1 else ''})"
    return fallback


def _rounds(folder: Path) -> dict[str, Any]:
    """Per-round wall times of a run folder: history.npz when it finished, else its round log."""
    walls: list[float] = []
    if (folder / "history.npz").exists():
        with np.load(folder / "history.npz") as h:
            if "wall_time" in h:
                walls = [float(v) for v in np.asarray(h["wall_time"], float)]
    elif (folder / "rounds.jsonl").exists():
        for line in (folder / "rounds.jsonl").read_text(errors="replace").splitlines():
            try:
                walls.append(float(json.loads(line)["row"]["wall_time"]))
            except (ValueError, KeyError, TypeError):
                break  # a torn last line
    run = _load(folder / "run.json") or {}
    summary = _load(folder / "summary.json") or {}
    cfg = summary.get("config") or run.get("config") or {}
    out: dict[str, Any] = {"rounds_done": len(walls), "rounds": cfg.get("rounds")}
    if walls:
        out["first_round_s"] = round(walls[0], 2)
        if len(walls) > 1:
            out["later_rounds_median_s"] = round(float(np.median(walls[1:])), 3)
    if summary:
        out["run_wall_time_s"] = summary.get("wall_time_s")
        out["main_wall_time_s"] = summary.get("main_wall_time_s")
    return out


class Parts:
    def __init__(self, work: Path, rows: set[str], deadline_s: float | None):
        self.work = work
        self.rows = rows
        self.deadline_s = deadline_s
        self.timings: list[dict] = []
        if (work / "timings.jsonl").exists():
            self.timings = [json.loads(line) for line in (work / "timings.jsonl").read_text().splitlines() if line.strip()]
        self.by_name = {t["name"]: t for t in self.timings}
        device = work / "device.txt"
        self.machine = device.read_text().strip() if device.exists() else "unknown"

    def status(self, name: str, row: str, ok: bool | None, detail: str = "") -> str:
        """``met`` / ``not met (...)`` / why it was not measured."""
        t = self.by_name.get(name)
        if row not in self.rows:
            return "not measured (row not selected: ROWS)"
        if t is None:
            return "not measured (the part never started: an earlier part of its lane used the time)"
        if "skipped" in t:
            return f"not measured ({t['skipped']})"
        extra = f"; {detail}" if detail else ""
        if t.get("timed_out"):
            return f"not met (stopped by its timeout at {t['timeout_s']} s{extra})"
        if t["rc"] != 0:
            return f"not met (exit {t['rc']}: {_last_line(self.work / 'logs' / f'{name}.log')})"
        if ok is None:
            return f"measured{extra}"
        return ("met" if ok else "not met") + (f" ({detail})" if detail else "")

    def wall(self, name: str) -> float | None:
        t = self.by_name.get(name)
        return None if t is None else t.get("wall_s")


# --- the checks ----------------------------------------------------------------------------------


def _run_check(parts: Parts, name: str, row: str, folder: str, target: str, limit: float) -> dict:
    run_dir = parts.work / "runs" / folder
    info = _rounds(run_dir) if run_dir.exists() else {}
    wall = parts.wall(name)
    done = ""
    if info.get("rounds_done") is not None and run_dir.exists():
        done = f"{info['rounds_done']} of {info.get('rounds')} rounds done"
        if "first_round_s" in info:
            done += f", first round {info['first_round_s']} s"
        if "later_rounds_median_s" in info:
            done += f", later rounds median {info['later_rounds_median_s']} s"
    finished = (run_dir / "summary.json").exists()
    status = parts.status(name, row, None if wall is None else (finished and wall <= limit), done if not finished else "")
    summary = _load(run_dir / "summary.json") or {}
    card = _card(summary.get("device"), parts.machine + " (nvidia-smi; the run wrote no device record)")
    phases = {
        k: {f: v.get(f) for f in ("wall_s", "trace_s", "lower_s", "compile_s", "execute_s", "compiles", "cache_hits")}
        for k, v in (summary.get("phases") or {}).items()
    }
    return {"target": target, "limit_s": limit, "measured_s": wall, "status": status, "card": card, **info, "phases": phases or None}


def _round_check(parts: Parts) -> dict:
    doc = _load(parts.work / "bench" / "bench_round.json") or {}
    rows = doc.get("rows", [])
    by_size = {str(r["n_failures"]): round(r["round_s"], 4) for r in rows}
    compile_s = {str(r["n_failures"]): round(r["compile_s"], 2) for r in rows}
    smallest = min(rows, key=lambda r: r["n_failures"]) if rows else None
    scenario = doc.get("scenario", "search-6v10")
    measured = None if smallest is None else round(smallest["round_s"], 4)
    name = "round_search"
    t = parts.by_name.get(name)
    if t is not None and t.get("timed_out") and rows:  # stopped, but with sizes measured
        status = f"{'met' if measured <= ROUND_LIMIT_S else 'not met'} (stopped by its timeout after n_y = {', '.join(by_size)})"
    else:
        status = parts.status(name, "round", None if measured is None else measured <= ROUND_LIMIT_S)
        if measured is None and status.startswith("met"):
            status = "not met (no size measured)"
    return {
        "target": f"{scenario} round (scripts/bench_round.py --mode failures), n_x = 10, paper size n_y = {smallest['n_failures'] if smallest else 10}",
        "limit_s": ROUND_LIMIT_S,
        "measured_s": measured,
        "status": status,
        "card": _card(doc.get("device"), parts.machine),
        "round_s_by_n_y": by_size,
        "compile_s_by_n_y": compile_s,
    }


def _bench_checks(parts: Parts) -> list[dict]:
    docs = sorted((parts.work / "bench").glob("bench_push_*.json"))
    doc = _load(docs[0]) if docs else None
    doc = doc or {}
    rows = doc.get("rows", [])
    card = _card(doc.get("device"), parts.machine)
    argv = shlex.split(doc.get("command", ""))

    def arg(flag: str, default: str) -> str:
        return argv[argv.index(flag) + 1] if flag in argv and argv.index(flag) + 1 < len(argv) else default

    sizes = [int(s) for s in arg("--sizes", "").split(",") if s]
    forward_batch = max(sizes) if sizes else FORWARD_BATCH
    steps = doc.get("steps_per_episode") or 0
    fwd = next((r for r in rows if r["backend"] == "mjx" and r["mode"] == "forward" and r["batch"] == forward_batch), None)
    limit_fwd = round(forward_batch * steps / FORWARD_STEPS_PER_S, 8) if steps else None
    measured = None if fwd is None else round(fwd["seconds"], 4)
    if fwd is not None:
        status = ("met" if fwd["steps_per_s"] >= FORWARD_STEPS_PER_S else "not met") + f" ({fwd['steps_per_s']:.4g} steps/s)"
    else:
        status = parts.status("bench_push", "bench", False, f"no forward row at B={forward_batch}")
    checks = [
        {
            "target": f"MJX push episode throughput, forward B={forward_batch} >= 1e6 steps/s (limit: the call time at 1e6 steps/s)",
            "limit_s": limit_fwd,
            "measured_s": measured,
            "status": status,
            "card": card,
            "forward_steps_per_s_by_batch": {
                str(r["batch"]): round(r["steps_per_s"]) for r in rows if r["backend"] == "mjx" and r["mode"] == "forward"
            },
        }
    ]
    grad_modes = [m for m in arg("--modes", "forward,grad_design,grad_all").split(",") if m.startswith("grad")]
    grad_sizes = [int(s) for s in arg("--grad-sizes", arg("--sizes", "")).split(",") if s]
    have = {(r["mode"], r["batch"]): r for r in rows if r["backend"] == "mjx"}
    missing = [f"{m} B={b}" for m in grad_modes for b in grad_sizes if (m, b) not in have]
    got = {f"{m} B={b}": round(have[(m, b)]["steps_per_s"]) for m in grad_modes for b in grad_sizes if (m, b) in have}
    first = {f"{m} B={b}": round(have[(m, b)]["first_call_s"], 1) for m in grad_modes for b in grad_sizes if (m, b) in have}
    wall = parts.wall("bench_push")
    t = parts.by_name.get("bench_push")
    if not docs or not grad_modes:
        gstatus = parts.status("bench_push", "bench", False, "no gradient rows")
    elif missing:
        why = "stopped by its timeout" if t is not None and t.get("timed_out") else "skipped by its --budget-s or failed"
        gstatus = f"not met (missing: {', '.join(missing)}: {why})"
    else:
        gstatus = "met"
    checks.append(
        {
            "target": f"push gradient rows ({', '.join(grad_modes) or 'none'}) at B={', '.join(map(str, grad_sizes))} (limit: the part's timeout)",
            "limit_s": None if t is None else t.get("timeout_s"),
            "measured_s": wall,
            "status": gstatus,
            "card": card,
            "steps_per_s": got,
            "first_call_s": first,
        }
    )
    cpu_rows = [r for r in rows if r["backend"] == "mujoco_cpu"]
    episodes = arg("--cpu-episodes", "?")
    cstatus = "met" if len(cpu_rows) == 4 else parts.status("bench_push", "bench", False, f"{len(cpu_rows)} of 4 CPU MuJoCo rows")
    checks.append(
        {
            "target": f"scripts/bench_push.py --cpu-episodes {episodes} runs (CPU MuJoCo rows; limit: the part's timeout)",
            "limit_s": None if t is None else t.get("timeout_s"),
            "measured_s": round(sum(r["seconds"] for r in cpu_rows), 3) if cpu_rows else None,
            "status": cstatus,
            "card": f"host CPU, one core ({doc.get('device', {}).get('host', '?')})" if cpu_rows else card,
            "steps_per_s": {r["mode"]: round(r["steps_per_s"]) for r in cpu_rows},
        }
    )
    return checks


def _stress_checks(parts: Parts, scenario: str, folder: str) -> list[dict]:
    name = f"stress_{scenario}"
    st = _load(parts.work / "runs" / folder / "stress_test.json") or {}
    t = parts.by_name.get(name)
    inner = st.get("wall_time_s")
    fm = st.get("failure_modes") or {}
    samples = st.get("samples")
    status = parts.status(name, "stress", None if inner is None else inner <= STRESS_LIMIT_S)
    checks = [
        {
            "target": f"{scenario} stress test{f', {samples} samples' if samples else ''} (design and initial design), in-process",
            "limit_s": STRESS_LIMIT_S,
            "measured_s": None if inner is None else round(inner, 3),
            "status": status,
            "card": _card(st.get("device"), parts.machine),
            "modes_s": fm.get("wall_time_s"),
            "modes": fm.get("summary") or fm.get("why"),
            "modes_computed_on": fm.get("computed_on"),
            "process_wall_s": parts.wall(name),
        }
    ]
    if scenario.startswith("formation"):
        if "stress" not in parts.rows or t is None or "skipped" in t:
            crash = parts.status(name, "stress", None)
        elif t.get("timed_out"):
            crash = f"not met (stopped by its timeout at {t['timeout_s']} s)"
        elif t["rc"] == 0:
            crash = "met (exit 0)"
        else:
            log = parts.work / "logs" / f"{name}.log"
            lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()] if log.exists() else []
            one = t["rc"] == 2 and len(lines) == 1
            crash = f"{'met' if one else 'not met'} (exit {t['rc']}, {len(lines)} line(s): {_last_line(log)})"
        checks.append(
            {
                "target": f"{scenario} stress test{f' at {samples} samples' if samples else ''}: no crash (exit 0, or exit 2 with one line; limit: its timeout)",
                "limit_s": None if t is None else t.get("timeout_s"),
                "measured_s": parts.wall(name),
                "status": crash,
                "card": _card(st.get("device"), parts.machine),
            }
        )
    return checks


def _stress_bench_checks(parts: Parts, scenarios: list[str]) -> list[dict]:
    """One check per scenario of scripts/bench_stress.py (cold: compile included; warm: the same call again)."""
    doc = _load(parts.work / "bench" / "bench_stress.json") or {}
    rows = {r["scenario"]: r for r in doc.get("rows", [])}
    card = _card(doc.get("device"), parts.machine)
    t = parts.by_name.get("stress_bench")
    out = []
    for scenario in scenarios:
        r = rows.get(scenario)
        target = f"{scenario} stress test, design and initial design on the same fresh samples, in-process (scripts/bench_stress.py; cold)"
        if r is None:
            why = "stopped by its timeout before this scenario" if t is not None and t.get("timed_out") else "no row"
            status = parts.status("stress_bench", "stress", None) if t is None or "skipped" in t else f"not measured ({why})"
            out.append({"target": target, "limit_s": STRESS_LIMIT_S, "measured_s": None, "status": status, "card": card})
            continue
        if "error" in r:
            out.append({"target": target, "limit_s": STRESS_LIMIT_S, "measured_s": None, "status": f"not met ({r['error']})", "card": card})
            continue
        ok = r["cold_s"] <= STRESS_LIMIT_S
        status = ("met" if ok else "not met") + f" ({r['samples']} samples; warm {r['warm_s']} s, compiling {r['compile_s']} s)"
        extra = {
            k: r.get(k)
            for k in ("samples", "batch", "warm_s", "compile_s", "compiles_cold", "compiles_warm", "warm_samples_per_s", "failure_rate")
        }
        out.append({"target": target, "limit_s": STRESS_LIMIT_S, "measured_s": r["cold_s"], "status": status, "card": card, **extra})
    return out


def _batch_check(parts: Parts, scenario: str, seeds: str) -> dict:
    """16 runs in one batch against one run alone: at most twice its time ("little more than one")."""
    n = len([s for s in seeds.split(",") if s])
    one, many = parts.wall("batch_one"), parts.wall("batch_many")
    limit = None if one is None else round(2 * one, 2)
    agree = None
    a = _load(parts.work / "matrix_one" / scenario / "mala-s0" / "summary.json") or {}
    b = _load(parts.work / "matrix_batch" / scenario / "mala-s0" / "summary.json") or {}
    if a.get("final") and b.get("final"):
        fa, fb = a["final"]["test_cost_mean"], b["final"]["test_cost_mean"]
        agree = abs(fa - fb) <= 1e-4 * max(1.0, abs(fa))
    ok = None if one is None or many is None else many <= 2 * one
    detail = "" if agree is None else ("seed 0 agrees with the run alone" if agree else "seed 0 DIFFERS from the run alone")
    status = parts.status("batch_many", "batch", ok, detail)
    if parts.by_name.get("batch_one", {}).get("rc", 0) != 0:
        status = "not met (the single run failed: " + parts.status("batch_one", "batch", None) + ")"
    return {
        "target": f"matrix {scenario} --methods mala --batch, {n} seeds, whole process (limit: twice one seed alone)",
        "limit_s": limit,
        "measured_s": many,
        "status": status,
        "card": _card(b.get("device"), parts.machine),
        "one_seed_s": one,
        "seed0_test_cost_mean": [a.get("final", {}).get("test_cost_mean"), b.get("final", {}).get("test_cost_mean")],
    }


def summary(args) -> int:
    work, out = Path(args.work), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = set(args.rows.split())
    parts = Parts(work, rows, args.deadline_s)
    checks = [
        _run_check(
            parts,
            "push_mala",
            "push",
            "push-franka-mala-s0",
            "push-franka MALA, paper size, whole process (mjx-robust run push-franka --method mala --seed 0 --no-record)",
            PUSH_LIMIT_S,
        ),
        _run_check(
            parts,
            "f16_mala",
            "f16",
            "f16-gcas-mala-s0",
            "f16-gcas MALA, K=100, whole process (mjx-robust run f16-gcas --method mala --seed 0 --no-record)",
            F16_LIMIT_S,
        ),
        _run_check(
            parts,
            "push_mala_cached",
            "push",
            "push-franka-mala-s1",
            "push-franka MALA seed 1, whole process, a second process with the first's persistent compilation cache",
            PUSH_LIMIT_S,
        ),
        _run_check(
            parts,
            "f16_mala_cached",
            "f16",
            "f16-gcas-mala-s1",
            "f16-gcas MALA seed 1, whole process, a second process with the first's persistent compilation cache",
            F16_LIMIT_S,
        ),
        *_stress_bench_checks(parts, args.stress_scenarios.split()),
        _round_check(parts),
        *_bench_checks(parts),
    ]
    if "stress_push-franka" in parts.by_name:
        checks += _stress_checks(parts, "push-franka", "push-franka-mala-s0")
    if "batch" in rows:
        checks.append(_batch_check(parts, args.batch_scenario, args.batch_seeds))
    for c in checks:  # a card only where something was measured
        if c.get("measured_s") is None and c["status"].startswith("not measured"):
            c["card"] = None
    if args.smoke == "1":
        for c in checks:
            c["target"] = "SMOKE (tiny sizes, not the target): " + c["target"]
    doc = {
        "device": parts.machine,
        "smoke": args.smoke == "1",
        "total_wall_s": args.total_s,
        "deadline_s": args.deadline_s,
        "rows": sorted(rows),
        "lanes": args.lanes == "1",
        "checks": checks,
        "timings": parts.timings,
    }
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, out / "summary.json")
    (out / "README.md").write_text(_markdown(doc))
    print(_markdown(doc))
    return 0


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    text = f"{value:.4g}" if isinstance(value, float) else str(value)
    return re.sub(r"\s+", " ", text).replace("|", "\\|")


def _markdown(doc: dict) -> str:
    lines = [
        "# GPU targets (scripts/gpu_targets.sh)",
        "",
        f"Machine: **{doc['device']}**; smoke: {doc['smoke']}; measured in {doc['total_wall_s']} s (deadline {doc['deadline_s']} s);",
        f"rows: {', '.join(doc['rows'])}. "
        + (
            "The lanes ran at the same time on the one GPU, so each figure includes the load of the others."
            if doc["lanes"]
            else "The parts ran one after another, each alone on the GPU."
        ),
        "Every figure is from summary.json, which lists each part's command, exit code and time.",
        "",
        "| target | card | limit s | measured s | status |",
        "|---|---|---:|---:|---|",
    ]
    for c in doc["checks"]:
        lines.append(
            f"| {_cell(c['target'])} | {_cell(c.get('card'))} | {_cell(c['limit_s'])} | {_cell(c.get('measured_s'))} | {_cell(c['status'])} |"
        )
    lines += ["", "## Details", ""]
    for c in doc["checks"]:
        extra = {k: v for k, v in c.items() if k not in ("target", "limit_s", "measured_s", "status", "card") and v not in (None, {}, [])}
        if extra:
            lines.append(f"- {c['target']}: {json.dumps(extra, default=str)}")
    lines += ["", "## Parts", "", "| part | exit | wall s | timed out | timeout s | start s |", "|---|---:|---:|---|---:|---:|"]
    for t in doc["timings"]:
        if "skipped" in t:
            lines.append(f"| {t['name']} | - | - | skipped: {t['skipped']} | - | {t.get('t_start_s')} |")
        else:
            lines.append(f"| {t['name']} | {t['rc']} | {t['wall_s']} | {t['timed_out']} | {t['timeout_s']} | {t['t_start_s']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("smoke-sets")
    p.add_argument("scenario")
    p = sub.add_parser("summary")
    p.add_argument("work")
    p.add_argument("--out", required=True)
    p.add_argument("--total-s", type=float, default=None)
    p.add_argument("--smoke", default="0")
    p.add_argument("--rows", default="push f16 round bench stress")
    p.add_argument("--stress-scenarios", default="")
    p.add_argument("--deadline-s", type=float, default=None)
    p.add_argument("--batch-scenario", default="search-6v10")
    p.add_argument("--batch-seeds", default="0")
    p.add_argument("--lanes", default="0")
    args = ap.parse_args(argv)
    if args.command == "smoke-sets":
        print(smoke_sets(args.scenario))
        return 0
    return summary(args)


if __name__ == "__main__":
    raise SystemExit(main())
