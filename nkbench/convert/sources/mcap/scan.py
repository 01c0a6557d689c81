"""One linear pass over an MCAP file (:mod:`nkbench.convert.sources.mcap.records`) feeding
the channel handlers of :mod:`nkbench.convert.sources.mcap.handlers`: chunks decompressed one
at a time, the needed channels' messages located by offset and handed over in batches.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.convert.sources.mcap.handlers import (
    FEATURE_SCHEMAS,
    IMAGE_SCHEMAS,
    STRING_SCHEMAS,
    FeatureHandler,
    Handler,
    ImageHandler,
    PoseHandler,
    TextHandler,
    TimesHandler,
    view_name_of,
)
from nkbench.convert.sources.mcap.poses import (
    KINDS,
    SCHEMA_TO_KIND,
)
from nkbench.convert.sources.mcap.records import (
    MAX_CHUNK_RATIO,
    OP_CHANNEL,
    OP_CHUNK,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    ChunkMessages,
    McapDamage,
    ReadReport,
    chunk_payload,
    chunk_prefix,
    index_chunk,
    iter_records,
    max_messages,
    parse_channel,
    parse_metadata,
    parse_schema,
    read_summary,
    walk_chunk,
)
from nkbench.convert.track import SourceOptions
from nkbench.errors import ConvertError

_LOOSE_BATCH = 4096


def _file_key(path: Path) -> str:
    import hashlib

    return hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:16]


class McapScan:
    """One pass over an MCAP file feeding channel handlers."""

    def __init__(self, path: Path, opts: SourceOptions) -> None:
        self.path = path
        self.opts = opts
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.handlers: dict[int, Handler] = {}
        self.counts: dict[int, int] = {}
        self.metadata: list[Any] = []
        self.report = ReadReport()
        self.pose_filter: set[str] | None = None  # restrict pose handlers to these topics
        self.expected: dict[int, int] = {}  # message counts from the summary, when present
        self.warnings: list[str] = []

    # -- channel selection
    def _on_schema(self, schema) -> None:
        self.schemas[schema.id] = schema

    def _on_channel(self, channel) -> None:
        if channel.id in self.channels:
            return
        self.channels[channel.id] = channel
        schema = self.schemas.get(channel.schema_id)
        name = schema.name if schema is not None else ""
        o = self.opts
        topic = channel.topic
        h: Handler | None = None
        kind = SCHEMA_TO_KIND.get(name)
        if kind is not None and (self.pose_filter is None or topic in self.pose_filter):
            h = PoseHandler(
                self.path,
                channel,
                schema,
                KINDS[kind.name],
                o.child_frame,
                o.fast,
                self.expected.get(channel.id, 0),
            )
        elif topic == o.features_topic or (o.features_topic is None and name in FEATURE_SCHEMAS):
            h = FeatureHandler(self.path, channel, schema)
        elif topic == o.instruction_topic or (
            o.instruction_topic is None and name in STRING_SCHEMAS and "instruction" in topic
        ):
            h = TextHandler(self.path, channel, schema)
        elif topic == o.marker_topic:
            h = TimesHandler(self.path, channel, schema)
        elif (name in IMAGE_SCHEMAS or topic in o.image_topics.values()) and o.images != "none":
            view = {t: v for v, t in o.image_topics.items()}.get(topic) or view_name_of(topic)
            staging = o.staging / _file_key(self.path) / view if o.images == "files" else None
            h = ImageHandler(self.path, channel, schema, staging)
        if h is not None:
            self.handlers[channel.id] = h

    # -- the pass
    def run(self) -> None:
        size = self.path.stat().st_size
        got = read_summary(self.path)
        if got is not None and got[1] is not None:
            if got[1].statistics is not None:
                # Only a preallocation hint, bounded by what the file can hold: a lying
                # statistics record (2^40 messages) must not allocate terabytes.
                cap = max_messages(got[1], size)
                self.expected = {
                    ch: min(max(int(c), 0), cap)
                    for ch, c in got[1].statistics.channel_message_counts.items()
                }
            # Channels known up front survive a damaged chunk that held their first record.
            for schema in got[1].schemas.values():
                self._on_schema(schema)
            for channel in got[1].channels.values():
                self._on_channel(channel)
        pending: dict[int, tuple[list, list, list]] = {}
        loose = bytearray()

        def flush_loose() -> None:
            nonlocal loose
            if not pending:
                return
            data = bytes(loose)
            buf = np.frombuffer(data, dtype=np.uint8)
            for ch, (s, e, t) in pending.items():
                self.handlers[ch].feed(
                    data, buf, np.asarray(s, np.int64), np.asarray(e, np.int64), np.asarray(t)
                )
            pending.clear()
            loose = bytearray()

        # A chunk is decoded once the MessageIndex records that follow it have been seen.
        chunk: list = []

        def flush_chunk() -> None:
            if chunk:
                body, offset, indexes = chunk
                chunk.clear()
                self._chunk(body, offset, indexes)

        with open(self.path, "rb") as f:
            try:
                for op, body, offset in iter_records(f, size, self.report):
                    if op == OP_MESSAGE_INDEX and chunk:
                        chunk[2].append(body)
                        continue
                    flush_chunk()
                    if op == OP_CHUNK:
                        flush_loose()
                        chunk[:] = [body, offset, []]
                    elif op == OP_MESSAGE:
                        ch, _seq, lt = _unpack_msg(body)
                        self.counts[ch] = self.counts.get(ch, 0) + 1
                        if ch in self.handlers:
                            base = len(loose)
                            loose += body[22:]
                            s, e, t = pending.setdefault(ch, ([], [], []))
                            s.append(base)
                            e.append(len(loose))
                            t.append(lt)
                            if sum(len(v[0]) for v in pending.values()) >= _LOOSE_BATCH:
                                flush_loose()
                    elif op == OP_SCHEMA:
                        self._on_schema(parse_schema(body, offset))
                    elif op == OP_CHANNEL:
                        self._on_channel(parse_channel(body, offset))
                    elif op == OP_METADATA:
                        self.metadata.append(parse_metadata(body, offset))
                flush_chunk()
                flush_loose()
            except McapDamage as d:
                flush_chunk()
                flush_loose()
                if self.opts.salvage and d.kind == "truncated":
                    self._salvage_cut_record(f, d.offset, size)
                self._damaged(d, size)

    def _salvage_cut_record(self, f, offset: int, size: int) -> None:
        """A record cut off by the end of the file: if it is a chunk, decode its prefix."""
        f.seek(offset)
        head = f.read(9)
        if len(head) < 9 or head[0] != OP_CHUNK:
            return
        self._salvage_chunk(f.read(size - offset - 9), offset, "cut off by the end of the file")
        self._salvaged_at = offset

    def _salvage_chunk(self, body: bytes, offset: int, why: str) -> None:
        """Feed the readable prefix of a damaged chunk and say what was recovered and lost."""
        try:
            # The prefix may not exceed what a chunk of this many bytes can expand to.
            data, start, end, usize = chunk_prefix(body, offset, len(body) * MAX_CHUNK_RATIO)
        except McapDamage as d:
            self.warnings.append(f"skipped a damaged chunk ({d.detail})")
            return
        before = dict(self.counts)
        found = walk_chunk(
            data, self.handlers, self.counts, self._on_schema, self._on_channel, offset, True
        )
        got = sum(self.counts.values()) - sum(before.values())
        times = [t for ts in found.times.values() for t in ts]
        self._feed(data, found)
        share = len(data) / usize if usize else 0.0
        if times:
            t0, t1 = min(times), max(times)
            lost_s = max(end - t1, 0) / 1e9
            lost_n = int(round(got * (1 - share) / share)) if 0 < share < 1 else 0
            self.warnings.append(
                f"salvaged the readable prefix of a chunk at byte {offset} ({why}): "
                f"recovered {got} messages ({(t1 - t0) / 1e9:.3f} s of log time, {100 * share:.1f}% of the chunk); lost "
                f"about {lost_n} messages (the last {lost_s:.3f} s of the chunk)"
            )
        else:
            self.warnings.append(
                f"salvaged the readable prefix of a chunk at byte {offset} ({why}): "
                f"recovered 0 messages ({100 * share:.1f}% of the chunk decoded); lost its "
                f"{max(end - start, 0) / 1e9:.3f} s of log time"
            )

    def _chunk(self, body: bytes, offset: int, indexes: list[bytes]) -> None:
        try:
            data, _s, _e = chunk_payload(body, offset)
        except McapDamage as d:
            if not self.opts.salvage:
                raise
            if d.kind == "corrupt" and "decompress" in d.detail:
                self._salvage_chunk(body, offset, "its compressed stream is damaged")
                return
            self.warnings.append(f"skipped a damaged chunk ({d.detail})")
            return
        found = None
        if indexes and all(
            struct.unpack_from("<H", ib, 0)[0] in self.channels for ib in indexes if len(ib) >= 2
        ):
            found = index_chunk(data, indexes, self.handlers, self.counts)
        if found is None:  # no (usable) index: walk the records one by one
            found = walk_chunk(
                data, self.handlers, self.counts, self._on_schema, self._on_channel, offset
            )
        self._feed(data, found)

    def _feed(self, data: bytes, found: ChunkMessages) -> None:
        """Hand each channel's messages that a chunk walk or index found to its handler."""
        if not found.offsets:
            return
        buf = np.frombuffer(data, dtype=np.uint8)
        for ch, offs in found.offsets.items():
            self.handlers[ch].feed(
                data,
                buf,
                np.asarray(offs, dtype=np.int64),
                np.asarray(found.ends[ch], dtype=np.int64),
                np.asarray(found.times[ch], dtype=np.int64),
            )

    def _damaged(self, d: McapDamage, size: int) -> None:
        if d.kind == "crc" and d.offset and "data section" in d.detail:
            if self.opts.salvage:
                self.warnings.append(d.detail + "; kept every message that decoded")
                return
            raise ConvertError(
                f"{self.path}: corrupt MCAP: {d.detail}; pass --salvage to keep what decodes"
            )
        if d.offset <= 8 and d.kind == "corrupt":
            raise ConvertError(f"{self.path}: {d.detail}")
        if not self.opts.salvage:
            what = "truncated" if d.kind == "truncated" else "corrupt"
            raise ConvertError(
                f"{self.path}: {what} MCAP: {d.detail} (readable up to byte {d.offset} of "
                f"{size}); pass --salvage to recover the readable prefix"
            )
        if getattr(self, "_salvaged_at", None) == d.offset:
            return  # the chunk salvage above already said what was recovered and lost
        lost = size - d.offset
        self.warnings.append(
            f"salvaged the readable prefix: {d.detail}; lost {lost} of {size} bytes "
            f"({100.0 * lost / max(size, 1):.1f}%) after byte {d.offset}"
        )

    def topic_counts(self) -> list[tuple[str, str, int]]:
        rows = []
        for ch, c in sorted(self.channels.items()):
            schema = self.schemas.get(c.schema_id)
            rows.append((c.topic, schema.name if schema else "", self.counts.get(ch, 0)))
        return rows


def _unpack_msg(body: bytes) -> tuple[int, int, int]:
    return struct.unpack_from("<HIQ", body, 0)
