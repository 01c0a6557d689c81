"""Every bad input gives one clear error naming the file (and no partial dataset)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.convert import convert_logs
from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from nkbench.convert.sources.text import write_tum
from nkbench.dataset import Dataset
from nkbench.errors import ConvertError
from tests.convert.conftest import assert_valid


def _no_dataset_left(tmp_path, name="ds"):
    left = [p.name for p in tmp_path.iterdir() if p.name.startswith((name, f".{name}"))]
    assert left == [], left


def _cut(src, frac: float, dst):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * frac)])
    return dst


def test_truncated_mcap_fails_then_salvages(tmp_path, traj):
    t, pos, q = traj
    full = write_pose_mcap(tmp_path / "full.mcap", t, pos, q, chunk_size=2048)
    bad = _cut(full, 0.6, tmp_path / "cut.mcap")
    with pytest.raises(ConvertError, match=r"cut\.mcap: truncated MCAP.*--salvage"):
        convert_logs([bad], tmp_path / "ds")
    _no_dataset_left(tmp_path)
    res = convert_logs([bad], tmp_path / "ds", salvage=True)
    assert_valid(res.out)
    n = res.files[0].steps
    assert 0 < n < len(t)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos[:n], atol=1e-12)  # the prefix, unchanged
    assert any("salvaged the readable prefix" in w and "%" in w for w in res.files[0].warnings)


def _flip_in_chunk(src, dst):
    from nkbench.convert.sources.mcap.records import OP_CHUNK, ReadReport, iter_records

    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        for op, body, off in iter_records(f, len(data), ReadReport()):
            if op == OP_CHUNK:
                data[off + 9 + len(body) - 5] ^= 0xFF  # inside the compressed records
                break
    dst.write_bytes(bytes(data))
    return dst


def test_crc_mismatch(tmp_path, traj):
    t, pos, q = traj
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    from mcap.writer import CompressionType

    w = Writer(buf, chunk_size=2048, compression=CompressionType.NONE)
    s = w.register_msgdef("geometry_msgs/msg/PoseStamped", msgdef("geometry_msgs/msg/PoseStamped"))
    for i in range(len(t)):
        w.write_message(
            "/p",
            s,
            {
                "header": {"stamp": {"sec": 1, "nanosec": i}, "frame_id": "m"},
                "pose": {
                    "position": {"x": float(i), "y": 0.0, "z": 0.0},
                    "orientation": {"w": 1.0},
                },
            },
            log_time=int(t[i]),
        )
    w.finish()
    (tmp_path / "ok.mcap").write_bytes(buf.getvalue())
    bad = _flip_in_chunk(tmp_path / "ok.mcap", tmp_path / "crc.mcap")
    with pytest.raises(ConvertError, match=r"crc\.mcap: .*CRC mismatch in chunk"):
        convert_logs([bad], tmp_path / "ds")
    _no_dataset_left(tmp_path)
    res = convert_logs([bad], tmp_path / "ds", salvage=True)
    assert any("damaged chunk" in w for w in res.files[0].warnings)
    assert 0 < res.files[0].steps < len(t)


def _core_mcap(path, schema_name, schema_enc, msg_enc, schema_data=b"", payloads=()):
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = w.register_schema(schema_name, schema_enc, schema_data)
        cid = w.register_channel("/uav/pose", msg_enc, sid)
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=i, data=p, publish_time=i)
        w.finish()
    return path


def test_unknown_encoding(tmp_path):
    src = _core_mcap(
        tmp_path / "enc.mcap",
        "geometry_msgs/msg/PoseStamped",
        "ros2msg",
        "cbor",
        msgdef("geometry_msgs/msg/PoseStamped").encode(),
        [b"\x00" * 8] * 3,
    )
    with pytest.raises(
        ConvertError,
        match=r"enc\.mcap: topic /uav/pose has message encoding "
        r"'cbor'; supported",
    ):
        convert_logs([src], tmp_path / "ds")


def test_ros2idl_schema(tmp_path):
    idl = b"module geometry_msgs { module msg { struct PoseStamped { double x; }; }; };"
    src = _core_mcap(
        tmp_path / "idl.mcap",
        "geometry_msgs/msg/PoseStamped",
        "ros2idl",
        "cdr",
        idl,
        [b"\x00\x01\x00\x00" + b"\x00" * 8] * 3,
    )
    with pytest.raises(ConvertError, match=r"idl\.mcap: topic /uav/pose uses a ros2idl schema"):
        convert_logs([src], tmp_path / "ds")


def test_missing_pose_topic_lists_topics(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "p.mcap", t, pos, q)
    with pytest.raises(
        ConvertError,
        match=r"p\.mcap: no topic /nope; topics: /uav/pose "
        r"\(geometry_msgs/msg/PoseStamped, 120 msgs\)",
    ):
        convert_logs([src], tmp_path / "ds", topic="/nope")
    only_str = _core_mcap(
        tmp_path / "s.mcap",
        "std_msgs/msg/String",
        "ros2msg",
        "cdr",
        b"string data\n",
        [b"\x00\x01\x00\x00\x01\x00\x00\x00\x00"],
    )
    with pytest.raises(ConvertError, match=r"s\.mcap: no pose topic found; topics: /uav/pose"):
        convert_logs([only_str], tmp_path / "ds")


def test_ambiguous_pose_topics(tmp_path, traj):
    """Two pose topics and none named: the error lists both with counts and how to choose."""
    t, pos, q = traj
    from mcap_ros2.writer import Writer

    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef(
            "geometry_msgs/msg/PoseStamped", msgdef("geometry_msgs/msg/PoseStamped")
        )
        for i in range(10):
            for topic in ("/a", "/b") if i < 4 else ("/a",):
                w.write_message(topic, s, {"pose": {"position": {"x": float(i)}}}, log_time=i + 1)
        w.finish()
    with pytest.raises(ConvertError) as e:
        convert_logs([path], tmp_path / "ds")
    msg = str(e.value)
    assert "two.mcap: several pose topics" in msg and "--topic" in msg
    assert "/a (geometry_msgs/msg/PoseStamped, 10 msgs)" in msg
    assert "/b (geometry_msgs/msg/PoseStamped, 4 msgs)" in msg
    res = convert_logs([path], tmp_path / "ds", topic="/b")
    assert res.files[0].steps == 4


def test_nan_poses(tmp_path, traj):
    t, pos, q = traj
    pos = pos.copy()
    pos[[5, 9]] = np.nan
    src = write_pose_mcap(tmp_path / "nan.mcap", t, pos, q)
    with pytest.raises(
        ConvertError,
        match=r"nan\.mcap: 2 of 120 poses have NaN/inf values "
        r"\(first at pose #5\)",
    ):
        convert_logs([src], tmp_path / "ds")
    _no_dataset_left(tmp_path)
    res = convert_logs([src], tmp_path / "ds", salvage=True)
    assert res.files[0].steps == 118
    assert any("dropped 2 poses with NaN/inf" in w for w in res.files[0].warnings)


def test_unsorted_and_duplicate_timestamps(tmp_path, traj):
    t, pos, q = traj
    order = np.arange(len(t))
    order[[10, 11]] = order[[11, 10]]
    t2 = np.concatenate([t[order], t[[20, 30, 40]]])
    p2 = np.concatenate([pos[order], pos[[20, 30, 40]]])
    q2 = np.concatenate([q[order], q[[20, 30, 40]]])
    src = write_tum(tmp_path / "messy.txt", t2, p2, q2)
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    w = res.files[0].warnings
    assert any("not monotonic: sorted" in x for x in w)
    assert any("dropped 3 poses with duplicate timestamps" in x for x in w)
    ep = Dataset(res.out).load_episodes([0])[0]
    assert np.all(np.diff(ep.timestamps) > 0)
    np.testing.assert_allclose(ep.positions, pos, atol=1e-9)


def test_empty_episode(tmp_path):
    src = _core_mcap(
        tmp_path / "empty.mcap",
        "geometry_msgs/msg/PoseStamped",
        "ros2msg",
        "cdr",
        msgdef("geometry_msgs/msg/PoseStamped").encode(),
        [],
    )
    with pytest.raises(
        ConvertError,
        match=r"empty\.mcap: pose topic /uav/pose has no messages "
        r"\(empty episode\)",
    ):
        convert_logs([src], tmp_path / "ds")
    one = tmp_path / "one.txt"
    one.write_text("1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(ConvertError, match=r"one\.txt: 1 usable pose\(s\)"):
        convert_logs([one], tmp_path / "ds")


def test_bad_tum_line_number(tmp_path):
    src = tmp_path / "bad.txt"
    src.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 0 zero 0 0 0 1\n")
    with pytest.raises(ConvertError, match=r"bad\.txt:4: not a number: 'zero'"):
        convert_logs([src], tmp_path / "ds", format="tum")
    src.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 1\n")
    with pytest.raises(ConvertError, match=r"bad\.txt:2: expected 8 numbers"):
        convert_logs([src], tmp_path / "ds")


def test_keep_going_and_cli_summary(tmp_path, traj):
    t, pos, q = traj
    good = write_pose_mcap(tmp_path / "in" / "good.mcap", t, pos, q)
    write_tum(tmp_path / "in" / "good.txt", t, pos, q)
    (tmp_path / "in" / "bad.txt").write_text("1 2 3 4 5 6 7 8\n1 2 3\n")
    (tmp_path / "in" / "notes.md").write_text("hello\n")
    with pytest.raises(ConvertError, match=r"bad\.txt:2"):
        convert_logs([tmp_path / "in"], tmp_path / "ds")
    _no_dataset_left(tmp_path)
    res = convert_logs([tmp_path / "in"], tmp_path / "ds", keep_going=True)
    status = {f.source: f.status for f in res.files}
    assert status == {
        "in/bad.txt": "failed",
        "in/good.mcap": "ok",
        "in/good.txt": "ok",
        "in/notes.md": "skipped",
    }
    assert res.episodes == 2
    assert_valid(res.out)
    runner = CliRunner()
    r = runner.invoke(
        app, ["convert", str(tmp_path / "in"), "--out", str(tmp_path / "ds2"), "--keep-going"]
    )
    assert r.exit_code == 1
    assert "failed" in r.output and "good.mcap" in r.output
    r = runner.invoke(
        app, ["convert", str(tmp_path / "in" / "bad.txt"), "--out", str(tmp_path / "ds3")]
    )
    assert r.exit_code == 1 and "bad.txt:2" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "ds3").exists()
    r = runner.invoke(app, ["convert", str(good), "--out", str(tmp_path / "ds4")])
    assert r.exit_code == 0, r.output


def test_existing_output_needs_overwrite(tmp_path, traj):
    t, pos, q = traj
    src = write_tum(tmp_path / "a.txt", t, pos, q)
    convert_logs([src], tmp_path / "ds")
    with pytest.raises(ConvertError, match="already exists"):
        convert_logs([src], tmp_path / "ds")
    convert_logs([src], tmp_path / "ds", overwrite=True, resample="distance:5")
    assert (
        json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())["step_rule"]["kind"]
        == "distance"
    )


def test_bad_arguments(tmp_path, traj):
    t, pos, q = traj
    src = write_tum(tmp_path / "a.txt", t, pos, q)
    with pytest.raises(ConvertError, match="bad --resample"):
        convert_logs([src], tmp_path / "ds", resample="every:3")
    with pytest.raises(ConvertError, match="unknown topic-map keys"):
        convert_logs([src], tmp_path / "ds", topic_map={"poses": "/x"})
    with pytest.raises(ConvertError, match="no such file"):
        convert_logs([tmp_path / "missing.mcap"], tmp_path / "ds")
