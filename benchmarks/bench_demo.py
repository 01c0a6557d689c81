"""Demo wall time and peak memory: `nkbench demo --preset small` in a fresh subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(preset: str = "small") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        t0 = time.perf_counter()
        log = Path(tmp) / "demo.log"
        with open(log, "w") as f:
            proc = subprocess.Popen(
                [sys.executable, "-m", "nkbench", "demo", "--preset", preset, "--out", str(out)],
                stdout=f,
                stderr=subprocess.STDOUT,
            )
            # wait4 gives this child's own peak RSS (RUSAGE_CHILDREN would mix in other children).
            _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        peak_kib = usage.ru_maxrss
        if os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"demo failed:\n{log.read_text()[-3000:]}")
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
