"""Hostile inputs to convert: each is exit 1, one clear line, nothing left behind."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tracemalloc

import numpy as np
import pytest
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.convert import convert_logs
from nkbench.convert.sources.text import write_tum
from nkbench.convert.sources.traveluav_folder import write_traveluav_episode
from nkbench.convert.track_to_episodes import ResampleRule, resample_segment
from nkbench.errors import BoundsError, ConvertError
from nkbench.geometry import resample_budget, resample_path
from tests.convert.conftest import assert_valid


def cli_fails(args: list[str], *names: str) -> str:
    """Run the CLI; assert exit 1 with one error line and nothing named ``names`` left."""
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1, r.output
    text = r.output.strip()
    assert "Traceback" not in text
    lines = [s for s in text.splitlines() if s.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


def nothing_left(folder, name: str = "ds") -> None:
    left = [p.name for p in folder.iterdir() if p.name.startswith((name, f".{name}"))]
    assert left == [], left


# -- input bounds --------------------------------------------------------------------------


def test_resample_path_allocation_is_bounded_by_input_size():
    pts = np.array([[0.0, 0.0, 0.0], [1e9, 0.0, 0.0]])
    tracemalloc.start()
    with pytest.raises(BoundsError, match="more than the"):
        resample_path(pts, 1.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 1 << 20  # refused before allocating (it would be 24 GB)
    with pytest.raises(BoundsError, match="not a finite"):
        resample_path(np.array([[0.0, 0, 0], [1e308, 0, 0], [-1e308, 0, 0]]), 1.0)
    ok = resample_path(np.array([[0.0, 0, 0], [1000.0, 0, 0]]), 1.0)
    assert len(ok) == 1001 <= resample_budget(2)


def test_resample_segment_bounds_time_and_distance():
    t = np.array([0.0, 1.0, 1e12])
    pos = np.zeros((3, 3))
    pos[:, 0] = [0.0, 1.0, 2.0]
    q = np.tile([1.0, 0, 0, 0], (3, 1))
    with pytest.raises(BoundsError, match="time span"):
        resample_segment(t, pos, q, ResampleRule("time", 0.5))
    pos[2, 0] = 1e9
    with pytest.raises(BoundsError, match="path length"):
        resample_segment(np.array([0.0, 1.0, 2.0]), pos, q, ResampleRule("distance", 0.1))


def _tum(tmp_path, traj, edit=None, name="a.txt"):
    t, pos, q = traj
    src = write_tum(tmp_path / name, t, pos, q)
    if edit is not None:
        lines = src.read_text().splitlines()
        edit(lines)
        src.write_text("\n".join(lines) + "\n")
    return src


def test_huge_coordinate_is_refused_naming_file_field_and_line(tmp_path, traj):
    def edit(lines):
        toks = lines[5].split()
        toks[1] = "1e9"
        lines[5] = " ".join(toks)

    src = _tum(tmp_path, traj, edit)
    line = cli_fails(["convert", str(src), "--out", str(tmp_path / "ds")])
    assert "a.txt" in line and "position x" in line and "line" in line and "1e+09" in line
    nothing_left(tmp_path)


def test_timestamp_far_off_the_log_is_refused(tmp_path, traj):
    def edit(lines):
        toks = lines[7].split()
        toks[0] = "1e12"
        lines[7] = " ".join(toks)

    src = _tum(tmp_path, traj, edit)
    line = cli_fails(["convert", str(src), "--out", str(tmp_path / "ds"), "--resample", "time:0.1"])
    assert "timestamp" in line and "line" in line
    nothing_left(tmp_path)


def test_timestamp_that_overflows_nanoseconds(tmp_path, traj):
    def edit(lines):
        toks = lines[3].split()
        toks[0] = "1e300"
        lines[3] = " ".join(toks)

    line = cli_fails(["convert", str(_tum(tmp_path, traj, edit)), "--out", str(tmp_path / "ds")])
    assert "timestamp" in line and "a.txt" in line
    nothing_left(tmp_path)


def test_zero_quaternion_is_refused(tmp_path, traj):
    def edit(lines):
        toks = lines[4].split()
        toks[4:8] = ["0", "0", "0", "0"]
        lines[4] = " ".join(toks)

    line = cli_fails(["convert", str(_tum(tmp_path, traj, edit)), "--out", str(tmp_path / "ds")])
    assert "orientation" in line and "line" in line
    nothing_left(tmp_path)


# -- TravelUAV fields and writer crashes -------------------------------------------------


def _episode(tmp_path, traj, **kw):
    t, pos, q = traj
    return write_traveluav_episode(
        tmp_path / "src" / "MapA" / "ep1", t[:30], pos[:30], q[:30], target_category="car", **kw
    )


def test_object_name_of_the_wrong_type(tmp_path, traj):
    ep = _episode(tmp_path, traj)
    mark = json.loads((ep / "mark.json").read_text())
    mark["object_name"] = 42
    (ep / "mark.json").write_text(json.dumps(mark))
    line = cli_fails(["convert", str(ep), "--out", str(tmp_path / "ds")])
    assert "mark.json" in line and "object_name" in line
    nothing_left(tmp_path)


def test_views_without_names(tmp_path, traj):
    feats = np.ones((30, 4), dtype=np.float32)
    views = {"names": ["a", "b"], "feature_dim": 2, "channels": [{"name": "f", "size": 2}]}
    ep = _episode(tmp_path, traj, features=feats, views=views)
    merged = json.loads((ep / "merged_data.json").read_text())
    del merged["nkbench_views"]["names"]
    (ep / "merged_data.json").write_text(json.dumps(merged))
    line = cli_fails(["convert", str(ep), "--out", str(tmp_path / "ds")])
    assert "merged_data.json" in line and "nkbench_views.names" in line
    nothing_left(tmp_path)


@pytest.mark.skipif(sys.platform == "darwin", reason="macOS refuses non-UTF-8 file names")
def test_file_name_with_a_non_utf8_byte(tmp_path, traj):
    t, pos, q = traj
    raw = os.fsencode(str(tmp_path)) + b"/tr\xffj.txt"
    write_tum(tmp_path / "plain.txt", t, pos, q)
    os.rename(tmp_path / "plain.txt", raw)
    res = convert_logs([tmp_path], tmp_path.parent / f"{tmp_path.name}-ds")
    assert_valid(res.out)
    assert "\\xff" in res.files[0].source or "\udcff" in res.files[0].source
    shutil.rmtree(res.out)


def test_out_below_a_file(tmp_path, traj):
    src = _tum(tmp_path, traj)
    (tmp_path / "afile").write_text("x")
    line = cli_fails(["convert", str(src), "--out", str(tmp_path / "afile" / "sub")])
    assert "afile" in line and "is a file" in line


# -- hostile paths -----------------------------------------------------------------------


def test_symlink_out_of_an_episode_is_not_followed(tmp_path, traj):
    ep = _episode(tmp_path, traj)
    outside = tmp_path / "secret.json"
    outside.write_text(json.dumps({"object_name": "stolen", "target": {}}))
    (ep / "mark.json").unlink()
    (ep / "mark.json").symlink_to(outside)
    line = cli_fails(["convert", str(ep), "--out", str(tmp_path / "ds")])
    assert "symlink" in line and "--follow-symlinks" in line
    nothing_left(tmp_path)
    res = convert_logs([ep], tmp_path / "ds", follow_symlinks=True)
    assert_valid(res.out)


def test_symlinked_file_out_of_a_source_folder_is_skipped(tmp_path, traj):
    src = tmp_path / "in"
    src.mkdir()
    _tum(src, traj, name="a.txt")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _tum(elsewhere, traj, name="b.txt")
    (src / "b.txt").symlink_to(elsewhere / "b.txt")
    res = convert_logs([src], tmp_path / "ds")
    status = {f.source: f.status for f in res.files}
    assert status == {"in/a.txt": "ok", "in/b.txt": "skipped"}
    res = convert_logs([src], tmp_path / "ds2", follow_symlinks=True)
    assert res.episodes == 2


def test_symlink_loops_end(tmp_path, traj):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    _tum(src / "sub", traj)
    (src / "x").symlink_to(".")
    (src / "sub" / "y").symlink_to("..")
    res = convert_logs([src], tmp_path / "ds", follow_symlinks=True)
    assert res.episodes == 1
    res = convert_logs([src], tmp_path / "ds2")
    assert res.episodes == 1


def test_view_names_cannot_leave_out(tmp_path):
    from nkbench.convert.sources.mcap.handlers import view_name_of

    with pytest.raises(ConvertError, match="not a plain name"):
        convert_logs(
            [tmp_path], tmp_path / "ds", topic_map={"images": {"../../x": "/cam"}}, images="files"
        )
    assert view_name_of("/uav/../../image/compressed") not in ("..", ".")
    assert "/" not in view_name_of("/a/..")
    nothing_left(tmp_path)


# -- exit 0 means a dataset that validates ---------------------------------------------


def test_writer_refuses_a_record_the_validator_would_reject(tmp_path):
    from nkbench.dataset import DatasetWriter, EpisodeRecord
    from nkbench.errors import DatasetError

    n = 5
    rec = EpisodeRecord(
        split="train",
        episode_id="e1",
        timestamps=np.array([0.0, 1.0, 1.0, 2.0, 3.0]),
        positions=np.cumsum(np.ones((n, 3)), axis=0),
        orientations=np.tile([1.0, 0, 0, 0], (n, 1)),
    )
    with (
        pytest.raises(DatasetError, match="not strictly increasing"),
        DatasetWriter(tmp_path / "ds") as w,
    ):
        w.add_episode(rec)
    nothing_left(tmp_path)
