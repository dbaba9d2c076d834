"""Writes ``mjx_robust/builtin_listing.py``: what ``mjx-robust list`` shows of the built-in
scenarios (description, failure, dimensions), generated from their specs so that each is stated
once, in its family's ``scenarios.py``, and listing imports no family (nor JAX, nor MuJoCo).

    python scripts/scenario_listing.py [--check]

``--check`` writes nothing and exits 1 if the file differs from the specs (``tests/test_layout.py``
checks the same).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mjx_robust.scenarios import listing_source

TARGET = Path(__file__).resolve().parent.parent / "mjx_robust" / "builtin_listing.py"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is out of date; write nothing")
    args = parser.parse_args(argv)
    text = listing_source()
    if args.check:
        same = TARGET.exists() and TARGET.read_text(encoding="utf-8") == text
        print(f"{TARGET}: {'up to date' if same else 'out of date: run python scripts/scenario_listing.py'}")
        return 0 if same else 1
    tmp = TARGET.with_name(TARGET.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, TARGET)
    print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
