#!/usr/bin/env python
"""Write the fault-injection table of run folders (issue 17) to benchmarks/faults/.

    python scripts/fault_table.py [--out benchmarks/faults]

Runs ``tests/test_runfolder_faults.py`` (about 100 in-process CLI calls on damaged copies of a tiny
run) with ``MJX_ROBUST_FAULT_TABLE`` set, which makes the test write ``fault_table.md`` and
``fault_table.json`` after its checks; exits with the test's status.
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
    return subprocess.call(cmd, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main())
