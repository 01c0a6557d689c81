"""Demo wall time and peak memory: `nkbench demo --preset small` in a fresh subprocess."""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(preset: str = "small") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "nkbench", "demo", "--preset", preset, "--out", str(out)],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        if proc.returncode != 0:
            raise RuntimeError(f"demo failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return {
        "title": f"Demo (`nkbench demo --preset {preset}`)",
        "rows": [
            ("wall time", wall, "s"),
            ("budget", 600.0, "s"),
            ("wall time / budget", wall / 600.0, "ratio"),
            ("peak resident memory", peak_kib / 1024.0, "MiB"),
        ],
        "notes": ["one fresh process, including imports; budget 10 min on 2 cores (aim: 5 min)"],
    }


if __name__ == "__main__":
    for row in run()["rows"]:
        print(*row)
