"""Does the repair repair? The initial and the repaired design of each run on fresh samples.

For every finished run folder: the failure rate of the design before repair (the initial
population's kept design) and of the returned design, each with its 95 % Wilson interval,
on the stress test's fresh prior samples (``stress_test.json``: both designs on the same
samples) or, where the run was validated on a second back end (``validation.json``:
push-franka on CPU MuJoCo, which then takes precedence), on that back end's fresh samples;
and the round the returned design came from (``summary.json``'s ``selection``).

A run *repairs* when the repaired rate is below the initial one and the two intervals do not
overlap; *worse* when the repaired rate is above and the intervals do not overlap; else
*unclear*. ``mjx-robust efficacy RUNS... --out TABLE.md`` writes the table.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

from mjx_robust.experiments import RunRecord, collect

__all__ = ["efficacy_row", "efficacy_rows", "efficacy_markdown", "verdict"]


def verdict(initial: Sequence[float], repaired: Sequence[float], rate_initial: float, rate_repaired: float) -> str:
    """``repairs`` / ``worse`` / ``unclear`` from the two rates and their 95 % intervals."""
    if rate_repaired < rate_initial and repaired[1] < initial[0]:
        return "repairs"
    if rate_repaired > rate_initial and repaired[0] > initial[1]:
        return "worse"
    return "unclear"


def efficacy_row(record: RunRecord) -> dict[str, Any] | None:
    """The efficacy row of one run, or None when it has neither a stress test with the
    before-repair design nor a validation."""
    selection = record.summary.get("selection") or {}
    row: dict[str, Any] = {
        "scenario": record.scenario,
        "method": record.method,
        "seed": record.seed,
        "kept_round": selection.get("round"),
        "rounds": (record.summary.get("config") or {}).get("rounds"),
        "folder": str(record.folder),
    }
    val = record.validation or {}
    if isinstance(val.get("initial"), dict) and isinstance(val.get("repaired"), dict) and "cpu" in val["initial"]:
        before, after = val["initial"]["cpu"], val["repaired"]["cpu"]
        row.update(where=f"CPU MuJoCo, {val.get('samples')} fresh samples", samples=val.get("samples"))
        row["initial_tipped"], row["repaired_tipped"] = before.get("tipped_rate"), after.get("tipped_rate")
    elif record.stress and isinstance(record.stress.get("before_repair"), dict) and "failure_rate" in record.stress:
        before = record.stress["before_repair"]
        after = {"failure_rate": record.stress["failure_rate"], "failure_rate_ci95": record.stress["failure_rate_ci95"]}
        row.update(where=f"stress test, {record.stress.get('samples')} fresh prior samples", samples=record.stress.get("samples"))
    else:
        return None
    row["initial_rate"], row["initial_ci95"] = float(before["failure_rate"]), list(before["failure_rate_ci95"])
    row["repaired_rate"], row["repaired_ci95"] = float(after["failure_rate"]), list(after["failure_rate_ci95"])
    row["verdict"] = verdict(row["initial_ci95"], row["repaired_ci95"], row["initial_rate"], row["repaired_rate"])
    return row


def efficacy_rows(paths: Iterable[str | os.PathLike]) -> list[dict[str, Any]]:
    """The rows of every finished run under ``paths`` that has what the table needs."""
    return [row for row in (efficacy_row(r) for r in collect(paths)) if row is not None]


def _rate(rate: float, ci: Sequence[float]) -> str:
    return f"{rate:.4f} [{ci[0]:.4f}, {ci[1]:.4f}]"


def efficacy_markdown(rows: Sequence[dict[str, Any]], title: str = "Does the repair repair?") -> str:
    lines = [
        f"## {title}",
        "",
        "| scenario | method | seed | initial design | repaired design | verdict | returned design from round | evaluated on |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tipped = ""
        if r.get("initial_tipped") is not None:
            tipped = f" (tipped {r['initial_tipped']:.3f} -> {r['repaired_tipped']:.3f})"
        kept = "?" if r.get("kept_round") is None else f"{r['kept_round']} of {r.get('rounds', '?')}"
        lines.append(
            f"| {r['scenario']} | {r['method']} | {r['seed']} | {_rate(r['initial_rate'], r['initial_ci95'])} | "
            f"{_rate(r['repaired_rate'], r['repaired_ci95'])}{tipped} | {r['verdict']} | {kept} | {r['where']} |"
        )
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("repairs", "unclear", "worse")}
    lines += [
        "",
        f"{len(rows)} runs: {counts['repairs']} repair (intervals apart), {counts['unclear']} unclear, {counts['worse']} worse. "
        "Rates are failure rates with 95 % Wilson intervals; round 0 means the run returned its initial design "
        "(nothing it found beat it on the validation set).",
        "",
    ]
    return "\n".join(lines)
