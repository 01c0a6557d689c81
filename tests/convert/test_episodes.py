"""Episode building: markers, gaps, resampling rules, topic-map overrides, CLI help."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.convert import convert_logs
from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.mcap.writer import write_pose_mcap
from nkbench.convert.track_to_episodes import ResampleRule, parse_resample, resample_segment
from nkbench.dataset import Dataset
from nkbench.errors import ConvertError
from nkbench.geometry import quat_from_yaw
from tests.convert.conftest import assert_valid


def test_marker_topic_splits_episodes(tmp_path, traj):
    from mcap_ros2.writer import Writer

    t, pos, q = traj
    path = tmp_path / "multi.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef(
            "geometry_msgs/msg/PoseStamped", msgdef("geometry_msgs/msg/PoseStamped")
        )
        mk = w.register_msgdef("std_msgs/msg/String", msgdef("std_msgs/msg/String"))
        for i in range(len(t)):
            if i in (40, 90):
                w.write_message("/episode_start", mk, {"data": "next"}, log_time=int(t[i]))
            w.write_message(
                "/uav/pose",
                ps,
                {
                    "header": {"stamp": {"sec": int(t[i] // 10**9), "nanosec": int(t[i] % 10**9)}},
                    "pose": {
                        "position": dict(zip("xyz", map(float, pos[i]), strict=True)),
                        "orientation": {"w": 1.0},
                    },
                },
                log_time=int(t[i]),
            )
        w.finish()
    res = convert_logs([path], tmp_path / "ds", topic_map={"marker": "/episode_start"})
    assert_valid(res.out)
    eps = Dataset(res.out).episodes()
    assert list(eps["n_steps"]) == [40, 50, 30]
    assert eps["episode_id"].is_unique and (eps["source"] == "multi.mcap").all()


def test_topic_map_frame_override(tmp_path, traj):
    """A PoseStamped published in NED (frame forced by the topic map) comes out ENU."""
    t, pos, q = traj
    ned = pos[:, [1, 0, 2]] * [1, 1, -1]
    src = write_pose_mcap(tmp_path / "ned.mcap", t, ned, np.tile([1.0, 0, 0, 0], (len(t), 1)))
    res = convert_logs([src], tmp_path / "ds", topic_map={"frame": "ned"})
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-12)
    # identity FRD->NED (nose north) is yaw +90 deg in ENU
    np.testing.assert_allclose(ep.yaw, np.pi / 2, atol=1e-12)


def test_parse_resample():
    assert parse_resample("none") == ResampleRule("none")
    assert parse_resample("time:0.5") == ResampleRule("time", 0.5)
    assert parse_resample("distance:2") == ResampleRule("distance", 2.0)
    for bad in ("time:", "distance:-1", "time:0", "space:3"):
        with pytest.raises(ConvertError, match="--resample"):
            parse_resample(bad)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.01, 2.0), min_size=2, max_size=40),
    st.sampled_from(["time", "distance"]),
    st.floats(0.05, 5.0),
)
def test_resampling_properties(dts, kind, value):
    t = np.concatenate([[0.0], np.cumsum(dts)])
    rng = np.random.default_rng(len(dts))
    pos = np.cumsum(rng.normal(size=(len(t), 3)), axis=0)
    quat = quat_from_yaw(np.linspace(0, 3, len(t)))
    ts, p, q, idx = resample_segment(t, pos, quat, ResampleRule(kind, value))
    assert idx is None
    assert np.all(np.diff(ts) >= 0) and ts[0] == t[0] and abs(ts[-1] - t[-1]) < 1e-9
    np.testing.assert_allclose(p[0], pos[0]) and np.testing.assert_allclose(p[-1], pos[-1])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    if kind == "time":
        assert np.all(np.diff(ts)[:-1] == pytest.approx(value))
    else:
        gaps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert np.all(gaps <= value + 1e-9)


def test_cli_help_texts():
    runner = CliRunner()
    for cmd in ("convert", "inspect"):
        r = runner.invoke(app, [cmd, "--help"])
        assert r.exit_code == 0
        for opt in (
            ["--out", "--topic-map", "--resample", "--keep-going", "--salvage"]
            if cmd == "convert"
            else ["--json"]
        ):
            assert opt in r.output
    r = runner.invoke(app, ["list", "sources"])
    assert r.exit_code == 0
    for name in ("mcap", "ulog", "tum", "euroc", "kitti", "traveluav"):
        assert name in r.output


def test_library_imports_no_cli_packages():
    import subprocess
    import sys

    code = (
        "import sys, nkbench.convert, nkbench.synth.logs; "
        "print(sorted(m for m in ('rich', 'typer') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_globs_and_progress_callback(tmp_path, traj):
    from nkbench.convert.sources.text import write_tum

    t, pos, q = traj
    for i in range(3):
        write_tum(tmp_path / "logs" / f"run{i}.txt", t + i, pos + i, q)
    calls = []
    res = convert_logs(
        [str(tmp_path / "logs" / "run*.txt")],
        tmp_path / "ds",
        progress=lambda done, total, label: calls.append((done, total, label)),
    )
    assert res.episodes == 3 and [f.source for f in res.files] == [
        "run0.txt",
        "run1.txt",
        "run2.txt",
    ]
    assert calls[0] == (0, 3, "run0.txt") and calls[-1] == (3, 3, "writing")
    with pytest.raises(ConvertError, match="no match"):
        convert_logs([str(tmp_path / "nothing*.mcap")], tmp_path / "ds2")
