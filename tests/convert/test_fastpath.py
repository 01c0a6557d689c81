"""The vectorised CDR fast path decodes exactly what the generic mcap_ros2 decoder does."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.convert.sources.mcap.cdr import CdrBatch, CdrWalker, parse_ros2msg, string_values
from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.mcap.reader import McapSource
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from nkbench.convert.track import SourceOptions


@pytest.mark.parametrize(
    "message,topic",
    [
        ("pose_stamped", None),
        ("pose_with_covariance", None),
        ("odometry", None),
        ("tf", "/tf:base_link"),
        ("px4_odometry", None),
        ("px4_local_position", None),
    ],
)
def test_fast_equals_generic(tmp_path, traj, message, topic):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "a.mcap", t, pos, q, message=message, chunk_size=4096)
    fast = McapSource.read(src, SourceOptions(topic=topic, fast=True))
    slow = McapSource.read(src, SourceOptions(topic=topic, fast=False))
    assert fast.meta["decoder"] == "fast" and slow.meta["decoder"] == "generic"
    np.testing.assert_array_equal(fast.t_ns, slow.t_ns)
    np.testing.assert_array_equal(fast.positions, slow.positions)
    np.testing.assert_array_equal(fast.orientations, slow.orientations)
    if slow.velocities is not None:
        np.testing.assert_array_equal(fast.velocities, slow.velocities)


def _ros2_payloads(name: str, msgs: list[dict]) -> tuple[list[bytes], list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    s = w.register_msgdef(name, msgdef(name))
    for i, m in enumerate(msgs):
        w.write_message("/x", s, m, log_time=i)
    w.finish()
    buf.seek(0)
    out = list(make_reader(buf, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    return [m.data for _, _, m, _ in out], [d for *_, d in out]


def _batch(payloads: list[bytes]) -> CdrBatch:
    data = b"".join(payloads)
    lens = np.array([len(p) for p in payloads], dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    return CdrBatch(np.frombuffer(data, np.uint8), start, start + lens)


_text = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=0x2FF), max_size=12)
_f = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(_text, _f, _f, st.integers(0, 2**31 - 1)), min_size=1, max_size=12))
def test_posestamped_walker_matches_decoder(rows):
    """Frame ids of any length (so any alignment padding) decode like mcap_ros2."""
    name = "geometry_msgs/msg/PoseStamped"
    msgs = [
        {
            "header": {"stamp": {"sec": s, "nanosec": 7}, "frame_id": fid},
            "pose": {"position": {"x": x, "y": y, "z": -x}, "orientation": {"w": 1.0}},
        }
        for fid, x, y, s in rows
    ]
    payloads, decoded = _ros2_payloads(name, msgs)
    batch = _batch(payloads)
    wanted = [
        "header.stamp.sec",
        "header.frame_id",
        "pose.position.x",
        "pose.position.y",
        "pose.orientation.w",
    ]
    out = CdrWalker(parse_ros2msg(name, msgdef(name)), name, wanted).decode(batch)
    np.testing.assert_array_equal(out["pose.position.x"], [d.pose.position.x for d in decoded])
    np.testing.assert_array_equal(out["pose.position.y"], [d.pose.position.y for d in decoded])
    np.testing.assert_array_equal(out["header.stamp.sec"], [d.header.stamp.sec for d in decoded])
    for i, d in enumerate(decoded):
        got = string_values(
            batch.buf, out["header.frame_id"][i : i + 1], out["header.frame_id#len"][i : i + 1]
        )
        assert got == [d.header.frame_id]


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.lists(st.sampled_from(["base_link", "cam", "", "odom_x"]), max_size=4),
        min_size=1,
        max_size=8,
    )
)
def test_tf_sequences_match_decoder(children):
    """Variable-length transform sequences with nested strings walk like the decoder."""
    name = "tf2_msgs/msg/TFMessage"
    msgs = [
        {
            "transforms": [
                {
                    "header": {"frame_id": "map"},
                    "child_frame_id": c,
                    "transform": {"translation": {"x": float(i * 10 + j)}, "rotation": {"w": 1.0}},
                }
                for j, c in enumerate(cs)
            ]
        }
        for i, cs in enumerate(children)
    ]
    payloads, decoded = _ros2_payloads(name, msgs)
    wanted = ["transforms[].child_frame_id", "transforms[].transform.translation.x"]
    batch = _batch(payloads)
    out = CdrWalker(parse_ros2msg(name, msgdef(name)), name, wanted).decode(batch)
    np.testing.assert_array_equal(out["transforms#count"], [len(d.transforms) for d in decoded])
    for i, d in enumerate(decoded):
        for j, tr in enumerate(d.transforms):
            assert out[f"transforms[{j}].transform.translation.x"][i] == tr.transform.translation.x
            off = out[f"transforms[{j}].child_frame_id"][i : i + 1]
            ln = out[f"transforms[{j}].child_frame_id#len"][i : i + 1]
            assert string_values(batch.buf, off, ln) == [tr.child_frame_id]


def test_big_endian_payloads():
    """CDR_BE payloads (encapsulation byte 0) decode too."""
    import struct

    name = "geometry_msgs/msg/PoseStamped"
    fid = b"map\x00"
    body = struct.pack(">iI", 5, 6) + struct.pack(">I", len(fid)) + fid
    body += b"\x00" * ((-len(body)) % 8) + struct.pack(">7d", 1.5, -2.0, 3.0, 0, 0, 0, 1)
    out = CdrWalker(
        parse_ros2msg(name, msgdef(name)), name, ["pose.position.x", "pose.position.y"]
    ).decode(_batch([b"\x00\x00\x00\x00" + body]))
    assert out["pose.position.x"][0] == 1.5 and out["pose.position.y"][0] == -2.0


def test_generic_fallback_for_other_types(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "fix.mcap", t, pos, q, message="navsatfix")
    track = McapSource.read(src, SourceOptions())
    assert track.meta["decoder"] == "generic"


@pytest.mark.parametrize("layout", ["indexed", "no_index", "unchunked", "lz4", "uncompressed"])
def test_chunk_index_walk_and_loose_messages_agree(tmp_path, traj, layout):
    """MessageIndex lookup, the record walk and loose (unchunked) messages give the same poses."""
    from mcap.writer import IndexType, Writer

    t, pos, q = traj
    path = tmp_path / f"{layout}.mcap"
    name = "geometry_msgs/msg/PoseStamped"
    payloads, _ = _ros2_payloads(
        name,
        [
            {
                "header": {
                    "stamp": {"sec": int(x // 10**9), "nanosec": int(x % 10**9)},
                    "frame_id": "m" * (i % 5),
                },
                "pose": {
                    "position": {"x": p[0], "y": p[1], "z": p[2]},
                    "orientation": {"w": o[0], "x": o[1], "y": o[2], "z": o[3]},
                },
            }
            for i, (x, p, o) in enumerate(zip(t, pos, q, strict=True))
        ],
    )
    kw = {"chunk_size": 1500}
    if layout == "no_index":
        kw["index_types"] = IndexType.NONE
    if layout == "unchunked":
        kw["use_chunking"] = False
    if layout in ("lz4", "uncompressed"):
        from mcap.writer import CompressionType

        kw["compression"] = CompressionType.LZ4 if layout == "lz4" else CompressionType.NONE
    with open(path, "wb") as f:
        w = Writer(f, **kw)
        w.start("ros2", "test")
        sid = w.register_schema(name, "ros2msg", msgdef(name).encode())
        other = w.register_channel("/other", "cdr", sid)
        cid = w.register_channel("/uav/pose", "cdr", sid)
        for i, (x, data) in enumerate(zip(t, payloads, strict=True)):
            w.add_message(cid, log_time=int(x), data=data, publish_time=int(x))
            if i % 3 == 0:
                w.add_message(other, log_time=int(x), data=payloads[0], publish_time=int(x))
        w.finish()
    track = McapSource.read(path, SourceOptions(topic="/uav/pose"))
    assert track.meta["decoder"] == "fast" and track.meta["messages"] == len(t)
    np.testing.assert_array_equal(track.t_ns, t)
    np.testing.assert_array_equal(track.positions, pos)
