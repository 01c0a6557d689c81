"""Scaling curves: one CSV and one PNG per curve in benchmarks/, from measured points."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent


def write_curve(
    name: str,
    x_name: str,
    rows: Sequence[dict],
    series: Sequence[str],
    *,
    title: str,
    x_label: str,
    y_label: str,
    out_dir: Path = HERE,
) -> list[Path]:
    """Write ``scaling_<name>.csv`` (every column of ``rows``) and a log-log PNG of ``series``.

    Returns the two paths. Points with a missing value in a series are left out of its line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    cols = list(dict.fromkeys(k for r in rows for k in r))
    csv_path = out_dir / f"scaling_{name}.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for s in series:
        pts = [(r[x_name], r[s]) for r in rows if r.get(s) is not None]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.plot(xs, ys, marker="o", label=s)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    png_path = out_dir / f"scaling_{name}.png"
    fig.savefig(png_path)
    plt.close(fig)
    return [csv_path, png_path]
