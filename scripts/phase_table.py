"""Markdown tables of where finished runs spent their time: one row per phase of each run
(``summary.json``'s ``phases``: wall seconds, tracing, lowering, XLA compilation, the rest, and
which programs were compiled), with the run's device and settings.

    python scripts/phase_table.py RUN_DIR [RUN_DIR ...] [--title TEXT] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def table(run: Path) -> list[str]:
    summary = json.loads((run / "summary.json").read_text())
    dev = summary.get("device") or {}
    cfg = summary.get("config") or {}
    phases = summary.get("phases") or {}
    lines = [
        f"**{summary['scenario']}** {summary['method']} seed {summary['seed']} ({run.name}): {dev.get('kind', '?')} ({dev.get('platform', '?')}), "
        f"K = {cfg.get('rounds')}, M = {cfg.get('substeps')}, n_x = {cfg.get('n_designs')}, n_y = {cfg.get('n_failures')}; "
        f"whole run {summary.get('wall_time_s', 0):.1f} s; overrides: {', '.join(f'{k}={v}' for k, v in (summary.get('overrides') or {}).items()) or 'none'}",
        "",
        "| phase | wall s | trace s | lower s | compile s | rest s | programs compiled (count, compile s) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, row in phases.items():
        heavy = sorted((row.get("compiled") or {}).items(), key=lambda kv: -kv[1]["compile_s"])
        shown = ", ".join(f"`{k}` {v['count']}x {v['compile_s']:.1f}" for k, v in heavy if v["compile_s"] >= 0.5)
        small = sum(v["count"] for k, v in heavy if v["compile_s"] < 0.5)
        if small:
            shown += (", " if shown else "") + f"{small} small"
        lines.append(
            f"| {name} | {row['wall_s']:.1f} | {row['trace_s']:.1f} | {row['lower_s']:.1f} | {row['compile_s']:.1f} | {row['execute_s']:.1f} | {shown or '-'} |"
        )
    walls = [round(float(w), 2) for w in _history_walls(run)]
    if walls:
        lines += ["", f"Round wall times (s; round 1 includes the round's compile): {walls}"]
    return lines + [""]


def _history_walls(run: Path) -> list[float]:
    try:
        import numpy as np

        with np.load(run / "history.npz") as h:
            return list(np.asarray(h["wall_time"], float))
    except (OSError, KeyError, ImportError):
        return []


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--title", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    lines = [f"## {args.title}", ""] if args.title else []
    for run in args.runs:
        lines += table(Path(run))
    text = "\n".join(lines)
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
