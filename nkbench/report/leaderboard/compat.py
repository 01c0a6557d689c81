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


KINDS = {
    "dataset fingerprints": lambda r: r.fingerprint,
    "sim versions": lambda r: r.sim_version,
    "metric versions": lambda r: r.metrics_version,
}


def check_duplicates(duplicates: list[dict], runs: dict[str, object], allow_mixed: bool) -> bool:
    """Refuse two runs that meet in one row (one kept, one set aside) but differ in setup.

    Which of the two a table keeps depends on the order the runs were given, so runs of
    different datasets, sims or metric versions must never be settled by that order.
    Returns whether any such pair was allowed (``allow_mixed``).
    """
    mixed = False
    for d in duplicates:
        kept, dropped = runs.get(d["kept"]), runs.get(d["dropped"])
        if kept is None or dropped is None:
            continue
        for kind, get in KINDS.items():
            a, b = get(kept), get(dropped)
            if a == b:
                continue
            if not allow_mixed:
                raise ReportError(
                    f"runs {d['kept']} and {d['dropped']} meet in one row ({d['reason']}) but "
                    f"have different {kind} ({a[:19]} vs {b[:19]}); rerun on one setup or "
                    "pass --allow-mixed"
                )
            mixed = True
    return mixed
