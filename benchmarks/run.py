"""Run every nkbench benchmark side by side in one process and write benchmarks/RESULTS.md.

    python benchmarks/run.py            # all benchmarks (several minutes on 2 cores)
    python benchmarks/run.py --only sim convert

Each benchmark module exposes ``run() -> dict`` returning ``{"title": str, "rows": [...],
"notes": [...]}`` where rows are ``(name, value, unit)`` tuples. Ratios are measured in the same
run on the same machine, never against numbers from elsewhere.
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = {
    "sim": "bench_sim",
    "convert": "bench_convert",
    "postkf": "bench_postkf",
    "synth": "bench_synth",
    "demo": "bench_demo",
}


def machine() -> str:
    import numpy
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return (
        f"{platform.system()} {platform.machine()}, {cpu}, {os.cpu_count()} cores{mem}; "
        f"Python {platform.python_version()}, numpy {numpy.__version__}, torch {torch.__version__}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--only", nargs="*", choices=sorted(BENCHES), help="run only these")
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"), help="results file")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    names = args.only or list(BENCHES)
    sections = []
    for name in names:
        mod = importlib.import_module(BENCHES[name])
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        res = mod.run()
        res["wall_s"] = time.perf_counter() - t0
        for row in res["rows"]:
            print(f"  {row[0]}: {row[1]} {row[2] if len(row) > 2 else ''}", flush=True)
        sections.append(res)
    lines = [
        "# nkbench benchmark results",
        "",
        f"Measured by `python benchmarks/run.py` on {time.strftime('%Y-%m-%d')}.",
        "",
        f"Machine: {machine()}.",
        "",
        "Every ratio below compares two measurements taken side by side in the same run.",
        "",
    ]
    for res in sections:
        lines += [f"## {res['title']}", "", "| measurement | value | unit |", "|---|---:|---|"]
        for row in res["rows"]:
            val = row[1]
            if isinstance(val, float):
                val = f"{val:,.3g}" if abs(val) < 100 else f"{val:,.0f}"
            lines.append(f"| {row[0]} | {val} | {row[2] if len(row) > 2 else ''} |")
        lines.append("")
        for note in res.get("notes", []):
            lines.append(f"- {note}")
        lines += [f"- benchmark wall time: {res['wall_s']:.1f} s", ""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
