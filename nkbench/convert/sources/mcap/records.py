"""A linear MCAP record reader that survives damaged files.

``mcap.reader.make_reader`` fails outright on a cut-off file, and ``StreamReader`` silently
returns short chunks. This reader walks the file record by record (one record in memory at a
time), checks chunk CRCs and the data-section CRC, and reports exactly where a file stops
being readable, so the converter can refuse it or, with salvage, keep the readable prefix.
Messages inside chunks are not turned into objects: :func:`walk_chunk` returns their byte
offsets for the vectorised decoders.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Header, Metadata, Schema, Statistics

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_METADATA = 0x0C
OP_STATISTICS = 0x0B
OP_DATA_END = 0x0F

_HDR = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQ")  # channel id, sequence, log time (publish time follows)
_CHUNK_HEAD = struct.Struct("<QQQI")
MESSAGE_HEADER_BYTES = 22  # channel(2) sequence(4) log_time(8) publish_time(8)


class McapDamage(Exception):
    """The file stops being readable (cut off, corrupt chunk, bad CRC) at ``offset``."""

    def __init__(self, kind: str, offset: int, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind  # "truncated" | "crc" | "corrupt"
        self.offset = offset
        self.detail = detail


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _parse(cls, body: bytes, offset: int):
    # The library's record readers fail on lying lengths and bad text with whatever the
    # first read hits (EndOfFile, struct.error, UnicodeDecodeError); all mean damage here.
    try:
        return cls.read(_stream(body))
    except (EndOfFile, struct.error, UnicodeDecodeError, ValueError, OverflowError) as e:
        raise McapDamage(
            "corrupt",
            offset,
            f"{cls.__name__.lower()} record at byte {offset} is unreadable "
            f"({type(e).__name__}: lengths or text inside it are damaged)",
        ) from None


def parse_schema(body: bytes, offset: int = 0) -> Schema:
    return _parse(Schema, body, offset)


def parse_channel(body: bytes, offset: int = 0) -> Channel:
    return _parse(Channel, body, offset)


def parse_metadata(body: bytes, offset: int = 0) -> Metadata:
    return _parse(Metadata, body, offset)


def parse_statistics(body: bytes, offset: int = 0) -> Statistics:
    return _parse(Statistics, body, offset)


def parse_header(body: bytes, offset: int = 0) -> Header:
    return _parse(Header, body, offset)


@dataclass
class ReadReport:
    """How far a linear read got."""

    size: int = 0
    bytes_ok: int = 0
    footer: bool = False
    damage: list[McapDamage] = field(default_factory=list)


def iter_records(
    f: BinaryIO, size: int, report: ReadReport, *, check_crc: bool = True
) -> Iterator[tuple[int, bytes, int]]:
    """Yield ``(opcode, body, offset)`` for each top-level record, in file order.

    Raises:
        McapDamage: on a bad magic, a record that runs past the end of the file, or a
            data-section CRC mismatch.
    """
    report.size = size
    magic = f.read(8)
    if magic != MAGIC:
        raise McapDamage("corrupt", 0, "not an MCAP file (bad magic bytes)")
    crc = zlib.crc32(magic)
    offset = 8
    report.bytes_ok = 8
    while True:
        head = f.read(9)
        if len(head) == 0:
            raise McapDamage("truncated", offset, "file ends without a footer record")
        if len(head) < 9:
            raise McapDamage("truncated", offset, "file ends inside a record header")
        op, length = _HDR.unpack(head)
        if offset + 9 + length > size:
            raise McapDamage(
                "truncated", offset, f"record at byte {offset} runs past the end of the file"
            )
        body = f.read(length)
        if len(body) < length:
            raise McapDamage("truncated", offset, "file ends inside a record")
        if op == OP_DATA_END and check_crc and length >= 4:
            (expected,) = struct.unpack_from("<I", body, 0)
            if expected != 0 and expected != crc:
                raise McapDamage(
                    "crc",
                    offset,
                    f"data section CRC mismatch (stored {expected:#010x}, computed {crc:#010x})",
                )
        if check_crc and op != OP_DATA_END:
            crc = zlib.crc32(body, zlib.crc32(head, crc))
        yield op, body, offset
        offset += 9 + length
        report.bytes_ok = offset
        if op == OP_FOOTER:
            report.footer = True
            return


def chunk_payload(body: bytes, offset: int, *, check_crc: bool = True) -> tuple[bytes, int, int]:
    """Decompress a Chunk record body; returns (records bytes, start time, end time)."""
    try:
        start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        compression = body[32 : 32 + clen].decode()
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
    except (struct.error, UnicodeDecodeError) as e:  # a short body, a damaged name
        raise McapDamage(
            "corrupt", offset, f"chunk at byte {offset} has a damaged header ({e})"
        ) from None
    data_at = 40 + clen
    raw = body[data_at : data_at + dlen]
    if len(raw) != dlen:
        raise McapDamage("corrupt", offset, f"chunk at byte {offset} is shorter than it claims")
    try:
        if compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(raw)
        elif compression == "":
            data = raw
        else:
            raise McapDamage(
                "corrupt",
                offset,
                f"chunk at byte {offset} uses unknown compression {compression!r}",
            )
    except McapDamage:
        raise
    except Exception as e:  # zstd/lz4 raise their own error types on corrupt input
        raise McapDamage(
            "corrupt", offset, f"chunk at byte {offset} does not decompress ({e})"
        ) from None
    if len(data) != usize:
        raise McapDamage("corrupt", offset, f"chunk at byte {offset} decompressed to a wrong size")
    if check_crc and ucrc != 0:
        got = zlib.crc32(data)
        if got != ucrc:
            raise McapDamage(
                "crc",
                offset,
                f"CRC mismatch in chunk at byte {offset} (stored {ucrc:#010x}, computed {got:#010x})",
            )
    return data, start, end


SALVAGE_PIECE = 64 * 1024  # compressed bytes fed to the stream decoder at a time


def chunk_prefix(body: bytes, offset: int, size_limit: int) -> tuple[bytes, int, int, int]:
    """Decompress as much of a cut or corrupt Chunk body as its stream allows.

    zstd and lz4 frames are decoded incrementally, piece by piece, so everything before
    the cut or the damage comes out (whole blocks). Returns ``(records prefix, start time,
    end time, declared uncompressed size)``; the prefix never exceeds ``size_limit`` bytes.

    Raises:
        McapDamage: the chunk header itself is unreadable or the compression unknown.
    """
    if len(body) < 40:
        raise McapDamage("corrupt", offset, f"chunk at byte {offset}: header is cut off")
    start, end, usize, _crc = _CHUNK_HEAD.unpack_from(body, 0)
    (clen,) = struct.unpack_from("<I", body, 28)
    if 32 + clen + 8 > len(body):
        raise McapDamage("corrupt", offset, f"chunk at byte {offset}: header is cut off")
    compression = body[32 : 32 + clen].decode("utf-8", "replace")
    (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
    raw = body[40 + clen : 40 + clen + dlen]
    limit = min(int(usize), int(size_limit))
    out = bytearray()
    if compression == "":
        out += raw[:limit]
    elif compression in ("zstd", "lz4"):
        if compression == "zstd":
            import zstandard

            dec = zstandard.ZstdDecompressor().decompressobj()
        else:
            import lz4.frame

            dec = lz4.frame.LZ4FrameDecompressor()
        for i in range(0, len(raw), SALVAGE_PIECE):
            try:
                out += dec.decompress(raw[i : i + SALVAGE_PIECE])
            except Exception:  # the damage: keep what came out before it
                break
            if len(out) >= limit:
                break
        del out[limit:]
    else:
        raise McapDamage(
            "corrupt", offset, f"chunk at byte {offset} uses unknown compression {compression!r}"
        )
    return bytes(out), int(start), int(end), int(usize)


@dataclass
class ChunkMessages:
    """Message locations in one decompressed chunk, per wanted channel."""

    offsets: dict[int, list[int]] = field(default_factory=dict)  # payload start
    ends: dict[int, list[int]] = field(default_factory=dict)  # payload end
    times: dict[int, list[int]] = field(default_factory=dict)  # log time ns


def walk_chunk(
    data: bytes,
    wanted: dict[int, object],
    counts: dict[int, int],
    on_schema,
    on_channel,
    offset: int,
    partial: bool = False,
) -> ChunkMessages:
    """Find the messages of ``wanted`` channels in a chunk's records.

    Schema and channel records inside the chunk are handed to the callbacks as they come
    (``on_channel`` may add to ``wanted``). ``counts`` gets every channel's message count.
    With ``partial`` (a salvaged prefix) a cut-off last record ends the walk quietly.
    """
    out = ChunkMessages()
    n = len(data)
    pos = 0
    hdr = _HDR.unpack_from
    msg = _MSG.unpack_from
    offs, ends, times = out.offsets, out.ends, out.times
    while pos + 9 <= n:
        op, length = hdr(data, pos)
        body = pos + 9
        end = body + length
        if end > n:
            if partial:
                break
            raise McapDamage("corrupt", offset, f"chunk at byte {offset} holds a cut-off record")
        if op == OP_MESSAGE:
            ch, _seq, lt = msg(data, body)
            if ch in wanted:
                lst = offs.get(ch)
                if lst is None:
                    lst = offs[ch] = []
                    ends[ch] = []
                    times[ch] = []
                lst.append(body + MESSAGE_HEADER_BYTES)
                ends[ch].append(end)
                times[ch].append(lt)
            else:
                counts[ch] = counts.get(ch, 0) + 1
        elif op == OP_SCHEMA:
            on_schema(parse_schema(data[body:end], offset))
        elif op == OP_CHANNEL:
            on_channel(parse_channel(data[body:end], offset))
        pos = end
    for ch, lst in offs.items():
        counts[ch] = counts.get(ch, 0) + len(lst)
    return out


_INDEX_ENTRY = np.dtype([("t", "<u8"), ("o", "<u8")])
_ARANGE8 = np.arange(8)


def index_chunk(
    data: bytes, indexes: list[bytes], wanted, counts: dict[int, int]
) -> ChunkMessages | None:
    """Message locations from the MessageIndex records that follow a chunk (vectorised).

    Returns None when the indexes do not describe the chunk exactly (then walk it instead);
    ``counts`` is only updated on success.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    n = len(data)
    out = ChunkMessages()
    add: dict[int, int] = {}
    for body in indexes:
        if len(body) < 6:
            return None
        ch, nbytes = struct.unpack_from("<HI", body, 0)
        if 6 + nbytes > len(body) or nbytes % 16:
            return None
        entries = np.frombuffer(body, dtype=_INDEX_ENTRY, count=nbytes // 16, offset=6)
        add[ch] = add.get(ch, 0) + len(entries)
        if ch not in wanted or len(entries) == 0:
            continue
        o = entries["o"].astype(np.int64)
        if o.min() < 0 or o.max() + 9 + MESSAGE_HEADER_BYTES > n:
            return None
        if np.any(buf[o] != OP_MESSAGE):
            return None
        length = buf[(o + 1)[:, None] + _ARANGE8].view("<u8").reshape(-1).astype(np.int64)
        chans = buf[(o + 9)[:, None] + _ARANGE8[:2]].view("<u2").reshape(-1)
        end = o + 9 + length
        if np.any(chans != ch) or np.any(end > n) or np.any(length < MESSAGE_HEADER_BYTES):
            return None
        times = buf[(o + 15)[:, None] + _ARANGE8].view("<u8").reshape(-1).astype(np.int64)
        out.offsets[ch] = o + 9 + MESSAGE_HEADER_BYTES
        out.ends[ch] = end
        out.times[ch] = times
    for ch, c in add.items():
        counts[ch] = counts.get(ch, 0) + c
    return out


MIN_MESSAGE_RECORD_BYTES = 9 + MESSAGE_HEADER_BYTES  # opcode, length, message header
MAX_CHUNK_RATIO = 256  # uncompressed / compressed bytes a chunk is believed to reach


def max_messages(summary, size: int) -> int:
    """The most messages a file of ``size`` bytes with this summary can hold.

    A message record takes at least 31 bytes uncompressed; a chunk is believed to expand
    at most 256x. Summary statistics claiming more are lies (or damage), and neither
    preallocation nor ``inspect`` may trust them.
    """
    limit = size * MAX_CHUNK_RATIO
    idx = list(getattr(summary, "chunk_indexes", None) or [])
    if idx:
        total = sum(
            min(int(ci.uncompressed_size), int(ci.compressed_size) * MAX_CHUNK_RATIO) for ci in idx
        )
        limit = min(limit, total + size)
    return max(int(limit // MIN_MESSAGE_RECORD_BYTES), 0)


def plausible_statistics(summary, size: int) -> bool:
    """Whether the summary's statistics could be true of a file of ``size`` bytes."""
    st = getattr(summary, "statistics", None)
    if st is None:
        return False
    cap = max_messages(summary, size)
    counts = dict(st.channel_message_counts)
    return (
        0 <= st.message_count <= cap
        and all(0 <= c <= cap for c in counts.values())
        and sum(counts.values()) <= cap
        and st.message_start_time <= st.message_end_time
    )


def read_summary(path: Path):
    """The summary section via the library's seeking reader, or None if absent/unreadable."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            return header, reader.get_summary()
    except Exception:  # damaged or summary-less files fall back to a linear scan
        return None


__all__ = [
    "MAGIC",
    "ChunkMessages",
    "Footer",
    "McapDamage",
    "ReadReport",
    "chunk_payload",
    "chunk_prefix",
    "iter_records",
    "max_messages",
    "plausible_statistics",
    "parse_channel",
    "parse_metadata",
    "parse_schema",
    "read_summary",
    "walk_chunk",
]
