"""inspect_log reads the MCAP summary when present and scans otherwise."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.convert import inspect_log
from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from nkbench.convert.sources.text import write_tum


def test_inspect_from_summary(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(
        tmp_path / "a.mcap",
        t,
        pos,
        q,
        message="odometry",
        features=pos.astype("float32"),
        views={"names": ["v"], "feature_dim": 3},
        episode_meta={"instruction": "go"},
    )
    info = inspect_log(src)
    assert info["from"] == "summary" and info["format"] == "mcap"
    topics = {r["topic"]: r for r in info["topics"]}
    assert topics["/uav/pose"]["messages"] == len(t)
    assert topics["/uav/pose"]["schema"] == "nav_msgs/msg/Odometry"
    assert topics["/uav/pose"]["fast_path"] and topics["/uav/pose"]["pose"] == "odometry"
    assert topics["/uav/features"]["message_encoding"] == "cdr"
    assert info["start_ns"] == int(t[0]) and info["end_ns"] == int(t[-1])
    assert set(info["metadata"]) == {"nkbench.views", "nkbench.episode"}


def test_inspect_scan_fallback_without_summary(tmp_path, traj):
    from mcap.writer import Writer

    t, pos, q = traj
    path = tmp_path / "nosummary.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_statistics=False, use_chunking=False)
        w.start("ros2", "test")
        sid = w.register_schema(
            "geometry_msgs/msg/PoseStamped",
            "ros2msg",
            msgdef("geometry_msgs/msg/PoseStamped").encode(),
        )
        cid = w.register_channel("/p", "cdr", sid)
        for i in range(7):
            w.add_message(cid, log_time=100 + i, data=b"\x00\x01\x00\x00", publish_time=0)
        w.finish()
    info = inspect_log(path)
    assert info["from"] == "scan" and info["messages"] == 7
    assert info["start_ns"] == 100 and info["end_ns"] == 106


def test_inspect_damaged_and_text(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "a.mcap", t, pos, q, chunk_size=2048)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    info = inspect_log(cut)
    assert info["from"] == "scan" and info["damage"]["kind"] == "truncated"
    assert 0 < info["messages"] < len(t)
    tum = write_tum(tmp_path / "t.txt", t, pos, q)
    ti = inspect_log(tum)
    assert ti["format"] == "tum" and ti["poses"] == len(t)
    r = CliRunner().invoke(app, ["inspect", str(src), "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["topics"][0]["topic"] == "/uav/pose"
    r = CliRunner().invoke(app, ["inspect", str(tmp_path / "none.mcap")])
    assert r.exit_code == 1 and "no such file" in r.output
