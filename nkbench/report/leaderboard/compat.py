"""The compatibility guard: runs in one table must share the settings that decide results."""

from __future__ import annotations

from collections import OrderedDict

from nkbench.errors import ReportError
from nkbench.report.leaderboard.table import Table


def check_compatible(table: Table, allow_mixed: bool) -> dict[str, list[str]]:
    """Refuse a table mixing dataset fingerprints, sim versions or metric versions.

    Returns the distinct values per kind (for report.json).
    """
    entries = table.entries()
    kinds = {
        "dataset fingerprints": lambda r: r.fingerprint,
        "sim versions": lambda r: r.sim_version,
        "metric versions": lambda r: r.metrics_version,
    }
    seen: dict[str, list[str]] = {}
    for kind, get in kinds.items():
        vals: OrderedDict[str, list[str]] = OrderedDict()
        for e in entries:
            for r in e.runs:
                vals.setdefault(get(r), []).append(str(r.path))
        seen[kind] = list(vals)
        if len(vals) > 1 and not allow_mixed:
            detail = "; ".join(f"{v[:19]}: {', '.join(p)}" for v, p in vals.items())
            raise ReportError(
                f"table {table.id} mixes runs with different {kind} ({detail}); "
                "rerun on one setup or pass --allow-mixed"
            )
    return seen
