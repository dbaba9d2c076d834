"""Are two sets of run folders the same run? Compares every array and JSON value but times and paths.

    python scripts/compare_runs.py BEFORE AFTER

``BEFORE`` and ``AFTER`` each hold run folders by name (``mjx-robust run ... --out
BEFORE/NAME``, the same command at two commits); each folder present in both with a
``summary.json`` is compared: every array of its ``.npz`` files bit for bit (NaN equal to
NaN), every value of its ``.json`` files, skipping keys that hold wall times, dates, versions
or paths. Prints one line per run and its first differences; exits 1 if any differ.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: Keys whose values may differ between two runs of the same computation.
VOLATILE = (
    "time",
    "elapsed",
    "seconds",
    "started",
    "finished",
    "created",
    "written",
    "version",
    "host",
    "python",
    "jax",
    "platform",
    "phases",
    "compilation_cache",
)


def _volatile(key: str) -> bool:
    return any(word in key for word in VOLATILE)


def _json_diffs(a, b, path: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if _volatile(k):
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'after' if k in b else 'before'}")
            else:
                _json_diffs(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b)):
            _json_diffs(u, v, f"{path}[{i}]", out)
    elif a != b and not (isinstance(a, str) and isinstance(b, str) and ("/" in a or "/" in b)):
        out.append(f"{path}: {str(a)[:60]} != {str(b)[:60]}")


def _same_array(x: np.ndarray, y: np.ndarray) -> bool:
    if x.shape != y.shape or x.dtype != y.dtype:
        return False
    return bool(np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"))


def compare(before: Path, after: Path) -> tuple[int, list[str]]:
    """(arrays found identical, differences) between two run folders."""
    same, diffs = 0, []
    for f in sorted(before.iterdir()):
        g = after / f.name
        if f.suffix not in (".npz", ".json"):
            continue
        if not g.exists():
            diffs.append(f"{f.name}: missing after")
        elif f.suffix == ".npz":
            with np.load(f) as x, np.load(g) as y:
                for k in sorted(set(x.files) | set(y.files)):
                    if _volatile(k):
                        continue
                    if k not in x.files or k not in y.files:
                        diffs.append(f"{f.name}:{k} only in one")
                    elif _same_array(x[k], y[k]):
                        same += 1
                    else:
                        diffs.append(f"{f.name}:{k} differs")
        else:
            _json_diffs(json.loads(f.read_text()), json.loads(g.read_text()), f.name, diffs)
    return same, diffs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    names = sorted(
        p.name for p in args.before.iterdir() if (p / "summary.json").exists() and (args.after / p.name / "summary.json").exists()
    )
    if not names:
        print(f"compare_runs: no run folder is in both {args.before} and {args.after}", file=sys.stderr)
        return 2
    bad = 0
    for name in names:
        same, diffs = compare(args.before / name, args.after / name)
        print(f"{name}: {same} arrays identical, {len(diffs)} differences")
        for d in diffs[:12]:
            print(f"    {d}")
        bad += bool(diffs)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
