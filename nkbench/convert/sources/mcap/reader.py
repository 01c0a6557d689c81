"""MCAP logs (ROS 2 CDR, JSON and protobuf message encodings).

One linear pass over the file (:mod:`nkbench.convert.sources.mcap.scan`, over the records of
:mod:`nkbench.convert.sources.mcap.records`): chunks are decompressed one at a time, the
messages of the channels we need are located by offset and handed in batches to per-channel
handlers (:mod:`nkbench.convert.sources.mcap.handlers`). Pose channels of the common fixed-layout types decode with
the vectorised CDR walker; everything else goes through the generic decoders
(``mcap_ros2``, ``mcap_protobuf``, ``json``). Memory stays bounded by one chunk plus the
compact numpy arrays of what was extracted. This module chooses the pose topic and builds
the track (``McapSource``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nkbench.convert.frames import geodetic_track, to_enu
from nkbench.convert.sources import SOURCES, LogWriter
from nkbench.convert.sources.mcap.handlers import (
    FeatureHandler,
    ImageHandler,
    PoseHandler,
    TextHandler,
    TimesHandler,
    view_name_of,
)
from nkbench.convert.sources.mcap.poses import SCHEMA_TO_KIND
from nkbench.convert.sources.mcap.records import read_summary
from nkbench.convert.sources.mcap.scan import McapScan
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from nkbench.convert.track import LogTrack, SourceOptions
from nkbench.errors import ConvertError

_BLOCK = 65536


def _describe_topics(rows) -> str:
    return ", ".join(f"{t} ({s or 'no schema'}, {n} msgs)" for t, s, n in rows)


def _split_topic(topic: str | None, child: str | None) -> tuple[str | None, str | None]:
    if topic and ":" in topic:
        t, c = topic.split(":", 1)
        return t, c or child
    return topic, child


def _pose_candidates_from_summary(path: Path, opts: SourceOptions) -> set[str] | None:
    """Pick the pose topic up front from the summary section, so only it is decoded."""
    got = read_summary(path)
    if got is None or got[1] is None or got[1].statistics is None:
        return None
    summary = got[1]
    counts = summary.statistics.channel_message_counts
    pose, geo = [], []
    for cid, c in summary.channels.items():
        s = summary.schemas.get(c.schema_id)
        kind = SCHEMA_TO_KIND.get(s.name if s else "")
        if kind is None or kind.needs_child:
            continue
        (pose if kind.klass == "pose" else geo).append((c.topic, s.name, counts.get(cid, 0)))
    best = pose or geo
    if len(best) == 1:
        return {best[0][0]}
    if len(best) > 1:  # ambiguous: say so before decoding anything
        listed = ", ".join(f"{t} ({n}, {k} msgs)" for t, n, k in best)
        raise ConvertError(
            f"{path}: several pose topics: {listed}; choose one with --topic NAME "
            "(or 'pose' in a --topic-map file)"
        )
    return None


@SOURCES.register("mcap", "MCAP logs: ROS 2 CDR, JSON or protobuf pose/odometry/tf/GNSS topics")
class McapSource:
    """Reads MCAP files into a pose track."""

    name = "mcap"

    @staticmethod
    def detect(path: Path, head: bytes) -> bool:
        from nkbench.convert.sources.mcap.records import MAGIC

        return head.startswith(MAGIC)

    @staticmethod
    def read(path: Path, opts: SourceOptions) -> LogTrack:
        topic, child = _split_topic(opts.topic, opts.child_frame)
        o = SourceOptions(**{**opts.__dict__, "topic": topic, "child_frame": child})
        scan = McapScan(path, o)
        if topic is not None:
            scan.pose_filter = {topic}
        else:
            scan.pose_filter = _pose_candidates_from_summary(path, o)
        scan.run()
        return _build_track(path, scan, o)


def _choose_pose(path: Path, scan: McapScan, opts: SourceOptions) -> PoseHandler:
    rows = scan.topic_counts()
    poses = {ch: h for ch, h in scan.handlers.items() if isinstance(h, PoseHandler)}
    if opts.topic is not None:
        match = [h for h in poses.values() if h.channel.topic == opts.topic]
        if not match:
            known = [r for r in rows if r[0] == opts.topic]
            if known:
                raise ConvertError(
                    f"{path}: topic {opts.topic} has schema {known[0][1]!r}, which carries no "
                    "pose nkbench can read"
                )
            raise ConvertError(
                f"{path}: no topic {opts.topic}; topics: {_describe_topics(rows) or '(none)'}"
            )
        return match[0]
    auto = [h for h in poses.values() if not h.kind.needs_child]
    local = [h for h in auto if h.kind.klass == "pose"]
    best = local or [h for h in auto if h.kind.klass == "geodetic"]
    if not best:
        tf = [h for h in poses.values() if h.kind.needs_child]
        hint = (
            f"; a TFMessage topic needs a child frame: --topic {tf[0].channel.topic}:CHILD"
            if tf
            else ""
        )
        raise ConvertError(
            f"{path}: no pose topic found{hint}; topics: {_describe_topics(rows) or '(none)'}"
        )
    if len(best) > 1:
        listed = ", ".join(
            f"{h.channel.topic} ({h.schema.name}, {scan.counts.get(ch, 0)} msgs)"
            for ch, h in poses.items()
            if h in best
        )
        raise ConvertError(
            f"{path}: several pose topics: {listed}; choose one with --topic NAME "
            "(or 'pose' in a --topic-map file)"
        )
    return best[0]


def _build_track(path: Path, scan: McapScan, opts: SourceOptions) -> LogTrack:
    h = _choose_pose(path, scan, opts)
    topic = h.channel.topic
    if h.kind.needs_child and opts.child_frame is None:
        seen = ", ".join(sorted(h.children)) or "(none)"
        raise ConvertError(
            f"{path}: topic {topic} is a TFMessage; name the child frame with --topic "
            f"{topic}:CHILD (child frames: {seen})"
        )
    log_ns, stamp_ns, vals = h.arrays()
    if len(log_ns) == 0:
        what = (
            f"no transform with child frame {opts.child_frame!r}"
            if h.kind.needs_child and scan.counts.get(h.channel.id, 0)
            else "no messages"
        )
        raise ConvertError(f"{path}: pose topic {topic} has {what} (empty episode)")
    use_stamp = bool(np.all(stamp_ns > 0))
    t_ns = stamp_ns if use_stamp else log_ns
    # Offset that moves other channels' log times onto the pose clock.
    shift = int(np.median(stamp_ns[:100_000] - log_ns[:100_000])) if use_stamp else 0
    frame = opts.frame or h.kind.frame
    if h.kind.klass == "geodetic":
        positions = geodetic_track(vals[:, 0], vals[:, 1], vals[:, 2], t_ns)
        orientations = None
        velocities = None
    else:
        has_vel = vals.shape[1] == 10
        # Convert in place, block by block, so large logs need no full-size temporaries.
        for a in range(0, len(vals), _BLOCK):
            b = vals[a : a + _BLOCK]
            p, q, v = to_enu(b[:, 0:3], b[:, 3:7], b[:, 7:10] if has_vel else None, frame)
            b[:, 0:3] = p
            b[:, 3:7] = q
            if has_vel:
                b[:, 7:10] = v
        positions = vals[:, 0:3]
        orientations = None if np.all(np.isnan(vals[:, 3])) else vals[:, 3:7]
        velocities = vals[:, 7:10] if has_vel and not np.all(np.isnan(vals[:, 7])) else None
    track = LogTrack(
        path=path,
        t_ns=t_ns,
        positions=positions,
        orientations=orientations,
        velocities=velocities,
        warnings=list(scan.warnings),
    )
    track.meta = {
        "topic": topic,
        "schema": h.schema.name if h.schema else "",
        "encoding": h.channel.message_encoding,
        "decoder": "fast"
        if h.fast_used and not h.generic_used
        else ("generic" if not h.fast_used else "fast+generic"),
        "messages": int(scan.counts.get(h.channel.id, 0)),
        "frame": frame,
        "clock": "header stamp" if use_stamp else "log time",
    }
    _attach_extras(track, scan, opts, shift)
    return track


def _attach_extras(track: LogTrack, scan: McapScan, opts: SourceOptions, shift: int) -> None:
    meta = {m.name: m.metadata for m in scan.metadata}
    ep = meta.get("nkbench.episode") or next((m for m in meta.values() if "instruction" in m), {})
    track.instruction = ep.get("instruction", "") or ""
    track.target_category = ep.get("target_category") or None
    track.target_description = ep.get("target_description") or None
    track.scene_id = ep.get("scene_id") or None
    if ep.get("target_position"):
        track.target_position = np.asarray(json.loads(ep["target_position"]), dtype=np.float64)
    views_meta = meta.get("nkbench.views")
    images: dict[str, tuple[np.ndarray, list[str]]] = {}
    src = track.path.name
    topic_to_view = {t: v for v, t in opts.image_topics.items()}
    for h in scan.handlers.values():
        topic = h.channel.topic
        if isinstance(h, TextHandler) and h.values and not track.instruction:
            track.instruction = next((v for v in h.values if v), "")
        elif isinstance(h, FeatureHandler) and h.rows:
            if track.features is not None:
                track.warnings.append(f"ignored a second feature topic {topic}")
                continue
            track.features = np.concatenate(h.rows)
            track.feature_t_ns = np.concatenate(h.times) + shift
            v, d = h.shape
            if views_meta:
                track.views = {
                    "names": json.loads(views_meta["names"]),
                    "feature_dim": int(views_meta["feature_dim"]),
                    "channels": json.loads(views_meta.get("channels", "[]")),
                }
            else:
                track.views = {
                    "names": [f"view{i}" for i in range(v)],
                    "feature_dim": d,
                    "channels": [{"name": "feature", "size": d, "description": f"from {topic}"}],
                }
            if len(track.views["names"]) * int(track.views["feature_dim"]) != v * d:
                raise ConvertError(
                    f"{track.path}: feature topic {topic} has {v}x{d} values, its view "
                    "metadata says otherwise"
                )
        elif isinstance(h, ImageHandler):
            t = h.all()
            view = topic_to_view.get(topic) or view_name_of(topic)
            refs = h.files if h.staging is not None else [f"{src}#{topic}@{x}" for x in t.tolist()]
            images[view] = (t + shift, refs)
        elif isinstance(h, TimesHandler) and topic == opts.marker_topic:
            track.markers_ns = h.all() + shift
    track.images = images


McapSource.writer = LogWriter(".mcap", write_pose_mcap, episode=True)
