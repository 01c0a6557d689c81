"""Dataset validation: a verdict plus every problem found, each naming the file.

Checks the whole contract of data_specs/: info.json fields and version, schemas and Arrow
types of every table, spec version in parquet key-value metadata, allowed values, NaN/inf,
timestamps, row groups against the episodes table, counts against info.json, the fingerprint.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.dataset.fingerprint import ASSET_DIRS, dataset_fingerprint
from nkbench.dataset.info_check import info_problems
from nkbench.dataset.paths import component_problem, confinement_problem, path_problem
from nkbench.dataset.reader import fixed_list_to_numpy, image_ref_problems
from nkbench.dataset.scene_check import scene_folder_problems
from nkbench.errors import DatasetError, SpecError
from nkbench.spec import MAX_COORD_M, check_spec_version, load_table_spec, parse_arrow_type
from nkbench.spec.schema import METADATA_KEY

INFO_FIELDS = (
    "spec_version",
    "creator",
    "frames",
    "step_rule",
    "lookahead",
    "views",
    "columns",
    "splits",
    "scenes",
    "source",
    "fingerprint",
)
TOP_FILES = ("meta/info.json", "episodes.parquet")  # read before anything else
_MAX_PER_KIND = 20  # problems of one kind per file before summarising


@dataclass(frozen=True)
class Problem:
    """One problem: the file (relative to the dataset root) and what is wrong."""

    file: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"


@dataclass
class ValidationReport:
    """The verdict of :func:`validate` with every problem found."""

    path: Path
    problems: list[Problem] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, file: str, message: str) -> None:
        self.problems.append(Problem(file, message))

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "ok": self.ok,
            "problems": [{"file": p.file, "message": p.message} for p in self.problems],
            "stats": self.stats,
        }


STEP_FLOAT_COLUMNS = [
    "timestamp",
    "position",
    "orientation",
    "velocity",
    "waypoint",
    "lookahead",
    "features",
]
BOUNDED_UNITS = ("m", "m/s")  # columns bounded by MAX_COORD_M
VALIDATE_BATCH_ROWS = 16_384  # steps checked at a time
# Longer instructions are no navigation instruction (TravelUAV's are a few hundred characters)
# and would make every tokenisation pass slow and large.
MAX_INSTRUCTION_CHARS = 10_000


def validate(path: str | Path) -> ValidationReport:
    """Validate a dataset directory against the spec.

    Raises:
        DatasetError: the path is missing or not a dataset at all.
        SpecError: the dataset has a spec version this package cannot read.
    """
    root = Path(path)
    if not root.exists():
        raise DatasetError(f"{root}: no such directory")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a directory")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{root}: not an nkbench dataset (meta/info.json is missing)")
    rep = ValidationReport(root)
    for rel in TOP_FILES:
        problem = confinement_problem(root, rel)
        if problem is not None:
            rep.add(rel, problem)
    if not rep.ok:
        return rep  # never read another folder's info or episodes
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        rep.add("meta/info.json", f"unreadable JSON ({e})")
        return rep
    if not isinstance(info, dict):
        rep.add("meta/info.json", "not a JSON object")
        return rep
    try:
        check_spec_version(info.get("spec_version"), str(info_path))
    except SpecError as e:
        if "newer" in str(e):
            raise
        rep.add("meta/info.json", str(e).split(": ", 1)[-1])
        return rep
    for name in INFO_FIELDS:
        if name not in info:
            rep.add("meta/info.json", f"missing field {name!r}")
    for name, problem in info_problems(info):
        rep.add("meta/info.json", f"{name}: {problem}")
    if not rep.ok:
        return rep

    sizes = _sizes(info, rep)
    # Damaged values (inf, 1e300) are what validate reports; numpy's overflow warnings on
    # the way would only repeat them as noise.
    with np.errstate(all="ignore"):
        episodes = _check_episodes(root, info, sizes, rep)
        _check_steps(root, info, sizes, episodes, rep)
        _check_scenes(root, info, rep)
    if not _check_confined(root, rep):
        return rep  # the fingerprint would read the files outside
    expected = dataset_fingerprint(root, info)
    if info.get("fingerprint") != expected:
        rep.add(
            "meta/info.json",
            f"fingerprint mismatch: recorded {info.get('fingerprint')}, content gives {expected}",
        )
    return rep


_VERIFIED: set[tuple[Any, ...]] = set()  # datasets this process validated, by file stamps


def _stamps(root: Path) -> tuple[Any, ...]:
    """What identifies a dataset's files without reading them: path, size and mtime of
    info.json and of every file the fingerprint reads (a change means a fresh validation)."""
    files = [root / "meta" / "info.json", root / "episodes.parquet"]
    for sub in ("steps", "scenes", *ASSET_DIRS):
        if (root / sub).is_dir():
            files.extend(sorted((root / sub).rglob("*")))
    out: list[Any] = [str(root.resolve())]
    for p in files:
        try:
            st = p.lstat()
        except OSError:
            continue
        out.append((p.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns, st.st_mode))
    return tuple(out)


def open_checked(path: str | Path) -> Any:
    """The :class:`~nkbench.dataset.Dataset` at ``path`` once :func:`validate` passes it.

    What eval, train and report read goes through here: every validator check (schema,
    finiteness, ranges, counts, sizes, paths confined to the dataset) and the fingerprint
    recomputed from the bytes, so a run's recorded fingerprint is the content's. Validation is
    remembered per process until a file changes (size, mtime), so repeated runs on one dataset
    (reproduce workers) pay it once.

    Raises:
        DatasetError: the first problem, in one line naming its file (``nkbench validate``
            lists them all).
    """
    from nkbench.dataset.reader import Dataset

    root = Path(path)
    if not (root / "meta" / "info.json").is_file():
        return Dataset(root)  # the reader's own one-line error for a missing dataset
    key = _stamps(root)
    if key not in _VERIFIED:
        rep = validate(root)
        if not rep.ok:
            # The most upstream file's problem first: a bad episodes.parquet row also shows
            # as a mismatch in its steps file, and the cause is the row.
            upstream = {"meta/info.json": 0, "episodes.parquet": 1}
            p = min(rep.problems, key=lambda pr: upstream.get(pr.file, 2))
            more = len(rep.problems) - 1
            tail = f" (+{more} more problems; `nkbench validate {root}` lists them)" if more else ""
            raise DatasetError(f"{root / p.file}: {p.message}{tail}")
        _VERIFIED.add(key)
    return Dataset(root)


def _sizes(info: dict[str, Any], rep: ValidationReport) -> dict[str, int]:
    sizes: dict[str, int] = {}
    try:
        sizes["K"] = int(info["lookahead"]["k"])
    except (KeyError, TypeError, ValueError):
        rep.add("meta/info.json", "lookahead.k missing or not an integer")
    views = info.get("views")
    if views:
        try:
            sizes["V"] = len(views["names"])
            sizes["D"] = int(views["feature_dim"])
            chans = views.get("channels") or []
            if chans and sum(int(c["size"]) for c in chans) != sizes["D"]:
                rep.add("meta/info.json", "views.channels sizes do not sum to views.feature_dim")
        except (KeyError, TypeError, ValueError):
            rep.add("meta/info.json", "views needs names and feature_dim")
    return sizes


def _check_schema(
    file: str,
    schema: pa.Schema,
    table: str,
    sizes: dict[str, int],
    present: list[str],
    rep: ValidationReport,
) -> None:
    spec = load_table_spec(table)
    names = schema.names
    md = schema.metadata or {}
    if METADATA_KEY not in md:
        rep.add(file, "no nkbench.spec_version in the parquet key-value metadata")
    else:
        v = md[METADATA_KEY].decode()
        try:
            check_spec_version(v, file)
        except SpecError as e:
            rep.add(file, str(e).split(": ", 1)[-1])
    for col in spec.columns:
        if col.name not in names:
            if col.required:
                rep.add(file, f"required column {col.name!r} is missing")
            elif col.name in present:
                rep.add(file, f"column {col.name!r} is listed in info.json but missing")
            continue
        try:
            want = parse_arrow_type(col.type, sizes)
        except SpecError:
            continue
        got = schema.field(col.name).type
        if not got.equals(want):
            rep.add(file, f"column {col.name!r} has type {got}, the spec says {want}")
    known = {c.name for c in spec.columns}
    for n in names:
        if n not in known and n != "split":
            rep.add(file, f"column {n!r} is not in the spec")


class _Damaged(Exception):
    """A row batch of a steps file failed Arrow's full validation (its text: the problem)."""


def _read(root: Path, rel: str, rep: ValidationReport) -> pa.Table | None:
    try:
        t = pq.read_table(root / rel, partitioning=None)
    except FileNotFoundError:
        rep.add(rel, "file is missing")
    except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
        rep.add(rel, f"unreadable parquet ({str(e).splitlines()[0]})")
    else:
        problem = table_problem(t)
        if problem is None:
            return t
        rep.add(rel, problem)
    return None


def _bad_finite_rows(col: pa.ChunkedArray | pa.Array) -> np.ndarray | None:
    """Row numbers of ``col`` holding NaN/inf (None: not a float or float-list column)."""
    typ = col.type
    if pa.types.is_fixed_size_list(typ):
        arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        valid = np.asarray(arr.is_valid())
        vals = arr.flatten().to_numpy(zero_copy_only=False).reshape(-1, typ.list_size)
        bad_rows = np.flatnonzero(~np.isfinite(vals).all(axis=1))
        # Map flattened rows of valid entries back to row numbers.
        return np.flatnonzero(valid)[bad_rows] if not valid.all() else bad_rows
    if pa.types.is_floating(typ):
        v = col.to_numpy(zero_copy_only=False)
        bad_rows = np.flatnonzero(~np.isfinite(v))
        if col.null_count:
            bad_rows = np.setdiff1d(bad_rows, np.flatnonzero(~np.asarray(col.is_valid())))
        return bad_rows
    return None


def _beyond_rows(col: pa.ChunkedArray | pa.Array, limit: float) -> np.ndarray:
    """Row numbers of ``col`` (float or fixed-size float lists) with a finite value beyond
    ``limit`` in magnitude."""
    typ = col.type
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_fixed_size_list(typ):
        valid = np.asarray(arr.is_valid())
        vals = arr.flatten().to_numpy(zero_copy_only=False).reshape(-1, typ.list_size)
        rows = np.flatnonzero((np.abs(np.nan_to_num(vals)) > limit).any(axis=1))
        return np.flatnonzero(valid)[rows] if not valid.all() else rows
    v = arr.to_numpy(zero_copy_only=False).astype(float)
    return np.flatnonzero(np.abs(np.nan_to_num(v)) > limit)


def _limits(spec_name: str) -> dict[str, float]:
    """The magnitude bound of each column in metres (or m/s) of a table spec."""
    return {
        c.name: MAX_COORD_M for c in load_table_spec(spec_name).columns if c.unit in BOUNDED_UNITS
    }


class _FiniteCheck:
    """NaN/inf counts and first rows of float columns, and of values beyond their bound
    (``limits``: columns in metres), fed a table in row batches."""

    def __init__(self, columns: list[str], limits: dict[str, float] | None = None) -> None:
        self.columns = columns
        self.limits = {c: v for c, v in (limits or {}).items() if c in columns}
        self.count = {c: 0 for c in columns}
        self.first: dict[str, int] = {}
        self.beyond = {c: 0 for c in columns}
        self.first_beyond: dict[str, int] = {}

    def add(self, table: pa.Table | pa.RecordBatch, offset: int = 0) -> None:
        for name in self.columns:
            if name not in table.column_names:
                continue
            bad_rows = _bad_finite_rows(table.column(name))
            if bad_rows is None:
                continue
            if len(bad_rows):
                self.count[name] += len(bad_rows)
                self.first.setdefault(name, offset + int(bad_rows[0]))
            if name in self.limits:
                far = _beyond_rows(table.column(name), self.limits[name])
                if len(far):
                    self.beyond[name] += len(far)
                    self.first_beyond.setdefault(name, offset + int(far[0]))

    def report(self, file: str, rep: ValidationReport, what: str = "rows") -> None:
        for name in self.columns:
            if self.count[name]:
                rep.add(
                    file,
                    f"column {name!r} has NaN/inf in {self.count[name]} {what} "
                    f"(first at row {self.first[name]})",
                )
            if self.beyond[name]:
                rep.add(
                    file,
                    f"column {name!r} has values beyond {self.limits[name]:g} m in "
                    f"{self.beyond[name]} {what} (first at row {self.first_beyond[name]})",
                )


def _finite_problems(
    file: str,
    table: pa.Table,
    columns: list[str],
    rep: ValidationReport,
    what: str = "rows",
    limits: dict[str, float] | None = None,
) -> None:
    check = _FiniteCheck(columns, limits)
    check.add(table)
    check.report(file, rep, what)


class _ValueCheck:
    """The spec's null, allowed-value and pattern rules of a table, fed in row batches."""

    def __init__(self, spec_name: str) -> None:
        self.spec = load_table_spec(spec_name)
        self.nulls = {c.name: 0 for c in self.spec.columns}
        self.values: dict[str, set] = {
            c.name: set()
            for c in self.spec.columns
            if c.allowed is not None or c.pattern is not None
        }

    def add(self, table: pa.Table | pa.RecordBatch) -> None:
        for col in self.spec.columns:
            if col.name not in table.column_names:
                continue
            c = table.column(col.name)
            self.nulls[col.name] += c.null_count
            if col.name in self.values:
                arr = c.combine_chunks() if isinstance(c, pa.ChunkedArray) else c
                self.values[col.name].update(v for v in pc.unique(arr).to_pylist() if v is not None)

    def report(self, file: str, columns: list[str], rep: ValidationReport) -> None:
        for col in self.spec.columns:
            if col.name not in columns:
                continue
            n = self.nulls[col.name]
            if n and not col.nullable and col.required:
                rep.add(file, f"column {col.name!r} has {n} nulls but is not nullable")
            if col.allowed is not None:
                bad = sorted(self.values[col.name] - set(col.allowed))
                if bad:
                    rep.add(
                        file, f"column {col.name!r} has values {bad} outside {list(col.allowed)}"
                    )
            if col.pattern is not None:
                vals = sorted(self.values[col.name], key=str)
                bad = [v for v in vals if not re.fullmatch(col.pattern, str(v))]
                if bad:
                    rep.add(
                        file, f"column {col.name!r} has values {bad[:3]} not matching {col.pattern}"
                    )


def _check_values(file: str, table: pa.Table, spec_name: str, rep: ValidationReport) -> None:
    check = _ValueCheck(spec_name)
    check.add(table)
    check.report(file, table.column_names, rep)


def _check_episodes(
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
    _check_schema(rel, schema, "episodes", sizes, info.get("columns", {}).get("episodes", []), rep)
    t = _read(root, rel, rep)
    if t is None:
        return None
    _check_values(rel, t, "episodes", rep)
    _finite_problems(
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
        _limits("episodes"),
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


def _check_steps(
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
            _check_schema(rel, pf.schema_arrow, "steps", sizes, present, rep)
            # Row batches, so a long episode is never held whole (its row group can be a
            # million steps); only the index columns are read whole.
            values = _ValueCheck("steps")
            finite = _FiniteCheck(STEP_FLOAT_COLUMNS, _limits("steps"))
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


def _check_confined(root: Path, rep: ValidationReport) -> bool:
    """Every data file the fingerprint reads is inside the dataset (no symlink out); False
    when one is not."""
    ok = True
    for sub in ("steps", "scenes", *ASSET_DIRS):
        if (root / sub).is_symlink() or (root / sub).is_dir():
            problem = confinement_problem(root, sub)
            if problem is not None:
                rep.add(sub, problem)
                ok = False
                continue
            for p in (root / sub).rglob("*"):
                if p.is_symlink():
                    rel = p.relative_to(root).as_posix()
                    problem = confinement_problem(root, rel)
                    if problem is not None:
                        rep.add(rel, problem)
                        ok = False
    return ok


def _check_scenes(root: Path, info: dict[str, Any], rep: ValidationReport) -> None:
    scenes = info.get("scenes")
    if not scenes:
        return
    for sid in scenes.get("ids", []):
        problem = component_problem(sid) or confinement_problem(root, f"scenes/{sid}")
        if problem is not None:
            rep.add("meta/info.json", f"scene id {problem}")
            continue
        d = root / "scenes" / sid
        if not d.is_dir():
            rep.add(f"scenes/{sid}", "scene directory is missing")
            continue
        # The checks the scene reader runs (eval, figures): validate refuses what they would.
        for name, problem in scene_folder_problems(d, sid)[0]:
            rep.add(f"scenes/{sid}/{name}", problem)
