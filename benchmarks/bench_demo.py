"""Demo wall time and peak memory: `nkbench demo --preset small` in a fresh process.

The peak RSS is the demo process's own (``wait4`` through a small launcher, see child.py), so
the memory the calling benchmark process holds does not leak into it.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

BUDGET_S = 240.0  # the target: 4 minutes on 2 cores
RSS_BUDGET_MIB = 1536.0


def run(preset: str = "small") -> dict:
    from child import run_measured

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        log = Path(tmp) / "demo.log"
        res = run_measured(
            [sys.executable, "-m", "nkbench", "demo", "--preset", preset, "--out", str(out)], log
        )
        if res["rc"] != 0:
            raise RuntimeError(f"demo failed:\n{log.read_text()[-3000:]}")
    wall, rss = res["wall_s"], res["peak_rss_mib"]
    return {
        "title": f"Demo (`nkbench demo --preset {preset}`)",
        "rows": [
            ("wall time", wall, "s"),
            ("target", BUDGET_S, "s"),
            ("wall time / target", wall / BUDGET_S, "ratio"),
            ("peak resident memory", rss, "MiB"),
            ("peak memory target", RSS_BUDGET_MIB, "MiB"),
        ],
        "notes": [
            "one fresh process, including imports, on the machine as loaded at the time",
            f"1-minute load average at the end: {os.getloadavg()[0]:.1f} (other work on the "
            "machine stretches the wall time, not the peak memory)",
        ],
        "results": {"demo_wall_s": wall, "demo_peak_rss_mib": rss},
    }


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    for row in run()["rows"]:
        print(*row)
