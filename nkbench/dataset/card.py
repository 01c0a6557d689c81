"""Dataset cards: the ``README.md`` of a dataset directory, as the Hugging Face hub reads it.

The YAML header declares two configs over the parquet files as they are: ``steps`` (the
default; one HF split per dataset split, from ``steps/split=<split>/*.parquet``) and
``episodes`` (``episodes.parquet``, one row per episode with its ``split`` column), plus the
license. The prose below it is generated from ``meta/info.json`` and the spec's column
descriptions. ``datasets.load_dataset(DIR)`` then loads the steps with their splits, and the
folder can be pushed to the hub with no edits. The card is not part of the fingerprint.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from nkbench.atomic import write_text
from nkbench.spec import load_table_spec

CARD_NAME = "README.md"
DEFAULT_LICENSE = "unknown"
_LICENSE_RE = re.compile(r"^license:\s*(\S+)\s*$", re.MULTILINE)
_HF_SPLIT_RE = re.compile(r"^\w+(\.\w+)*$")


def hf_split_name(split: str) -> str:
    """The split's name on the hub: HF accepts ``\\w+(\\.\\w+)*``; other characters become _."""
    if _HF_SPLIT_RE.match(split):
        return split
    return re.sub(r"\W", "_", split).strip("_") or "split"


def _q(text: str) -> str:
    # A JSON string is a valid YAML double-quoted scalar.
    return json.dumps(text, ensure_ascii=False)


def card_yaml(info: dict[str, Any], license: str = DEFAULT_LICENSE) -> str:  # noqa: A002
    """The YAML front matter (without the ``---`` fences)."""
    lines = [f"license: {license}", "pretty_name: " + _q(_title(info))]
    lines += ["task_categories:", "- robotics", "tags:", "- drones", "- vision-language-navigation"]
    lines += ["- nkbench", "configs:", "- config_name: steps", "  default: true", "  data_files:"]
    for split in info.get("splits", {}):
        lines += [
            f"  - split: {hf_split_name(split)}",
            f"    path: {_q(f'steps/split={split}/*.parquet')}",
        ]
    lines += [
        "- config_name: episodes",
        "  data_files:",
        "  - split: episodes",
        f"    path: {_q('episodes.parquet')}",
    ]
    return "\n".join(lines) + "\n"


def _title(info: dict[str, Any]) -> str:
    src = info.get("source") or {}
    if src.get("kind") == "synth":
        return f"nkbench synthetic benchmark ({src.get('preset')}, seed {src.get('seed')})"
    if src.get("kind") == "convert":
        return f"nkbench episodes converted from flight logs ({', '.join(src.get('formats', []))})"
    return "nkbench episode dataset"


def _columns_table(table: str, present: list[str] | None) -> list[str]:
    spec = load_table_spec(table)
    rows = ["| column | type | unit | description |", "|---|---|---|---|"]
    for c in spec.columns:
        if not c.required and present is not None and c.name not in present:
            continue
        unit = c.unit or ""
        desc = c.description.replace("|", "\\|").replace("\n", " ")
        rows.append(f"| `{c.name}` | `{c.type}` | {unit} | {desc} |")
    return rows


def card_markdown(info: dict[str, Any], license: str = DEFAULT_LICENSE) -> str:  # noqa: A002
    """The whole card: YAML header, then a summary generated from info.json."""
    src = info.get("source") or {}
    la = info.get("lookahead") or {}
    rule = info.get("step_rule") or {}
    views = info.get("views")
    splits = info.get("splits", {})
    cols = info.get("columns") or {}
    n_eps = sum(int(s.get("episodes", 0)) for s in splits.values())
    n_steps = sum(int(s.get("steps", 0)) for s in splits.values())
    out = ["---", card_yaml(info, license).rstrip(), "---", "", f"# {_title(info)}", ""]
    desc = src.get("description")
    out += [
        f"{desc.rstrip('.')}." if desc else "",
        f"{n_eps:,} episodes and {n_steps:,} steps of continuous vision-language navigation "
        "for drones in the nkbench episode format "
        f"(spec {info.get('spec_version')}, written by "
        f"{(info.get('creator') or {}).get('name', 'nkbench')} "
        f"{(info.get('creator') or {}).get('version', '')}). "
        "This card is generated from `meta/info.json`; "
        "the format is described in nkbench's `data_specs/README.md`.",
        "",
        "## Splits",
        "",
        "| split | hub split | episodes | steps |",
        "|---|---|---:|---:|",
    ]
    out += [
        f"| {s} | {hf_split_name(s)} | {v.get('episodes', 0):,} | {v.get('steps', 0):,} |"
        for s, v in splits.items()
    ]
    out += ["", "## Load it", "", "```python", "import datasets"]
    out += [
        "steps = datasets.load_dataset(DIR)                 # one row per step, by split",
        'episodes = datasets.load_dataset(DIR, "episodes")  # one row per episode',
        "",
        "import nkbench.dataset  # or with nkbench: episodes with their steps and scenes",
        "ds = nkbench.dataset.Dataset(DIR)",
        "```",
        "",
        "Steps of one episode are the rows with its `episode_index`, ordered by `step`;",
        "`episodes.parquet` joins on `episode_index` and gives the instruction, target, reference",
        "path and split. The parquet files open as they are in pandas, pyarrow, polars and duckdb.",
        "",
        "## Steps and labels",
        "",
        f"- Step rule: {rule.get('kind')}"
        + (f" ({rule.get('description')})" if rule.get("description") else ""),
        f"- Lookahead: K = {la.get('k')} label waypoints per step, spaced "
        f"{la.get('spacing_m'):.4g} m along the reference; the sim flies {la.get('fly')} per "
        "decision"
        if la.get("spacing_m") is not None
        else f"- Lookahead: K = {la.get('k')}",
        "- Frames: world ENU in metres, body FLU, quaternions w, x, y, z; waypoints and "
        "lookahead in the heading frame of their step",
    ]
    if views:
        names = ", ".join(views.get("names", []))
        out.append(
            f"- Views: {len(views.get('names', []))} ({names}), {views.get('feature_dim')} "
            "features each (`features` is view-major (V, D))"
        )
        for ch in views.get("channels", []):
            out.append(f"  - `{ch.get('name')}` ({ch.get('size')}): {ch.get('description')}")
    else:
        out.append("- Views: none (no `features` column)")
    scenes = info.get("scenes")
    if scenes:
        out.append(
            f"- Scenes: {scenes.get('count')} maps in `scenes/` (height grids and objects for "
            "closed-loop simulation; not part of the hub configs)"
        )
    out += ["", "## Columns", "", "`steps` config:", ""]
    out += _columns_table("steps", cols.get("steps"))
    out += ["", "`episodes` config:", ""]
    out += _columns_table("episodes", cols.get("episodes"))
    out += [
        "",
        "## Provenance",
        "",
        f"- Fingerprint: `{info.get('fingerprint')}` (content hash of info.json and every data "
        "file; `nkbench info DIR` checks it)",
        "- Source: `" + json.dumps(src, sort_keys=True, ensure_ascii=False) + "`",
        f"- License: {license}",
        "",
    ]
    return "\n".join(out)


def read_card_license(root: Path) -> str | None:
    """The license an existing card declares, so that rewriting a card keeps it."""
    p = Path(root) / CARD_NAME
    if not p.is_file():
        return None
    text = p.read_text(errors="replace")
    if not text.startswith("---"):
        return None
    m = _LICENSE_RE.search(text.split("---", 2)[1] if text.count("---") >= 2 else "")
    return m.group(1) if m else None


def write_dataset_card(
    root: str | Path,
    info: dict[str, Any] | None = None,
    license: str | None = None,  # noqa: A002
) -> Path:
    """Write ``root/README.md`` from ``info`` (default: ``root/meta/info.json``).

    ``license`` is an SPDX-like hub identifier (e.g. ``cc-by-4.0``); by default the existing
    card's, else ``unknown``.
    """
    root = Path(root)
    if info is None:
        info = json.loads((root / "meta" / "info.json").read_text())
    lic = license or read_card_license(root) or DEFAULT_LICENSE
    return write_text(root / CARD_NAME, card_markdown(info, lic))
