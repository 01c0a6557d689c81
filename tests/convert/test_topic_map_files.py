"""A topic map's per-file entries (`files`: glob -> keys) and the one-layout rule naming both
files: the sample folder converts in one command."""

from __future__ import annotations

from pathlib import Path

import pytest

from nkbench.convert import convert_logs
from nkbench.convert.source_files import load_topic_map
from nkbench.dataset import Dataset
from nkbench.errors import ConvertError

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_the_sample_folder_converts_in_one_command(tmp_path):
    res = convert_logs(
        [EXAMPLES / "logs"],
        tmp_path / "all",
        topic_map=EXAMPLES / "topic_map.json",
        resample="distance:2",
    )
    assert not [f for f in res.files if f.status == "failed"]
    tf = next(f for f in res.files if f.source.endswith("ros2_tf.mcap"))
    assert tf.status == "ok" and tf.episodes == 1  # its child frame came from `files`
    ds = Dataset(tmp_path / "all")
    assert ds.info["views"]["feature_dim"] == 4  # ros2_pose_stamped.mcap's features topic


def test_a_per_file_entry_replaces_the_top_level_keys(tmp_path):
    tf = EXAMPLES / "logs" / "mcap" / "ros2_tf.mcap"
    with pytest.raises(ConvertError, match="child frame"):
        convert_logs([tf], tmp_path / "a")
    tmap = {"pose": "/nowhere", "files": {"*.txt": {"pose": "/x"}, "mcap/ros2_tf.mcap": {}}}
    with pytest.raises(ConvertError, match="/nowhere"):  # the top level applies to it
        convert_logs([tf], tmp_path / "b", topic_map=tmap)
    tmap["files"]["ros2_tf.mcap"] = {"pose": "/tf", "child_frame": "base_link"}
    res = convert_logs([tf], tmp_path / "c", topic_map=tmap)
    assert res.files[0].status == "ok"


@pytest.mark.parametrize(
    ("tmap", "message"),
    [
        ({"files": []}, "files maps path globs"),
        ({"files": {"*.mcap": {"split_gap_s": 1}}}, r"files\['\*.mcap'\]: unknown keys"),
        ({"files": {"*.mcap": {"pose": 3}}}, "pose must be a string"),
    ],
)
def test_bad_per_file_entries_are_refused(tmap, message):
    with pytest.raises(ConvertError, match=message):
        load_topic_map(tmap)


def test_a_second_view_layout_is_refused_naming_both_files(tmp_path):
    first = EXAMPLES / "logs" / "mcap" / "ros2_pose_stamped.mcap"
    other = sorted((EXAMPLES / "synth_logs" / "mcap").glob("*.mcap"))[0]
    with pytest.raises(ConvertError) as e:
        convert_logs([first, other], tmp_path / "x")
    msg = str(e.value)
    assert msg.startswith(str(other)) and str(first) in msg
    assert "(5, 34)" in msg and "(2, 4)" in msg and "separate datasets" in msg
