"""Hostile MCAP files: lying summaries cost nothing, salvage recovers cut chunks."""

from __future__ import annotations

import struct
import tracemalloc

import pytest
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.convert import convert_logs
from nkbench.convert.log_inspect import inspect_log
from nkbench.convert.sources.mcap.records import (
    OP_FOOTER,
    OP_STATISTICS,
    ReadReport,
    iter_records,
)
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from tests.convert.conftest import assert_valid, flight


def _lying_statistics(src, dst, claim: int = 2**40):
    """Copy ``src`` with its Statistics record claiming ``claim`` messages on every channel."""
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        for op, _body, off in iter_records(f, len(data), ReadReport(), check_crc=False):
            at = off + 9
            if op == OP_STATISTICS:
                struct.pack_into("<Q", data, at, claim)
                # channel_message_counts: u32 byte length, then (u16 channel, u64 count)...
                p = at + 8 + 2 + 4 + 4 + 4 + 4 + 8 + 8
                (n,) = struct.unpack_from("<I", data, p)
                for e in range(p + 4, p + 4 + n, 10):
                    struct.pack_into("<Q", data, e + 2, claim)
            elif op == OP_FOOTER:
                struct.pack_into("<I", data, at + 16, 0)  # summary CRC 0: not checked
    dst.write_bytes(bytes(data))
    return dst


def test_a_lying_statistics_record_allocates_nothing_and_inspect_counts(tmp_path):
    t, pos, q = flight(300)
    src = write_pose_mcap(tmp_path / "ok.mcap", t, pos, q)
    bad = _lying_statistics(src, tmp_path / "lie.mcap")
    tracemalloc.start()
    res = convert_logs([bad], tmp_path / "ds")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert_valid(res.out)
    assert res.steps == 300
    assert peak < 200 * 2**20  # preallocation bounded by the file's size, not 2^40
    info = inspect_log(bad)
    assert info["messages"] == 300 and info["from"] == "scan"
    assert any("claim 1099511627776 messages" in w for w in info["warnings"])
    r = CliRunner().invoke(app, ["inspect", str(bad)])
    first = r.output.splitlines()[0]
    assert r.exit_code == 0 and "300 messages" in first and "1099511627776" not in first


def _one_chunk(src, dst, compression: str):
    """Rewrite ``src`` as one chunk compressed with ``compression`` (like a short ROS 2 log)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g, chunk_size=2**30, compression=getattr(CompressionType, compression.upper()))
        w.start("ros2", "test")
        ids = {}
        for schema, channel, msg in r.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_salvage_recovers_the_readable_prefix_of_a_cut_chunk(tmp_path, compression):
    t, pos, q = flight(3000)
    src = write_pose_mcap(tmp_path / "many.mcap", t, pos, q)
    one = _one_chunk(src, tmp_path / "one.mcap", compression)
    data = one.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    res = convert_logs([cut], tmp_path / "ds", salvage=True)
    assert_valid(res.out)
    f = res.files[0]
    assert 300 < f.poses < 3000
    note = next(w for w in f.warnings if "recovered" in w)
    assert f"recovered {f.poses} messages" in note and "lost" in note and " s" in note


@pytest.mark.parametrize("damage", ["name", "cut"])
def test_a_damaged_chunk_header_is_one_line_in_inspect_and_convert(tmp_path, damage):
    # A chunk's compression name that is not UTF-8, or a chunk body cut inside its header,
    # once escaped as UnicodeDecodeError / struct.error from the chunk reader.
    from nkbench.convert.sources.mcap.records import OP_CHUNK

    t, pos, q = flight(200)
    ok = write_pose_mcap(tmp_path / "ok.mcap", t, pos, q)
    # Statistics no file can hold: inspect reads every record instead of the summary.
    src = _lying_statistics(ok, tmp_path / "lie.mcap")
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        chunks = [off for op, _b, off in iter_records(f, len(data), ReadReport()) if op == OP_CHUNK]
    at = chunks[0] + 9
    (clen,) = struct.unpack_from("<I", data, at + 28)
    if damage == "name":
        assert clen > 0  # the writer compresses (zstd or lz4)
        data[at + 32] = 0xFF
    else:  # the record claims a body too short to hold the chunk header
        struct.pack_into("<Q", data, chunks[0] + 1, 20)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = CliRunner().invoke(app, ["inspect", str(bad)])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert "Traceback" not in r.output and "chunk" in r.output
    r = CliRunner().invoke(app, ["convert", str(bad), "--out", str(tmp_path / "ds")])
    assert r.exit_code != 0 and r.output.startswith("error: ") and len(r.output.splitlines()) == 1
    assert not (tmp_path / "ds").exists()
