"""The episodes table's checks: schema, values, instructions, splits and counts against
info.json, one row per episode (part of :mod:`nkbench.dataset.validate`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nkbench.dataset.reader import fixed_list_to_numpy
from nkbench.dataset.table_check import (
    check_schema,
    check_values,
    finite_problems,
    limits,
    read_table,
)
from nkbench.dataset.validation_report import ValidationReport
from nkbench.spec import MAX_COORD_M

# Longer instructions are no navigation instruction (TravelUAV's are a few hundred characters)
# and would make every tokenisation pass slow and large.
MAX_INSTRUCTION_CHARS = 10_000


def check_episodes(
    root: Path, info: dict[str, Any], sizes: dict[str, int], rep: ValidationReport
) -> pa.Table | None:
    rel = "episodes.parquet"
    if not (root / rel).exists():
        rep.add(rel, "file is missing")
        return None
    try:
        schema = pq.read_schema(root / rel)
    except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
        rep.add(rel, f"unreadable parquet ({str(e).splitlines()[0]})")
        return None
    check_schema(rel, schema, "episodes", sizes, info.get("columns", {}).get("episodes", []), rep)
    t = read_table(root, rel, rep)
    if t is None:
        return None
    check_values(rel, t, "episodes", rep)
    finite_problems(
        rel,
        t,
        [
            "target_position",
            "start_position",
            "start_orientation",
            "ref_path_length_m",
            "duration_s",
        ],
        rep,
        "episodes",
        limits("episodes"),
    )
    if "episode_index" in t.column_names:
        idx = t.column("episode_index").to_numpy()
        if not np.array_equal(idx, np.arange(len(idx))):
            rep.add(rel, "episode_index is not 0..N-1 in order")
    if "instruction" in t.column_names and pa.types.is_string(t.column("instruction").type):
        import pyarrow.compute as pc

        lengths = pc.utf8_length(t.column("instruction")).to_numpy(zero_copy_only=False)
        long = np.flatnonzero(np.nan_to_num(lengths.astype(float)) > MAX_INSTRUCTION_CHARS)
        if len(long):
            rep.add(
                rel,
                f"instruction is longer than {MAX_INSTRUCTION_CHARS} characters in "
                f"{len(long)} episodes (first: row {int(long[0])})",
            )
    if "episode_id" in t.column_names:
        ids = t.column("episode_id").to_pylist()
        if len(set(ids)) != len(ids):
            rep.add(rel, f"episode_id has {len(ids) - len(set(ids))} duplicates")
    # Compared only when the column is numeric: another type is already a schema problem.
    if {"difficulty", "ref_path_length_m"} <= set(t.column_names) and (
        pa.types.is_floating(t.column("ref_path_length_m").type)
        or pa.types.is_integer(t.column("ref_path_length_m").type)
    ):
        length = t.column("ref_path_length_m").to_numpy(zero_copy_only=False)
        diff = np.array(t.column("difficulty").to_pylist())
        want = np.where(length <= 250.0, "easy", "hard")
        n = int((diff != want).sum())
        if n:
            rep.add(
                rel, f"difficulty disagrees with ref_path_length_m (<= 250 m easy) in {n} episodes"
            )
    points = pa.list_(pa.list_(pa.float64(), 3))
    # Another type is a schema problem, reported already.
    if "reference_path" in t.column_names and t.column("reference_path").type.equals(points):
        col = t.column("reference_path").combine_chunks()
        lens = np.diff(col.offsets.to_numpy())
        if (lens == 0).any():
            rep.add(rel, f"reference_path is empty in {int((lens == 0).sum())} episodes")
        if len(col):
            pts = fixed_list_to_numpy(col.values, 3)
            if not np.isfinite(pts).all():
                rep.add(rel, "column 'reference_path' has NaN/inf points")
            elif (np.abs(pts) > MAX_COORD_M).any():
                rep.add(rel, f"column 'reference_path' has points beyond {MAX_COORD_M:g} m")
    # Counts per split vs info.json
    if "split" in t.column_names:
        splits = info.get("splits") or {}
        counts = {}
        for s in t.column("split").to_pylist():
            counts[s] = counts.get(s, 0) + 1
        for s, n in counts.items():
            if s not in splits:
                rep.add("meta/info.json", f"split {s!r} has {n} episodes but is not in splits")
            elif not isinstance(splits[s], dict) or splits[s].get("episodes") != n:
                rep.add(
                    "meta/info.json",
                    f"split {s!r} records {splits[s].get('episodes')} "
                    f"episodes, episodes.parquet has {n}",
                )
        for s in splits:
            if s not in counts:
                rep.add("meta/info.json", f"split {s!r} is listed but has no episodes")
    return t
