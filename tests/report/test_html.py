"""report.html: self-contained, and checked in a real browser (headless Chromium).

The browser test renders the page with Debian's ``chromium`` (``.ci/run`` installs it) and
reads the DOM after its scripts ran: every leaderboard table is there with its rows, the
sorting script ran (and sorted the table named in the URL), and every figure decoded. It is
skipped, saying so, only where no Chromium is installed (``.ci/run`` installs it).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from nkbench.report import build_report


class _Page(HTMLParser):
    """Tables (id, class, header cells, body rows of cell texts), images, links, body attrs."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[dict] = []
        self.images: list[dict] = []
        self.refs: list[str] = []
        self.body: dict[str, str] = {}
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._in_head = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if k in a:
                self.refs.append(a[k])
        if tag == "body":
            self.body = a
        elif tag == "table":
            self.tables.append(
                {"id": a.get("id"), "class": a.get("class", ""), "head": [], "rows": []}
            )
        elif tag == "thead":
            self._in_head = True
        elif tag == "tbody":
            self._in_head = False
        elif tag == "tr" and self.tables:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "img":
            self.images.append(a)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            t = self.tables[-1]
            (t["head"].extend if self._in_head else t["rows"].append)(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _parse(text: str) -> _Page:
    p = _Page()
    p.feed(text)
    return p


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        if path := shutil.which(name):
            return path
    return None


def _render(url: str, tmp: Path) -> str:
    exe = _chromium()
    if exe is None:
        # .ci/run installs Debian's chromium; where that is impossible the test says so.
        pytest.skip("no Chromium installed: apt-get install -y chromium to run the browser test")
    cmd = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        "--dump-dom",
        url,
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


@pytest.fixture(scope="module")
def html_report(golden, tmp_path_factory):
    """A report of the golden runs with paper rows and a findings.json in its folder."""
    _, runs = golden
    out = tmp_path_factory.mktemp("html")
    findings = {  # the nkbench-findings-v1 layout `nkbench reproduce` writes
        "format": "nkbench-findings-v1",
        "plan": "tiny",
        "seeds": [0, 1],
        "unit": "SR points (%)",
        "ci_method": "Student t over per-seed effects",
        "claims": [
            {
                "id": "nk_beats_traveluav_L1",
                "claim": "NeuroKalman beats TravelUAV (Test-Seen, L1)",
                "comparison": "neurokalman - traveluav",
                "expected": "positive",
                "setting": {"split": "test_seen", "level": "L1", "subset": "Full"},
                "effect": 2.9,
                "ci_low": -8.2,
                "ci_high": 14.0,
                "n_seeds": 2,
                "verdict": "inconclusive",
                "note": None,
                "paper_reference": {"effect": 9.76},
            },
            {
                "id": "postkf_helps",
                "claim": "Post-KF helps TravelUAV",
                "comparison": "postkf - traveluav",
                "expected": "positive",
                "setting": {"split": "test_seen", "level": "L1", "subset": "Full"},
                "effect": -1.5,
                "ci_low": -2.0,
                "ci_high": -1.0,
                "n_seeds": 2,
                "verdict": "does not hold",
                "note": None,
                "paper_reference": None,
            },
        ],
    }
    (out / "findings.json").write_text(json.dumps(findings))
    return build_report(runs, out, paper_rows=True, ci=False)


def test_page_is_self_contained_and_complete(html_report):
    res = html_report
    page = res.files["html"].read_text()
    p = _parse(page)
    # Nothing is loaded from anywhere: only data: images and in-page anchors.
    assert p.refs and all(r.startswith(("data:image/png;base64,", "#")) for r in p.refs)
    assert "http://" not in page and "https://" not in page
    boards = [t for t in p.tables if "leaderboard" in t["class"]]
    assert [t["id"] for t in boards] == [f"table-{t.id}" for t in res.tables]
    for t, got in zip(res.tables, boards, strict=True):
        assert len(got["rows"]) == len(t.rows)
        assert got["head"][:2] == ["Group", "Method"]
    pngs = [f for f in res.figures if f.suffix == ".png"]
    assert pngs and len(p.images) == len(pngs)
    rep = json.loads(res.files["json"].read_text())
    assert rep["files"]["html"] == "report.html"
    prov = next(t for t in p.tables if t["id"] == "table-provenance")
    assert len(prov["rows"]) == len(res.runs)
    findings = next(t for t in p.tables if t["id"] == "table-findings")
    assert findings["head"][0] == "Claim" and "Verdict" in findings["head"]
    verdict = findings["head"].index("Verdict")
    assert [r[verdict] for r in findings["rows"]] == ["inconclusive", "does not hold"]
    assert findings["rows"][0][findings["head"].index("95% CI")] == "[-8.20, +14.00]"
    assert findings["rows"][1][findings["head"].index("Paper (reference)")] == "-"


def test_findings_file_given_explicitly(golden, tmp_path):
    _, runs = golden
    other = tmp_path / "elsewhere.json"
    other.write_text(json.dumps([{"finding": "a", "holds": True}, {"finding": "b"}]))
    res = build_report(runs[:2], tmp_path / "r", formats=("html",), ci=False, findings=other)
    t = next(t for t in _parse(res.files["html"].read_text()).tables if t["id"] == "table-findings")
    assert t["head"] == ["finding", "holds"] and t["rows"] == [["a", "yes"], ["b", "-"]]


def test_no_findings_section_without_findings_json(golden, tmp_path):
    _, runs = golden
    res = build_report(runs[:2], tmp_path, formats=("html",), ci=False)
    p = _parse(res.files["html"].read_text())
    assert all(t["id"] != "table-findings" for t in p.tables)
    assert not (tmp_path / "leaderboard.md").exists()


def test_report_renders_in_headless_chromium(html_report, tmp_path):
    res = html_report
    main = res.tables[0]
    # Sort the first table by its "Full SR" column, descending, through the URL.
    static = next(
        t for t in _parse(res.files["html"].read_text()).tables if t["id"] == f"table-{main.id}"
    )
    col = next(i for i, h in enumerate(static["head"]) if h.startswith("Full SR"))
    before = [float(r[col].split()[0]) for r in static["rows"] if r[col] != "-"]
    assert before != sorted(before, reverse=True)  # so the browser's sort shows
    dom = _render(f"{res.files['html'].resolve().as_uri()}#sort={main.id}:{col}:desc", tmp_path)
    p = _parse(dom)
    sortable = [t for t in p.tables if "sortable" in t["class"]]
    # The script ran in the browser: every table got ready and every figure decoded.
    assert all("sortable-ready" in t["class"] for t in sortable)
    assert int(p.body["data-tables-ready"]) == len(sortable)
    pngs = [f for f in res.figures if f.suffix == ".png"]
    assert int(p.body["data-images-decoded"]) == len(pngs) == len(p.images)
    boards = {t["id"]: t for t in p.tables if "leaderboard" in t["class"]}
    assert list(boards) == [f"table-{t.id}" for t in res.tables]
    for t in res.tables:
        assert len(boards[f"table-{t.id}"]["rows"]) == len(t.rows)
    # The sorted table: Full SR non-increasing, numbers before missing cells.
    vals = [r[col] for r in boards[f"table-{main.id}"]["rows"]]
    nums = [float(v.split()[0]) for v in vals if v != "-"]
    assert nums == sorted(nums, reverse=True)
    assert vals[: len(nums)] == [v for v in vals if v != "-"]
    methods = {r[1] for r in boards[f"table-{main.id}"]["rows"]}
    assert {r.method for r in main.rows if not r.paper} <= {m.split(" (")[0] for m in methods}
