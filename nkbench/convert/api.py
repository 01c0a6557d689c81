"""``convert_logs``: many flight logs in, one episode dataset out.

Each source file (or TravelUAV folder) is detected, read into a pose track, cleaned, split
into episodes and resampled. Episodes are written as they are built, source by source, after a
first pass that finds what the whole dataset shares: the lookahead spacing is one value for the
dataset (``distance:M`` gives M / fly, other rules the median step distance / fly), and so are
the view layout and the optional columns. Writing goes through :class:`DatasetWriter`, which
is atomic: an error leaves no partial dataset behind.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.atomic import note_temp
from nkbench.convert.paths import is_inside, safe_component
from nkbench.convert.source_files import (
    PER_FILE_KEYS,
    FileOutcome,
    SourceUnit,
    content_hash,
    detect_format,
    expand_sources,
    load_topic_map,
    read_track,
)
from nkbench.convert.track import LogTrack, SourceOptions
from nkbench.convert.track_to_episodes import (
    build_episodes,
    clean_track,
    parse_resample,
)
from nkbench.dataset import DatasetWriter, write_dataset_card
from nkbench.dataset.writer import check_record
from nkbench.errors import ConvertError, NkbenchError, already_exists
from nkbench.outputs import output_guard
from nkbench.spec import FLY, LOOKAHEAD_K

IMAGE_MODES = ("refs", "files", "none")
ProgressFn = Callable[[int, int, str], None]


@dataclass
class ConvertResult:
    """Summary of a conversion run (the CLI renders it as a table)."""

    out: Path | None
    files: list[FileOutcome]
    episodes: int = 0
    steps: int = 0
    spacing_m: float = 0.0
    step_rule: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[FileOutcome]:
        return [f for f in self.files if f.status == "failed"]

    @property
    def ok(self) -> bool:
        return not self.failed and self.episodes > 0


def _options(
    topic, tmap: dict[str, Any], salvage: bool, marker_topic, times_file, fast, follow=False
):
    return SourceOptions(
        follow_symlinks=follow,
        topic=topic or tmap.get("pose"),
        child_frame=tmap.get("child_frame"),
        frame=tmap.get("frame"),
        features_topic=tmap.get("features"),
        instruction_topic=tmap.get("instruction"),
        image_topics=dict(tmap.get("images") or {}),
        marker_topic=marker_topic or tmap.get("marker"),
        times_file=times_file,
        salvage=salvage,
        fast=fast,
        per_file=[
            (pattern, {PER_FILE_KEYS[k]: v for k, v in entry.items()})
            for pattern, entry in (tmap.get("files") or {}).items()
        ],
    )


def convert_logs(
    sources: Sequence[str | Path],
    out: str | Path,
    *,
    format: str = "auto",
    topic: str | None = None,
    topic_map: str | Path | dict | None = None,
    split: str = "train",
    resample: str = "none",
    keep_going: bool = False,
    salvage: bool = False,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    split_gap_s: float | None = None,
    marker_topic: str | None = None,
    times_file: str | None = None,
    fast: bool = True,
    images: str = "refs",
    license: str | None = None,  # noqa: A002 - the hub's field name
    follow_symlinks: bool = False,
) -> ConvertResult:
    """Convert flight logs into one nkbench dataset at ``out``.

    Args:
        sources: Files, folders or glob patterns.
        out: Dataset directory to create.
        format: ``auto`` (detect from content) or a source name.
        topic: Pose topic (MCAP); ``/tf:CHILD`` for a TFMessage child frame.
        topic_map: JSON file (or dict) naming pose/feature/instruction/image/marker topics.
        split: Split name for every episode, whatever the sources are (default ``train``).
        resample: ``none``, ``time:SECONDS`` or ``distance:METRES``.
        keep_going: Convert the good files when some fail (failures are listed).
        salvage: Recover readable prefixes of damaged MCAPs and drop non-finite poses.
        overwrite: Replace an existing dataset at ``out``.
        progress: ``progress(done, total, label)`` called per source.
        split_gap_s: Start a new episode after a time gap longer than this.
        marker_topic: Start a new episode at each message of this topic.
        times_file: KITTI times file.
        fast: Use the vectorised CDR fast path (off: generic decoder only).
        images: Compressed image topics as ``refs`` (``<file>#<topic>@<ns>`` references into
            the source), ``files`` (bytes copied into ``images/`` of the dataset, referenced
            by relative path) or ``none``.
        license: License the dataset card declares to the HF hub (default ``unknown``).
        follow_symlinks: Read files that symlinks inside a source folder lead out of it to
            (off: such links are skipped, and TravelUAV files linked from outside refused).

    Returns:
        A :class:`ConvertResult` with per-file outcomes.

    Raises:
        ConvertError: on the first bad file (without ``keep_going``) or when nothing converts.
    """
    out = Path(out)
    rule = parse_resample(resample)
    if not split or not all(c.islower() or c.isdigit() or c == "_" for c in split):
        raise ConvertError(f"bad --split {split!r}: use lowercase letters, digits and _")
    if out.exists() and not overwrite:
        raise ConvertError(already_exists(out))
    check_out_parent(out)
    if split_gap_s is not None and not 0 < split_gap_s < float("inf"):
        raise ConvertError(f"bad --split-gap {split_gap_s}: a positive number of seconds")
    tmap = load_topic_map(topic_map)
    gap = split_gap_s if split_gap_s is not None else tmap.get("split_gap_s")
    opts = _options(topic, tmap, salvage, marker_topic, times_file, fast, follow_symlinks)
    if images not in IMAGE_MODES:
        raise ConvertError(f"bad --images {images!r}; choose {', '.join(IMAGE_MODES)}")
    opts.images = images
    args = (out, opts, rule, gap, format, split, keep_going, overwrite, progress, resample)
    # The output guard: a second writer of --out is refused, and any failure (a full disk
    # included) is one line with nothing left behind.
    with output_guard(out):
        if images != "files":
            result = _convert(sources, *args)
        else:
            out.parent.mkdir(parents=True, exist_ok=True)
            # Image bytes are staged beside the output and removed whatever happens.
            with tempfile.TemporaryDirectory(prefix=f".{out.name}.images-", dir=out.parent) as tmp:
                opts.staging = note_temp(Path(tmp))
                result = _convert(sources, *args)
        if license:
            write_dataset_card(out, license=license)
    return result


# Tracks kept in memory between the two passes of a multi-source conversion (poses, all
# sources together); sources beyond it are read again in the writing pass.
CACHE_POSES = 1_000_000


@dataclass
class _Read:
    """One readable source after the first pass."""

    unit: SourceUnit
    fo: FileOutcome
    track: LogTrack | None  # None: dropped after pass 1, read again when writing
    records: list | None = None  # built in pass 1 with ``built_views``; final if those match
    built_views: list[str] | None = None
    warnings: list[str] = field(default_factory=list)  # the track's, before building


def _convert(
    sources, out, opts, rule, gap, format, split, keep_going, overwrite, progress, resample
) -> ConvertResult:
    """Two passes, so episodes are written as they are read and memory stays bounded.

    Pass 1 (:func:`_scan`) reads and cleans every source for what the dataset-wide header
    needs (view layout, image views, velocity column and, unless ``distance:M`` fixes the
    lookahead spacing, the median step distance). Pass 2 (:func:`_write_episodes`) builds each
    source's episodes and writes them one by one; a source whose track was not kept (beyond
    ``CACHE_POSES``) is read again. A single source is read once.
    """
    units, outcomes = expand_sources(sources, opts.follow_symlinks)
    failed = [o for o in outcomes if o.status == "failed"]
    if failed and not keep_going:
        raise ConvertError(failed[0].error)
    if not units and not outcomes:
        raise ConvertError("no sources given")
    total = len(units)
    scan = _scan(units, outcomes, opts, rule, gap, format, split, keep_going, progress)
    if progress:
        progress(total, total, "writing")
    result = ConvertResult(out=None, files=outcomes)
    spacing, basis = _lookahead_spacing(rule, scan.step_d)
    scan.step_d = []  # released before writing
    step_rule = {
        "kind": rule.kind,
        "value": rule.value,
        "description": f"{rule.describe()}; lookahead spacing_m = {basis}",
    }
    step_columns = []
    if scan.has_velocity:
        step_columns.append("velocity")
    if scan.image_views:
        step_columns.append("image_refs")
    source_info = {
        "kind": "convert",
        "description": f"converted from {scan.n_read} log(s)",
        "formats": sorted(scan.formats),
        "files": scan.n_read,
        "resample": resample,
    }
    views = None
    if scan.views is not None:
        views = dict(scan.views)
    if scan.image_views:
        source_info["image_views"] = scan.image_views
    writer = DatasetWriter(
        out,
        lookahead_k=LOOKAHEAD_K,
        fly=FLY,
        spacing_m=spacing,
        step_rule=step_rule,
        views=views,
        source=source_info,
        step_columns=tuple(step_columns),
        overwrite=overwrite,
    )
    episodes, steps = _write_episodes(
        writer, scan, outcomes, total, opts, rule, gap, format, split, keep_going
    )
    writer.close()
    result.out = out
    result.episodes = episodes
    result.steps = steps
    result.spacing_m = spacing
    result.step_rule = step_rule
    return result


@dataclass
class _Scan:
    """What pass 1 learnt about the sources, for the dataset-wide header and pass 2."""

    read: list[_Read] = field(default_factory=list)  # the readable sources, in order
    views: dict[str, Any] | None = None  # the view layout (of the first source with views)
    image_views: list[str] = field(default_factory=list)
    formats: set[str] = field(default_factory=set)
    has_velocity: bool = False
    step_d: list[np.ndarray] = field(default_factory=list)  # step distances, for the median
    n_read: int = 0


def _scan(units, outcomes, opts, rule, gap, format, split, keep_going, progress) -> _Scan:
    """Pass 1 over ``units``; each source's outcome is appended to ``outcomes``."""
    scan = _Scan()
    read = scan.read
    views_from: Path | None = None
    need_median = rule.kind != "distance"
    ids: set[str] = set()
    held = 0
    total = len(units)
    for i, unit in enumerate(units):
        if progress:
            progress(i, total, unit.name)
        fo = FileOutcome(unit.name)
        try:
            if format == "auto" and unit.from_folder and detect_format(unit.path) is None:
                fo.status = "skipped"
                fo.error = "not a recognised log format"
                outcomes.append(fo)
                continue
            fmt, track = read_track(unit.path, format, opts)
            fo.format = fmt
            fo.poses = track.n
            track = clean_track(track, opts.salvage)
            if track.views is not None:
                if scan.views is None:
                    scan.views, views_from = track.views, unit.path
                elif _layout(track.views) != _layout(scan.views):
                    raise ConvertError(
                        f"{unit.path}: view feature layout {_layout(track.views)} (views x "
                        f"features) differs from {_layout(scan.views)} of {views_from}, the "
                        "first source with view features; one dataset has one layout: convert "
                        "them into separate datasets"
                    )
            scan.n_read += 1
            fo.details = dict(track.meta)
            scan.formats.add(fmt)
            for v in track.images:
                safe_component(v, "image view name", str(unit.path))
                if v not in scan.image_views:
                    scan.image_views.append(v)
            entry = _Read(unit, fo, track, warnings=list(track.warnings))
            if need_median:
                # Episodes as pass 2 will build them (positions do not depend on the views).
                try:
                    recs = _episodes(
                        unit, track, split, rule, gap, list(scan.image_views), opts.follow_symlinks
                    )
                except NkbenchError as e:
                    if not keep_going:
                        raise
                    fo.status, fo.error = "failed", str(e)
                    outcomes.append(fo)
                    continue
                _step_lengths(recs, ids, scan.step_d)
                entry.records, entry.built_views = recs, list(scan.image_views)
            scan.has_velocity |= track.velocities is not None
            held += track.n
            read.append(entry)
            # Keep recent tracks while they fit; a dropped one is read again when writing.
            while held > CACHE_POSES and len(read) > 1:
                old = next((e for e in read if e.track is not None), None)
                if old is None or old is entry:
                    break
                held -= old.track.n
                old.track, old.records = None, None
        except NkbenchError as e:
            if not keep_going:
                raise
            fo.status = "failed"
            fo.error = str(e)
        outcomes.append(fo)
    return scan


def _lookahead_spacing(rule: Any, step_d: list[np.ndarray]) -> tuple[float, str]:
    """The lookahead spacing (m) and how it was chosen: ``distance:M`` gives M / fly, other
    rules the median step distance / fly."""
    if rule.kind == "distance":
        return rule.value / FLY, f"distance {rule.value:g} m / fly {FLY}"
    med = float(np.median(np.concatenate(step_d))) if step_d else 0.0
    spacing = med / FLY if med > 0 else 1.0 / FLY
    return spacing, f"median step distance {med:.6g} m / fly {FLY}"


def _write_episodes(
    writer, scan, outcomes, n_units, opts, rule, gap, format, split, keep_going
) -> tuple[int, int]:
    """Pass 2: every source's episodes into ``writer``; (episodes, steps) written. The
    writer is aborted unless at least one episode is."""
    episodes = steps = 0
    ids: set[str] = set()
    with contextlib.ExitStack() as stack:
        stack.callback(writer.abort)  # dropped on success by pop_all below
        while scan.read:
            entry = scan.read.pop(0)  # released as soon as its episodes are written
            unit, fo = entry.unit, entry.fo
            if entry.records is not None and entry.built_views == scan.image_views:
                recs, track = entry.records, entry.track
            else:
                track = entry.track
                if track is None:
                    _fmt, track = read_track(unit.path, format, opts)
                    track = clean_track(track, opts.salvage)
                else:
                    track.warnings = list(entry.warnings)  # as before pass 1 built from it
                try:
                    recs = _episodes(
                        unit, track, split, rule, gap, scan.image_views, opts.follow_symlinks
                    )
                except NkbenchError as e:
                    if not keep_going:
                        raise
                    fo.status, fo.error = "failed", str(e)
                    continue
            del entry
            kept = _unique_episodes(recs, ids, track.warnings)
            del recs
            fo.episodes = len(kept)
            fo.steps = sum(r.n_steps for r in kept)
            fo.warnings = list(track.warnings)
            del track
            if opts.images == "files":
                _copy_images(kept, scan.image_views, writer.asset_dir("images"))
            while kept:
                writer.add_episode(kept.pop(0))
            episodes += fo.episodes
            steps += fo.steps
        if not episodes:
            errs = [f.error for f in outcomes if f.status == "failed"]
            detail = f": {errs[0]}" if errs else ""
            raise ConvertError(f"no episodes converted from {n_units} source(s){detail}")
        stack.pop_all()
    return episodes, steps


def _step_lengths(recs: list, ids: set, out: list) -> None:
    """Append the step lengths of the records with new ids to ``out`` (a function, so no loop
    variable keeps a record alive in the caller)."""
    for r in recs:
        if r.episode_id not in ids and r.n_steps > 1:
            d = np.linalg.norm(np.diff(r.positions, axis=0), axis=1)
            if len(d):
                out.append(d)
        ids.add(r.episode_id)


def _unique_episodes(recs: list, ids: set, warnings: list[str]) -> list:
    """The records whose episode id is new (a function, so no loop variable keeps the last
    record, and its arrays, alive while the rest is written)."""
    kept = []
    for r in recs:
        if r.episode_id in ids:
            warnings.append(f"episode {r.episode_id} duplicates an earlier one; skipped")
            continue
        ids.add(r.episode_id)
        kept.append(r)
    return kept


def _episodes(
    unit: SourceUnit, track: LogTrack, split, rule, gap, view_names: list[str], follow: bool = False
) -> list:
    recs = build_episodes(
        track,
        split=split,
        rule=rule,
        gap_s=gap,
        source=unit.name,
        source_hash=content_hash(unit.path, follow),
        view_names=view_names,
    )
    # The validator's per-step rules now, so one bad file fails alone (--keep-going)
    # instead of failing the whole dataset at write time.
    for r in recs:
        check_record(r)
    return recs


def _copy_images(records, views: list[str], asset: Path) -> None:
    """Copy the staged images steps use into ``images/<episode_id>/<view>/`` and repoint refs."""
    for r in records:
        if not r.image_refs:
            continue
        done: dict[str, str] = {}
        for row in r.image_refs:
            for j, ref in enumerate(row):
                if not ref:
                    continue
                if ref not in done:
                    rel = f"{r.episode_id}/{views[j]}/{Path(ref).name}"
                    dest = asset / rel
                    if not is_inside(dest, asset):  # names were checked; this is the backstop
                        raise ConvertError(f"image path {rel!r} would leave the dataset folder")
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(ref, dest)
                    done[ref] = f"{asset.name}/{rel}"
                row[j] = done[ref]


def check_out_parent(out: Path) -> None:
    """Refuse an --out whose parent path runs through a file (``--out FILE/sub``)."""
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConvertError(f"{out}: {parent} is a file, not a folder")
            return


def _layout(views: dict[str, Any]) -> tuple[int, int]:
    return (len(views["names"]), int(views["feature_dim"]))
