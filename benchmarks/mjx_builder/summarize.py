"""Print the builder benchmark's tables from run folders (validation.json, estimate.json, stress_test.json).

usage: python benchmarks/mjx_builder/summarize.py RUN_DIR [RUN_DIR ...]
       python benchmarks/mjx_builder/summarize.py --agreement AGREEMENT.json [...]   (agreement.py's files)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def interval(lo_hi) -> str:
    lo, hi = lo_hi
    return f"[{100 * lo:.1f}, {100 * hi:.1f}] %"


def main(dirs: list[str]) -> None:
    agree = ["| run | design | class | CPU count | MJX count | P(MJX c \\| CPU c) | P(CPU c \\| MJX c) |", "|---|---|---|---|---|---|---|"]
    rates = [
        "| run | design | CPU MuJoCo failure rate (95 %) | MJX failure rate (95 %) | class agreement | cost abs diff median / max |",
        "|---|---|---|---|---|---|",
    ]
    est = ["| run | mc estimate of P(failure), repaired design | 95 % interval | simulator calls |", "|---|---|---|---|"]
    for d in dirs:
        d = Path(d)
        name = d.name
        val = json.loads((d / "validation.json").read_text())
        for design in ("initial", "repaired"):
            row = val[design]
            for cls, c in row["class_agreement_per_class"].items():
                g1 = "n/a" if c["given_cpu"] is None else pct(c["given_cpu"])
                g2 = "n/a" if c["given_mjx"] is None else pct(c["given_mjx"])
                agree.append(f"| {name} | {design} | {cls} | {c['cpu_count']} | {c['mjx_count']} | {g1} | {g2} |")
            cd = row["cost_abs_diff"]
            rates.append(
                f"| {name} | {design} | {pct(row['cpu']['failure_rate'])} {interval(row['cpu']['failure_rate_ci95'])} | "
                f"{pct(row['mjx']['failure_rate'])} {interval(row['mjx']['failure_rate_ci95'])} | {pct(row['class_agreement'])} | "
                f"{cd['median']:.2g} / {cd['max']:.2g} |"
            )
        e = d / "estimate.json"
        if e.exists():
            r = json.loads(e.read_text())
            est.append(f"| {name} | {r['p']:.4f} | [{r['interval'][0]:.4f}, {r['interval'][1]:.4f}] | {r['simulator_calls']} |")
    print("\n".join(rates), "\n", "\n".join(agree), "\n", "\n".join(est), sep="\n")


def agreement(files: list[str]) -> None:
    """The per-class table of agreement.py's reports; a class with at least 50 CPU episodes is held to >= 95 %."""
    rates = [
        "| scene | design | episodes | CPU MuJoCo failure rate (95 %) | MJX failure rate (95 %) | class agreement | cost abs diff median / q90 / max | wall time |",
        "|---|---|---|---|---|---|---|---|",
    ]
    agree = [
        "| scene | design | class | CPU count | MJX count | P(MJX c \\| CPU c) | P(CPU c \\| MJX c) | >= 95 % (classes with >= 50) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in files:
        r = json.loads(Path(f).read_text())
        for design in r["designs"]:
            row = r[design]
            cd = row["cost_abs_diff"]
            rates.append(
                f"| {r['scenario']} | {design} | {r['samples']} | {pct(row['cpu']['failure_rate'])} {interval(row['cpu']['failure_rate_ci95'])} | "
                f"{pct(row['mjx']['failure_rate'])} {interval(row['mjx']['failure_rate_ci95'])} | {pct(row['class_agreement'])} | "
                f"{cd['median']:.2g} / {cd['q90']:.2g} / {cd['max']:.2g} | {r['wall_time_s']:.0f} s |"
            )
            for cls, c in row["class_agreement_per_class"].items():
                g1 = "n/a" if c["given_cpu"] is None else pct(c["given_cpu"])
                g2 = "n/a" if c["given_mjx"] is None else pct(c["given_mjx"])
                held = "n/a (< 50)" if c["cpu_count"] < 50 else ("yes" if min(c["given_cpu"], c["given_mjx"] or 0.0) >= 0.95 else "**no**")
                agree.append(f"| {r['scenario']} | {design} | {cls} | {c['cpu_count']} | {c['mjx_count']} | {g1} | {g2} | {held} |")
    print("\n".join(rates), "\n", "\n".join(agree), sep="\n")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--agreement"]:
        agreement(sys.argv[2:])
    else:
        main(sys.argv[1:])
