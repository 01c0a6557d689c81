"""Regenerate the report golden files: ``python tests/report/regen_golden.py``.

Run it only when a change of the report output is intended, review the diff, commit it.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.report.golden_set import GOLDEN_DIR, regenerate

    for name in regenerate():
        print(GOLDEN_DIR / name)
