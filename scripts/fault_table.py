#!/usr/bin/env python
"""Write the fault-injection tables of run folders to benchmarks/faults/.

    python scripts/fault_table.py [--out benchmarks/faults]

Runs ``tests/test_runfolder_faults.py`` (132 in-process CLI calls on damaged copies of a tiny
run) and ``tests/test_run_folder_hostile.py`` (the hostile rows D1-D27 and H1-H13: security,
concurrency, resources, deep and huge files, the machine) with ``MJX_ROBUST_FAULT_TABLE`` set, which makes them write
``fault_table.md``/``.json`` and ``hostile_table.md``/``.json`` after their checks; exits with the
tests' status.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "faults"))
    args = ap.parse_args()
    env = {**os.environ, "MJX_ROBUST_FAULT_TABLE": str(Path(args.out).resolve())}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / "test_runfolder_faults.py")]
    cmd.append(str(ROOT / "tests" / "test_run_folder_hostile.py"))
    return subprocess.call(cmd, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main())
