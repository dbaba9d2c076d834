"""Gather the outputs of ``scripts/gpu_push.sh`` into ``SUMMARY.md`` and ``summary.json``.

    python scripts/push_gpu_summary.py OUT [--total-s S] [--smoke 0|1]

Reads ``OUT/timings.jsonl`` (one line per part), the run folders under ``OUT/runs`` (their
``summary.json``, ``history.npz``, ``validation.json``, ``stress_test.json``), ``OUT/bench/*.json``
(``scripts/bench_push.py``) and ``OUT/device.txt``; checks the figures against the push-franka targets.
Missing parts are listed as missing, never filled in.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

TARGETS = {
    "push_run_mala": ("push-franka MALA paper size, whole run", 180.0),
    "push_run_dr": ("push-franka DR paper size, whole run", 180.0),
    "push_run_mala_hostcall": ("push-franka MALA paper size, episode as one host call (physics_call=host)", 180.0),
    "f16_full_run": ("f16-gcas full run (K=100, M=5, n=10)", 60.0),
}


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _run_info(folder: Path) -> dict:
    info: dict = {"folder": folder.name}
    s = _load(folder / "summary.json")
    if s is None:
        info["missing"] = "no summary.json (the run did not finish)"
        return info
    cfg = s.get("config", {})
    info.update(
        {
            "method": s.get("method"),
            "K_M_nx_ny": [cfg.get("rounds"), cfg.get("substeps"), cfg.get("n_designs"), cfg.get("n_failures")],
            "wall_time_s": s.get("wall_time_s"),
            "final": s.get("final"),
            "device": s.get("device"),
        }
    )
    hist = folder / "history.npz"
    if hist.exists():
        with np.load(hist) as h:
            if "wall_time" in h:
                w = np.asarray(h["wall_time"], float)
                info["round_wall_s"] = [round(float(v), 2) for v in w]
                info["first_round_s"] = round(float(w[0]), 2) if w.size else None
                info["later_rounds_median_s"] = round(float(np.median(w[1:])), 3) if w.size > 1 else None
            for k in ("test_failure_rate", "test_cost_mean", "design_accept", "failure_accept"):
                if k in h:
                    info[k] = [round(float(v), 4) for v in np.asarray(h[k])]
    v = _load(folder / "validation.json")
    if v is not None:
        info["validation"] = {k: v.get(k) for k in ("samples", "cpu_seconds", "mjx_seconds", "cpu_mjx_settings_seconds", "cpu_workers")}
        for part in ("initial", "repaired"):
            if part in v:
                p = v[part]
                info["validation"][part] = {
                    "cpu": {k: p["cpu"].get(k) for k in ("failure_rate", "failure_rate_ci95", "clear_rate", "tipped_rate", "stuck_rate")},
                    "mjx": {k: p["mjx"].get(k) for k in ("failure_rate", "clear_rate", "tipped_rate", "stuck_rate")},
                    "class_agreement": p.get("class_agreement"),
                    "class_agreement_per_class": p.get("class_agreement_per_class"),
                }
    st = _load(folder / "stress_test.json")
    if st is not None:
        info["stress_test"] = {"samples": st.get("samples"), "wall_time_s": st.get("wall_time_s"), "device": st.get("device")}
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--total-s", type=float, default=None)
    ap.add_argument("--smoke", default="0")
    args = ap.parse_args(argv)
    out = Path(args.out)
    timings = []
    if (out / "timings.jsonl").exists():
        timings = [json.loads(line) for line in (out / "timings.jsonl").read_text().splitlines() if line.strip()]
    by_name = {t["name"]: t for t in timings}
    device = (out / "device.txt").read_text().strip() if (out / "device.txt").exists() else "unknown"
    runs = {d.name: _run_info(d) for d in sorted((out / "runs").glob("*")) if d.is_dir()}
    bench = {p.name: _load(p) for p in sorted((out / "bench").glob("*.json"))}
    checks = []
    for name, (what, limit) in TARGETS.items():
        t = by_name.get(name)
        if t is None or "wall_s" not in t:
            checks.append({"target": what, "limit_s": limit, "status": "missing"})
            continue
        ok = t["rc"] == 0 and t["wall_s"] <= limit
        status = "met" if ok else ("not met (stopped by its timeout)" if t.get("timed_out") else f"not met (rc {t['rc']})")
        checks.append({"target": what, "limit_s": limit, "measured_s": t["wall_s"], "rc": t["rc"], "status": status})
    for name, t in by_name.items():
        if name.startswith("stress_") and "wall_s" in t:
            run = runs.get(name[len("stress_") :] + ("-mala-s0" if name == "stress_f16-gcas" else "-small"), {})
            inner = run.get("stress_test", {}).get("wall_time_s")
            checks.append(
                {
                    "target": f"{name[7:]} 1e5-sample stress test (design and initial design), in-process time",
                    "limit_s": 5.0,
                    "measured_s": inner,
                    "process_wall_s": t["wall_s"],
                    "status": "missing" if inner is None else ("met" if inner <= 5.0 else "not met"),
                }
            )
    doc = {
        "device": device,
        "smoke": args.smoke == "1",
        "total_wall_s": args.total_s,
        "lanes": "push runs+bench (GPU), CPU validation, pure-JAX runs+stress tests ran concurrently",
        "checks": checks,
        "timings": timings,
        "runs": runs,
        "bench": bench,
    }
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, out / "summary.json")

    lines = [
        "# gpu_push.sh results",
        "",
        f"Device: **{device}**; smoke: {doc['smoke']}; total wall {args.total_s} s. Three lanes ran at the same time",
        "(push on the GPU, CPU MuJoCo validation on the host's cores, pure-JAX scenarios on the GPU), so each",
        "timing includes any slowdown from the others.",
        "",
        "## Targets",
        "",
        "| target | limit s | measured s | status |",
        "|---|---:|---:|---|",
    ]
    for c in checks:
        lines.append(f"| {c['target']} | {c['limit_s']} | {c.get('measured_s', '-')} | {c['status']} |")
    lines += ["", "## Parts (timings.jsonl)", "", "| part | rc | wall s | timed out | start s |", "|---|---:|---:|---|---:|"]
    for t in timings:
        if "skipped" in t:
            lines.append(f"| {t['name']} | - | - | skipped: {t['skipped']} | {t.get('t_start_s')} |")
        else:
            lines.append(f"| {t['name']} | {t['rc']} | {t['wall_s']} | {t['timed_out']} | {t['t_start_s']} |")
    lines += ["", "## Runs", ""]
    for name, r in runs.items():
        lines.append(f"- **{name}**: {json.dumps({k: v for k, v in r.items() if k != 'folder'}, default=str)}")
    lines += ["", "## bench_push rows", ""]
    for name, b in bench.items():
        if not b:
            continue
        lines += [
            f"{name} (device {b.get('device')})",
            "",
            "| back end | mode | batch | steps/s | s/call | first call s |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for row in b.get("rows", []):
            lines.append(
                f"| {row.get('backend')} | {row.get('mode')} | {row.get('batch', '')} | {row.get('steps_per_s', '')} | "
                f"{row.get('seconds', '')} | {row.get('first_call_s', '')} |"
            )
        lines.append("")
    (out / "SUMMARY.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:40]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
