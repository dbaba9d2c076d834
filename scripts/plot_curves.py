#!/usr/bin/env python
"""Test-cost curves over rounds, mean and min/max band over seeds (like the paper's Figure 4).

    python scripts/plot_curves.py SCENARIO [--methods mala,rmh] [--target COST] [--tag NAME]
        [--runs runs] [--metric test_cost_mean] [--out benchmarks/SCENARIO_curves.png]

Reads ``runs/SCENARIO[-TAG]/METHOD-sSEED/history.npz`` (run them with run_matrix.py),
draws one line per method (mean over seeds) with the min/max band, and prints, for each
method and seed, the first round at which the metric is at or below ``--target``. Writes
the PNG and a JSON of the curves next to it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_robust import xla_cpu  # noqa: E402

xla_cpu.apply()  # CPU work-arounds before JAX starts (mjx_robust/xla_cpu.py)

from mjx_robust import results as io  # noqa: E402

COLOURS = {"mala": "tab:orange", "rmh": "tab:blue", "gd": "tab:green", "dr": "tab:gray"}


def first_round_below(rounds, values, target):
    hit = np.nonzero(values <= target)[0]
    return int(rounds[hit[0]]) if hit.size else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--methods", default="mala,rmh")
    ap.add_argument("--target", type=float, default=None, help="report the round at which each run reaches this cost")
    ap.add_argument("--tag", default="")
    ap.add_argument("--runs", default=str(ROOT / "runs"))
    ap.add_argument("--metric", default="test_cost_mean")
    ap.add_argument("--out", default=None)
    ap.add_argument("--logy", action="store_true")
    ap.add_argument("--checkpoints", action="store_true", help="also read the history of unfinished runs from their checkpoints")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = args.scenario + (f"-{args.tag}" if args.tag else "")
    out = Path(args.out) if args.out else ROOT / "benchmarks" / f"{name}_curves.png"
    base = Path(args.runs) / name
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=150)
    report = {"scenario": args.scenario, "metric": args.metric, "target": args.target, "methods": {}}
    for method in [m for m in args.methods.split(",") if m]:
        folders = sorted(base.glob(f"{method}-s*"))
        curves, seeds = [], []
        for folder in folders:
            hist_path = folder / "history.npz"
            if hist_path.exists():
                hist = io.read_npz(hist_path)
            elif args.checkpoints and (folder / "checkpoint.npz").exists():
                # a run stopped after its main rounds (e.g. in the "before repair" phase): the
                # checkpoint holds the main rounds' history
                ck = io.read_npz(folder / "checkpoint.npz")
                hist = {k.split("/", 1)[1]: v for k, v in ck.items() if k.startswith("history/")}
                print(f"{folder}: history from its checkpoint ({int(ck['next_round'])} rounds)")
            else:
                continue
            curves.append(hist[args.metric])
            seeds.append(int(folder.name.split("-s")[-1]))
            rounds = hist["round"]
        if not curves:
            print(f"{method}: no finished runs under {base}")
            continue
        length = min(len(c) for c in curves)
        arr = np.stack([c[:length] for c in curves])
        rounds = rounds[:length]
        mean, lo, hi = arr.mean(0), arr.min(0), arr.max(0)
        colour = COLOURS.get(method)
        ax.plot(rounds, mean, label=f"{method.upper()} ({len(curves)} seeds)", color=colour)
        ax.fill_between(rounds, lo, hi, alpha=0.25, color=colour, linewidth=0)
        entry = {
            "seeds": seeds,
            "rounds": rounds.tolist(),
            "mean": mean.tolist(),
            "min": lo.tolist(),
            "max": hi.tolist(),
            "final_mean": float(mean[-1]),
        }
        if args.target is not None:
            per_seed = {s: first_round_below(rounds, c[:length], args.target) for s, c in zip(seeds, curves)}
            entry["round_reaching_target"] = per_seed
            entry["round_mean_curve_reaches_target"] = first_round_below(rounds, mean, args.target)
            print(
                f"{method}: mean curve reaches {args.metric} <= {args.target:g} at round "
                f"{entry['round_mean_curve_reaches_target']}; per seed {per_seed}; final mean {mean[-1]:.4g}"
            )
        else:
            print(f"{method}: final mean {mean[-1]:.4g} (min {lo[-1]:.4g}, max {hi[-1]:.4g}) over {len(curves)} seeds")
        report["methods"][method] = entry
    if args.target is not None:
        ax.axhline(args.target, color="k", lw=0.8, ls=":", label=f"target {args.target:g}")
    ax.set_xlabel("round")
    ax.set_ylabel(args.metric.replace("_", " "))
    if args.logy:
        ax.set_yscale("log")
    ax.set_title(name, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp)
    tmp.replace(out)
    io.write_json(out.with_suffix(".json"), report)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
