"""Golden files: the report of a fixed run set must not change unnoticed."""

from __future__ import annotations

import difflib

from tests.report.golden_set import GOLDEN_DIR, produce


def _what_changed(name: str, want: str, got: str) -> str:
    diff = list(
        difflib.unified_diff(want.splitlines(), got.splitlines(), "golden", "now", lineterm="", n=0)
    )
    shown = "\n".join(diff[:24])
    more = f"\n... {len(diff) - 24} more diff lines" if len(diff) > 24 else ""
    added = sum(1 for d in diff if d.startswith("+") and not d.startswith("+++"))
    removed = sum(1 for d in diff if d.startswith("-") and not d.startswith("---"))
    return (
        f"report output {name} changed ({added} lines added, {removed} removed):\n"
        f"{shown}{more}\nIf the change is intended, run "
        "`python tests/report/regen_golden.py`, review the diff and commit it."
    )


def test_report_matches_golden_files(golden_report):
    got = produce(golden_report.out)
    want_names = sorted(
        str(p.relative_to(GOLDEN_DIR)) for p in GOLDEN_DIR.rglob("*") if p.is_file()
    )
    assert sorted(got) == want_names, (
        f"the set of pinned report files changed: golden {want_names}, now {sorted(got)}; "
        "run `python tests/report/regen_golden.py` if intended"
    )
    for name in want_names:
        want = (GOLDEN_DIR / name).read_text()
        assert got[name] == want, _what_changed(name, want, got[name])


def test_golden_report_has_every_table(golden_report):
    ids = [t.id for t in golden_report.tables]
    assert ids == [
        "main_test_seen",
        "unseen",
        "ablation_gain",
        "ablation_memory",
        "ablation_threshold",
        "post_kf",
        "low_data",
        "teacher_forced_test_seen",
    ]
    main = golden_report.tables[0]
    assert main.groups() == ["L1", "L2", "L3"]
    unseen = golden_report.tables[1]
    assert unseen.groups() == ["Unseen-Object", "Unseen-Map"]
