"""The steps files' checks: schema and types, values and NaN/inf batch by batch, row groups
and timestamps against the episodes table (part of :mod:`nkbench.dataset.validate`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.dataset.paths import confinement_problem, path_problem
from nkbench.dataset.reader import fixed_list_to_numpy, image_ref_problems
from nkbench.dataset.table_check import (
    FiniteCheck,
    ValueCheck,
    check_schema,
    limits,
)
from nkbench.dataset.validation_report import ValidationReport

STEP_FLOAT_COLUMNS = [
    "timestamp",
    "position",
    "orientation",
    "velocity",
    "waypoint",
    "lookahead",
    "features",
]
VALIDATE_BATCH_ROWS = 16_384  # steps checked at a time


class _Damaged(Exception):
    """A row batch of a steps file failed Arrow's full validation (its text: the problem)."""


def check_steps(
    root: Path,
    info: dict[str, Any],
    sizes: dict[str, int],
    episodes: pa.Table | None,
    rep: ValidationReport,
) -> None:
    splits = info.get("splits") or {}
    listed = {f for s in splits.values() for f in s.get("files", [])}
    on_disk = (
        {p.relative_to(root).as_posix() for p in (root / "steps").rglob("*.parquet")}
        if (root / "steps").is_dir()
        else set()
    )
    for extra in sorted(on_disk - listed):
        rep.add(extra, "steps file is not listed in info.json")
    ep_rows: dict[str, list[dict[str, Any]]] = {}
    if episodes is not None and {"steps_file", "row_group", "n_steps", "episode_index"} <= set(
        episodes.column_names
    ):
        cols = ["episode_index", "steps_file", "row_group", "n_steps", "split"]
        ints = all(
            pa.types.is_integer(episodes.schema.field(c).type)
            for c in ("episode_index", "row_group", "n_steps")
        )
        for r in episodes.select([c for c in cols if c in episodes.column_names]).to_pylist():
            if ints and None not in (r["episode_index"], r["row_group"], r["n_steps"]):
                ep_rows.setdefault(r["steps_file"], []).append(r)  # else a problem reported
    present = info.get("columns", {}).get("steps", [])
    # Spec 1.1 and later: an episode's steps may span consecutive row groups.
    version = str(info.get("spec_version", "1.0")).split(".")
    spans = len(version) == 2 and version[1].isdigit() and int(version[1]) >= 1
    total_steps = {s: 0 for s in splits}
    uncounted: set[str] = set()
    for rel, rows in ep_rows.items():
        problem = confinement_problem(root, rel) if isinstance(rel, str) else path_problem(rel)
        if problem is not None:
            rep.add("episodes.parquet", f"steps_file {problem} ({len(rows)} episodes)")
        elif rel not in listed:
            rep.add("episodes.parquet", f"steps_file {rel!r} is not a steps file info.json lists")
    for split, sinfo in sorted(splits.items()):
        for rel in sinfo.get("files", []):
            problem = confinement_problem(root, rel) if isinstance(rel, str) else path_problem(rel)
            if problem is not None:
                rep.add("meta/info.json", f"split {split!r} file {problem}")
                continue
            if not rel.startswith(f"steps/split={split}/"):
                rep.add(rel, f"listed under split {split!r} but not in steps/split={split}/")
            p = root / rel
            if not p.is_file():
                rep.add(rel, "file is missing")
                continue
            try:
                # Buffered column reads: a row group's column chunks are not loaded whole.
                pf = pq.ParquetFile(p, pre_buffer=False, buffer_size=1 << 20)
            except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
                rep.add(rel, f"unreadable parquet ({str(e).splitlines()[0]})")
                uncounted.add(split)  # its rows are unknown: no count to compare
                continue
            check_schema(rel, pf.schema_arrow, "steps", sizes, present, rep)
            # Row batches, so a long episode is never held whole (its row group can be a
            # million steps); only the index columns are read whole.
            values = ValueCheck("steps")
            finite = FiniteCheck(STEP_FLOAT_COLUMNS, limits("steps"))
            n_rows, bad_q = pf.metadata.num_rows, 0
            # Counted from the footer: a damaged column is its own problem, not a count's.
            total_steps[split] = total_steps.get(split, 0) + n_rows
            names = pf.schema_arrow.names
            index_cols = [c for c in ("episode_index", "step", "timestamp") if c in names]
            quat = "orientation" in names and pa.types.is_fixed_size_list(
                pf.schema_arrow.field("orientation").type
            )
            refs = "image_refs" in names and pf.schema_arrow.field("image_refs").type.equals(
                pa.list_(pa.string())
            )
            bad_refs: set[str] = set()
            try:
                for name in names:  # a column at a time: arrow's buffers grow with the width
                    row = 0
                    for batch in pf.iter_batches(batch_size=VALIDATE_BATCH_ROWS, columns=[name]):
                        damage = table_problem(batch)
                        if damage is not None:
                            raise _Damaged(damage)
                        values.add(batch)
                        finite.add(batch, row)
                        row += batch.num_rows
                        if quat and name == "orientation":
                            q = fixed_list_to_numpy(batch.column(0), 4)
                            bad = np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3
                            bad_q += int((bad & np.isfinite(q).all(axis=1)).sum())
                        if refs and name == "image_refs":
                            bad_refs.update(image_ref_problems(batch.column(0), root))
                t = pf.read(columns=index_cols)
            except _Damaged as e:
                rep.add(rel, str(e))
                continue
            except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
                rep.add(rel, f"unreadable parquet ({str(e).splitlines()[0]})")
                continue
            values.report(rel, names, rep)
            finite.report(rel, rep)
            if bad_q:
                rep.add(rel, f"orientation is not a unit quaternion in {bad_q} rows")
            if bad_refs:
                more = f" (and {len(bad_refs) - 1} more)" if len(bad_refs) > 1 else ""
                rep.add(rel, f"image_refs {min(bad_refs)}{more}")
            _check_row_groups(rel, pf, t, ep_rows.get(rel, []), split, rep, spans)
    for split, sinfo in splits.items():
        if (
            split not in uncounted
            and sinfo.get("steps") != total_steps.get(split, 0)
            and all((root / f).is_file() for f in sinfo.get("files", []))
        ):
            rep.add(
                "meta/info.json",
                f"split {split!r} records {sinfo.get('steps')} steps, "
                f"the steps files hold {total_steps.get(split, 0)}",
            )
    rep.stats["steps"] = total_steps


def _check_row_groups(
    rel: str,
    pf: pq.ParquetFile,
    t: pa.Table,
    eps: list[dict[str, Any]],
    split: str,
    rep: ValidationReport,
    spans: bool = False,
) -> None:
    """Each episode's rows: its row group (``spans``: the consecutive row groups from it
    that hold its ``n_steps`` rows), its index, steps 0..n-1, increasing timestamps."""
    if not {"episode_index", "step", "timestamp"} <= set(t.column_names):
        return
    numeric = (pa.types.is_integer, pa.types.is_integer, pa.types.is_floating)
    for name, is_type in zip(("episode_index", "step", "timestamp"), numeric, strict=True):
        if not is_type(t.column(name).type):
            return  # a schema problem, reported already: nothing to compare
    md = pf.metadata
    sizes = [md.row_group(i).num_rows for i in range(md.num_row_groups)]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    ep_idx = t.column("episode_index").to_numpy()
    step = t.column("step").to_numpy()
    ts = t.column("timestamp").to_numpy(zero_copy_only=False)
    seen_groups = set()
    n_bad_ts = 0
    first_bad = None
    for e in eps:
        g = int(e["row_group"])
        label = f"episode {e['episode_index']}"
        if e.get("split") is not None and e["split"] != split:
            rep.add(rel, f"{label} belongs to split {e['split']!r} but is stored under {split!r}")
        if g < 0 or g >= md.num_row_groups:
            rep.add(rel, f"{label}: row group {g} does not exist ({md.num_row_groups} in file)")
            continue
        end = g + 1
        if spans:
            while end < md.num_row_groups and starts[end] - starts[g] < int(e["n_steps"]):
                end += 1
        seen_groups.update(range(g, end))
        a, b = int(starts[g]), int(starts[end])
        if b - a != int(e["n_steps"]):
            where = f"row group {g}" if end == g + 1 else f"row groups {g}-{end - 1}"
            rep.add(
                rel,
                f"{label}: episodes.parquet says {e['n_steps']} steps, "
                f"{where} {'has' if end == g + 1 else 'have'} {b - a} rows",
            )
        if not (ep_idx[a:b] == e["episode_index"]).all():
            rep.add(rel, f"{label}: row group {g} holds rows of other episodes")
        if not np.array_equal(step[a:b], np.arange(b - a)):
            rep.add(rel, f"{label}: step is not 0..n-1 in order")
        d = np.diff(ts[a:b])
        if (d <= 0).any() or not np.isfinite(d).all():
            n_bad_ts += 1
            first_bad = first_bad if first_bad is not None else e["episode_index"]
    if n_bad_ts:
        rep.add(
            rel,
            f"timestamps are not strictly increasing in {n_bad_ts} episodes "
            f"(first: episode {first_bad})",
        )
    for g in range(md.num_row_groups):
        if g not in seen_groups and eps:
            rep.add(rel, f"row group {g} belongs to no episode in episodes.parquet")
            break
