"""The sources of a conversion: SRC arguments expanded into files and TravelUAV folders,
each one's format detected from its content, topic map files read and checked, one source
read into a raw pose track (and that track summarised for ``nkbench inspect``)."""

from __future__ import annotations

import glob
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.convert.paths import is_inside, safe_component, walk_files
from nkbench.convert.quiet import captured
from nkbench.convert.sources import FORMATS, SOURCES, load_all
from nkbench.convert.sources.traveluav_folder import is_episode_dir
from nkbench.convert.track import LogTrack, SourceOptions
from nkbench.dataset import file_sha256
from nkbench.errors import ConvertError, NkbenchError

DETECT_ORDER = ("mcap", "ulog", "traveluav", "euroc", "tum", "kitti")
TOPIC_MAP_KEYS = {
    "pose",
    "child_frame",
    "frame",
    "features",
    "instruction",
    "images",
    "marker",
    "split_gap_s",
    "files",
}
# Keys a topic map's per-file entry ("files": {GLOB: {...}}) may set, and the reader option
# each one replaces.
PER_FILE_KEYS = {
    "pose": "topic",
    "child_frame": "child_frame",
    "frame": "frame",
    "features": "features_topic",
    "instruction": "instruction_topic",
    "images": "image_topics",
    "marker": "marker_topic",
}
_HEAD = 4096


@dataclass
class FileOutcome:
    """What happened to one source."""

    source: str
    format: str = ""
    status: str = "ok"  # ok | failed | skipped
    episodes: int = 0
    poses: int = 0
    steps: int = 0
    warnings: list[str] = field(default_factory=list)
    error: str = ""
    details: dict[str, Any] = field(default_factory=dict)


@dataclass
class SourceUnit:
    """One source to read: a file, or a TravelUAV episode folder."""

    path: Path
    name: str
    from_folder: bool


def detect_format(path: Path) -> str | None:
    """The source format of a file or folder from its content (None when unknown)."""
    load_all()
    head = b""
    if path.is_file():
        with open(path, "rb") as f:
            head = f.read(_HEAD)
    for name in DETECT_ORDER:
        if SOURCES.get(name).detect(path, head):
            return name
    return None


def expand_sources(
    sources: Sequence[str | Path], follow_symlinks: bool = False
) -> tuple[list[SourceUnit], list[FileOutcome]]:
    """Files and TravelUAV folders named by SRC arguments (files, folders or globs).

    Inside a folder, symlinks to outside it are skipped (listed as skipped) unless
    ``follow_symlinks``; a folder reached twice through links is walked once.
    """
    units: list[SourceUnit] = []
    missing: list[FileOutcome] = []
    seen: set[Path] = set()
    walked: set[tuple[int, int]] = set()

    def add(p: Path, name: str, from_folder: bool) -> None:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            units.append(SourceUnit(p, name, from_folder))

    for src in sources:
        s = str(src)
        if any(c in s for c in "*?["):
            hits = sorted(glob.glob(s, recursive=True))
            if not hits:
                missing.append(FileOutcome(s, status="failed", error=f"{s}: no match"))
            for h in hits:
                p = Path(h)
                if p.is_dir():
                    _walk(p, p.name, add, p, follow_symlinks, walked, missing)
                else:
                    add(p, p.name, False)
            continue
        p = Path(s)
        if not p.exists():
            missing.append(FileOutcome(s, status="failed", error=f"{s}: no such file or folder"))
        elif p.is_dir():
            _walk(p, p.resolve().name, add, p, follow_symlinks, walked, missing)
        else:
            add(p, p.name, False)
    return units, missing


def _walk(root: Path, label: str, add, top: Path, follow: bool, walked: set, skipped) -> None:
    try:
        st = root.stat()
    except OSError:
        return
    if (st.st_dev, st.st_ino) in walked:  # a symlink loop, or a folder linked twice
        return
    walked.add((st.st_dev, st.st_ino))
    if is_episode_dir(root):
        add(root, label, False)
        return
    try:
        children = sorted(root.iterdir())
    except OSError as e:
        skipped.append(FileOutcome(label, status="skipped", error=f"unreadable folder ({e})"))
        return
    for child in children:
        if child.name.startswith("."):
            continue
        name = f"{label}/{child.name}"
        if child.is_symlink() and not follow and not is_inside(child, top):
            skipped.append(
                FileOutcome(
                    name,
                    status="skipped",
                    error="symlink to outside the source folder (pass --follow-symlinks)",
                )
            )
            continue
        if child.is_dir():
            if is_episode_dir(child):
                cst = child.stat()
                if (cst.st_dev, cst.st_ino) not in walked:
                    walked.add((cst.st_dev, cst.st_ino))
                    add(child, name, True)
            else:
                _walk(child, name, add, top, follow, walked, skipped)
        elif child.is_file():
            add(child, name, True)


def content_hash(path: Path, follow_symlinks: bool = False) -> str:
    """'sha256:<hex>' of a file, or of a folder's files (relative path, then bytes)."""
    if path.is_file():
        return file_sha256(path)
    h = hashlib.sha256()
    for p in walk_files(path, follow_symlinks):
        rel = p.relative_to(path).as_posix()
        h.update(rel.encode("utf-8", "surrogateescape") + b"\0")
        h.update(p.read_bytes())
    return "sha256:" + h.hexdigest()


def load_topic_map(path: str | Path | dict | None, where: str = "topic map") -> dict[str, Any]:
    """Read a topic-map JSON file (see examples/topic_map.json); unknown keys are errors."""
    if path is None:
        return {}
    if isinstance(path, dict):
        data = path
    else:
        where = str(path)
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConvertError(f"{where}: topic map not found") from None
        except (OSError, json.JSONDecodeError) as e:
            raise ConvertError(f"{where}: unreadable topic map ({e})") from None
    if not isinstance(data, dict):
        raise ConvertError(f"{where}: a topic map is a JSON object")
    bad = sorted(set(data) - TOPIC_MAP_KEYS)
    if bad:
        raise ConvertError(
            f"{where}: unknown topic-map keys {bad}; known: {sorted(TOPIC_MAP_KEYS)}"
        )
    if "frame" in data and data["frame"] not in ("enu", "ned"):
        raise ConvertError(f"{where}: frame must be 'enu' or 'ned'")
    if "images" in data:
        if not isinstance(data["images"], dict):
            raise ConvertError(f"{where}: images maps view names to topics")
        for view, topic in data["images"].items():
            # View names become folders under --out/images/: one plain component only.
            safe_component(view, "image view name", where)
            if not isinstance(topic, str):
                raise ConvertError(f"{where}: images[{view!r}] must be a topic name (a string)")
    for key in ("pose", "child_frame", "features", "instruction", "marker"):
        if key in data and data[key] is not None and not isinstance(data[key], str):
            raise ConvertError(f"{where}: {key} must be a string")
    files = data.get("files")
    if files is not None:
        if not isinstance(files, dict) or not all(isinstance(v, dict) for v in files.values()):
            raise ConvertError(f"{where}: files maps path globs to topic-map entries (objects)")
        for pattern, entry in files.items():
            bad = sorted(set(entry) - set(PER_FILE_KEYS))
            if bad:
                raise ConvertError(
                    f"{where}: files[{pattern!r}]: unknown keys {bad}; "
                    f"known: {sorted(PER_FILE_KEYS)}"
                )
            load_topic_map(entry, f"{where}: files[{pattern!r}]")
    if "split_gap_s" in data and data["split_gap_s"] is not None:
        g = data["split_gap_s"]
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 < g < float("inf"):
            raise ConvertError(f"{where}: split_gap_s must be a positive number of seconds")
    return data


def read_track(path: Path, fmt: str, opts: SourceOptions) -> tuple[str, LogTrack]:
    """Detect (if ``fmt`` is auto) and read one source into a raw pose track."""
    load_all()
    opts = opts.for_path(path)
    if fmt == "auto":
        found = detect_format(path)
        if found is None:
            raise ConvertError(
                f"{path}: unrecognised log format (not MCAP, ULog, TravelUAV, EuRoC, TUM or "
                "KITTI); pass --format"
            )
        fmt = found
    elif fmt not in FORMATS:
        raise ConvertError(f"unknown --format {fmt!r}; choose auto or one of {', '.join(FORMATS)}")
    source = SOURCES.get(fmt)
    if fmt == "traveluav" and not path.is_dir():
        raise ConvertError(f"{path}: a TravelUAV episode is a folder")
    if fmt != "traveluav" and path.is_dir():
        raise ConvertError(f"{path}: is a folder, not a {fmt} file")
    # Third-party parsers (pyulog, mcap, protobuf) print and warn on damaged input; what they
    # say becomes part of nkbench's own warning or error line instead of reaching the user.
    with captured("pyulog", "mcap", "mcap_ros2") as said:
        try:
            track = source.read(path, opts)
            error = None
        except NkbenchError as e:
            error = e
        except RecursionError:
            error = ConvertError(f"{path}: cannot read as {fmt} (nesting too deep)")
        except Exception as e:  # malformed input surfacing from a third-party parser
            error = ConvertError(f"{path}: cannot read as {fmt} ({type(e).__name__}: {e})")
    note = said.summary(f"the {fmt} reader")
    if error is not None:
        if note and isinstance(error, ConvertError) and note not in str(error):
            raise type(error)(f"{error}; {note}") from None
        raise error
    if note:
        track.warnings.append(note)
    return fmt, track


def track_summary(track: LogTrack) -> dict[str, Any]:
    """Counts and time range of a raw track (for inspect on non-MCAP sources)."""
    t = track.t_ns
    return {
        "poses": track.n,
        "start_ns": int(t.min()) if len(t) else None,
        "end_ns": int(t.max()) if len(t) else None,
        "duration_s": float((t.max() - t.min()) / 1e9) if len(t) else 0.0,
        "has_orientation": track.orientations is not None,
        "has_velocity": track.velocities is not None,
        "finite": bool(np.all(np.isfinite(track.positions))),
        "warnings": track.warnings,
        **{k: v for k, v in track.meta.items()},
    }
