"""``inspect_log``: what a log holds, without converting it.

MCAP files are described from their summary section when present (no message is decoded);
files without one (or damaged ones) are scanned linearly, counting messages per channel.
Other formats are read and summarised as a pose track.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nkbench.convert.source_files import detect_format, read_track, track_summary
from nkbench.convert.sources.mcap.poses import FAST_KINDS, SCHEMA_TO_KIND
from nkbench.convert.sources.mcap.records import (
    OP_CHANNEL,
    OP_CHUNK,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    McapDamage,
    ReadReport,
    chunk_payload,
    iter_records,
    parse_channel,
    parse_header,
    parse_metadata,
    parse_schema,
    plausible_statistics,
    read_summary,
    walk_chunk,
)
from nkbench.convert.track import SourceOptions
from nkbench.errors import ConvertError


def _channel_row(c, schema, count: int | None) -> dict[str, Any]:
    name = schema.name if schema is not None else ""
    kind = SCHEMA_TO_KIND.get(name)
    return {
        "topic": c.topic,
        "schema": name,
        "schema_encoding": schema.encoding if schema is not None else "",
        "message_encoding": c.message_encoding,
        "messages": count,
        "pose": kind.name if kind else None,
        "fast_path": bool(
            kind
            and kind.name in FAST_KINDS
            and c.message_encoding == "cdr"
            and schema is not None
            and schema.encoding == "ros2msg"
        ),
    }


def _inspect_mcap(path: Path) -> dict[str, Any]:
    got = read_summary(path)
    size = path.stat().st_size
    if (
        got is not None
        and got[1] is not None
        and got[1].statistics is not None
        and not plausible_statistics(got[1], size)
    ):
        # Statistics no file of this size can hold: count the messages for real instead.
        st = got[1].statistics
        res = _scan_mcap(path)
        res.setdefault("warnings", []).append(
            f"the summary's statistics claim {st.message_count} messages, more than a "
            f"{size}-byte file can hold; counted by reading the file instead"
        )
        return res
    if got is not None and got[1] is not None and got[1].statistics is not None:
        header, summary = got
        st = summary.statistics
        counts = st.channel_message_counts
        return {
            "format": "mcap",
            "from": "summary",
            "profile": header.profile,
            "library": header.library,
            "messages": st.message_count,
            "start_ns": st.message_start_time,
            "end_ns": st.message_end_time,
            "duration_s": (st.message_end_time - st.message_start_time) / 1e9,
            "chunks": st.chunk_count,
            "compression": sorted({ci.compression for ci in summary.chunk_indexes}),
            "metadata": sorted({m.name for m in summary.metadata_indexes}),
            "attachments": st.attachment_count,
            "topics": [
                _channel_row(c, summary.schemas.get(c.schema_id), counts.get(cid, 0))
                for cid, c in sorted(summary.channels.items())
            ],
        }
    return _scan_mcap(path)


def _scan_mcap(path: Path) -> dict[str, Any]:
    """Fallback: a linear scan counting messages (time range from chunk/message times)."""
    schemas, channels, counts, meta = {}, {}, {}, []
    start, end = None, None
    profile = library = ""
    report = ReadReport()
    damage = None
    chunks = 0
    size = path.stat().st_size

    def span(a: int, b: int) -> None:
        nonlocal start, end
        start = a if start is None else min(start, a)
        end = b if end is None else max(end, b)

    with open(path, "rb") as f:
        try:
            for op, body, offset in iter_records(f, size, report):
                if op == OP_HEADER:
                    h = parse_header(body, offset)
                    profile, library = h.profile, h.library
                elif op == OP_SCHEMA:
                    s = parse_schema(body, offset)
                    schemas[s.id] = s
                elif op == OP_CHANNEL:
                    c = parse_channel(body, offset)
                    channels[c.id] = c
                elif op == OP_METADATA:
                    meta.append(parse_metadata(body, offset).name)
                elif op == OP_MESSAGE:
                    import struct

                    ch, _seq, lt = struct.unpack_from("<HIQ", body, 0)
                    counts[ch] = counts.get(ch, 0) + 1
                    span(lt, lt)
                elif op == OP_CHUNK:
                    chunks += 1
                    data, a, b = chunk_payload(body, offset)
                    n0 = sum(counts.values())
                    walk_chunk(
                        data,
                        {},
                        counts,
                        lambda s: schemas.__setitem__(s.id, s),
                        lambda c: channels.__setitem__(c.id, c),
                        offset,
                    )
                    if sum(counts.values()) > n0:
                        span(a, b)
        except McapDamage as d:
            if d.offset <= 8 and d.kind == "corrupt":
                raise ConvertError(f"{path}: {d.detail}") from None
            damage = {"kind": d.kind, "detail": d.detail, "readable_bytes": d.offset, "size": size}
    return {
        "format": "mcap",
        "from": "scan",
        "profile": profile,
        "library": library,
        "messages": sum(counts.values()),
        "start_ns": start,
        "end_ns": end,
        "duration_s": ((end - start) / 1e9) if start is not None else 0.0,
        "chunks": chunks,
        "metadata": sorted(set(meta)),
        "damage": damage,
        "topics": [
            _channel_row(c, schemas.get(c.schema_id), counts.get(cid, 0))
            for cid, c in sorted(channels.items())
        ],
    }


def inspect_log(path: str | Path) -> dict[str, Any]:
    """Describe one log: format, topics/schemas/encodings/counts (MCAP) and time range.

    Raises:
        ConvertError: when the path is missing or not a recognised log.
    """
    p = Path(path)
    if not p.exists():
        raise ConvertError(f"{p}: no such file or folder")
    fmt = detect_format(p)
    if fmt is None:
        raise ConvertError(f"{p}: unrecognised log format")
    if fmt == "mcap":
        out = _inspect_mcap(p)
    else:
        _, track = read_track(p, fmt, SourceOptions(salvage=True))
        out = {"format": fmt, "from": "read", **track_summary(track)}
    out["path"] = p.name
    out["size_bytes"] = p.stat().st_size if p.is_file() else None
    return out
