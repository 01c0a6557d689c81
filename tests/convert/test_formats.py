"""Every supported format and message type converts into a valid dataset with the right poses."""

from __future__ import annotations

import numpy as np
import pytest

from nkbench.convert import convert_logs, detect_format
from nkbench.convert.sources.mcap.writer import ORIGIN_LLA, write_pose_mcap
from nkbench.convert.sources.text import write_euroc, write_kitti, write_tum
from nkbench.convert.sources.traveluav_folder import write_traveluav_episode
from nkbench.convert.sources.ulog import write_ulog
from nkbench.dataset import Dataset
from nkbench.geometry import enu_to_geodetic, geodetic_to_enu
from tests.convert.conftest import assert_valid, same_rotation

MCAP_CASES = [
    ("pose_stamped", "cdr", None, 1e-12, True),
    ("pose_with_covariance", "cdr", None, 1e-12, True),
    ("odometry", "cdr", None, 1e-12, True),
    ("tf", "cdr", "/tf:base_link", 1e-12, True),
    ("px4_odometry", "cdr", None, 1e-5, True),  # float32 fields
    ("pose_in_frame", "json", None, 1e-12, True),
    ("pose_in_frame", "protobuf", None, 1e-12, True),
]


@pytest.mark.parametrize("message,encoding,topic,tol,check_q", MCAP_CASES)
def test_mcap_pose_messages(tmp_path, traj, message, encoding, topic, tol, check_q):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "log.mcap", t, pos, q, message=message, encoding=encoding)
    assert detect_format(src) == "mcap"
    res = convert_logs([src], tmp_path / "ds", topic=topic)
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=tol)
    np.testing.assert_allclose(ep.timestamps, t / 1e9, rtol=0, atol=1e-6)
    assert same_rotation(ep.orientations, q, 1e-6 if tol > 1e-9 else 1e-9)
    expect = "fast" if encoding == "cdr" else "generic"
    assert res.files[0].details["decoder"] == expect


def test_px4_vehicle_odometry_is_ned(tmp_path, traj):
    """The file holds NED (x north, z down); the dataset ENU (x east, z up)."""
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "px4.mcap", t, pos, q, message="px4_odometry")
    from nkbench.convert.sources.mcap.reader import McapSource
    from nkbench.convert.track import SourceOptions

    track = McapSource.read(src, SourceOptions(fast=False))
    np.testing.assert_allclose(track.positions, pos, atol=1e-5)
    # Read raw NED values with the generic decoder to see the frame really changed.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(src, "rb") as f:
        msg = next(
            iter(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
        )[3]
    n, e, d = msg.position
    np.testing.assert_allclose([e, n, -d], pos[0], atol=1e-5)
    assert track.velocities is not None


def test_px4_local_position_heading(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "lp.mcap", t, pos, q, message="px4_local_position")
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-4)
    np.testing.assert_allclose(
        np.unwrap(ep.yaw),
        np.unwrap(
            np.arctan2(
                2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2)
            )
        ),
        atol=1e-5,
    )


@pytest.mark.parametrize(
    "message,encoding",
    [("navsatfix", "cdr"), ("location_fix", "json"), ("location_fix", "protobuf")],
)
def test_geodetic_fixes_local_enu_around_first_fix(tmp_path, traj, message, encoding):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "fix.mcap", t, pos, q, message=message, encoding=encoding)
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    lla = enu_to_geodetic(pos, *ORIGIN_LLA)
    np.testing.assert_allclose(geodetic_to_enu(*lla.T, *ORIGIN_LLA), pos, atol=1e-6)
    expected = geodetic_to_enu(*lla.T, *lla[0])  # local ENU around the first fix
    np.testing.assert_allclose(ep.positions, expected, atol=1e-6)
    assert any("direction of travel" in w for w in res.files[0].warnings)


def test_images_become_per_view_refs(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "img.mcap", t, pos, q, image_views=["front", "down"])
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    assert ep.image_refs is not None and len(ep.image_refs) == len(t)
    assert ep.image_refs[0] == [
        f"img.mcap#/uav/front/image/compressed@{t[0]}",
        f"img.mcap#/uav/down/image/compressed@{t[0]}",
    ]
    # step 7's nearest image is the one logged at step 5 (every 5th pose has images)
    assert ep.image_refs[7][0].endswith(f"@{t[5]}")


def test_ulog_written_from_spec(tmp_path, traj):
    t, pos, q = traj
    src = write_ulog(tmp_path / "flight.ulg", t, pos, q)
    assert detect_format(src) == "ulog"
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-5)
    assert same_rotation(ep.orientations, q, 1e-6)
    np.testing.assert_allclose(ep.timestamps, (t // 1000) * 1e-6, atol=1e-6)


@pytest.mark.parametrize("fmt", ["tum", "euroc", "kitti"])
def test_text_trajectories(tmp_path, traj, fmt):
    t, pos, q = traj
    writer = {"tum": write_tum, "euroc": write_euroc, "kitti": write_kitti}[fmt]
    src = writer(tmp_path / f"traj.{'csv' if fmt == 'euroc' else 'txt'}", t, pos, q)
    assert detect_format(src) == fmt
    res = convert_logs([src], tmp_path / "ds")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-9)
    assert same_rotation(ep.orientations, q)
    rel = ep.timestamps - ep.timestamps[0]
    np.testing.assert_allclose(rel, (t - t[0]) / 1e9, atol=1e-6)


def test_kitti_camera_frame(tmp_path):
    """A KITTI camera moving along +z (forward) while y (down) grows is ENU +x and -z."""
    rows = [f"1 0 0 0 0 1 0 {0.5 * i} 0 0 1 {float(i)}" for i in range(5)]
    src = tmp_path / "00.txt"
    src.write_text("\n".join(rows) + "\n")
    res = convert_logs([src], tmp_path / "ds")
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions[-1], [4.0, 0.0, -2.0])
    np.testing.assert_allclose(ep.yaw, 0.0, atol=1e-12)
    assert any("10 Hz" in w for w in res.files[0].warnings)


def test_traveluav_folder_ned_to_enu(tmp_path, traj):
    t, pos, q = traj
    folder = write_traveluav_episode(
        tmp_path / "maps" / "ModularPark" / "uuid-1",
        t,
        pos,
        q,
        instruction="There is a target in the front of uav.",
        target_category="truck",
        target_description="a red truck",
        target_position=pos[-1] + 3.0,
    )
    import json

    frame = json.loads((folder / "log" / "000000.json").read_text())
    north, east, down = frame["sensors"]["state"]["position"]
    np.testing.assert_allclose([east, north, -down], pos[0])
    assert detect_format(folder) == "traveluav"
    res = convert_logs([tmp_path / "maps"], tmp_path / "ds")  # a folder of map folders
    assert_valid(res.out)
    ds = Dataset(res.out)
    ep = ds.load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-9)
    assert same_rotation(ep.orientations, q)
    row = ds.episodes().iloc[0]
    assert row["instruction"] == "There is a target in the front of uav."
    assert row["scene_id"] == "ModularPark" and row["target_category"] == "truck"
    assert row["target_description"] == "a red truck"
    np.testing.assert_allclose(np.asarray(row["target_position"], float), pos[-1] + 3.0)


def test_content_detection_ignores_extension(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "log.bin", t, pos, q)
    tum = write_tum(tmp_path / "poses.dat", t, pos, q)
    assert detect_format(src) == "mcap" and detect_format(tum) == "tum"


def test_images_copied_into_the_dataset(tmp_path, traj):
    t, pos, q = traj
    src = write_pose_mcap(tmp_path / "img.mcap", t, pos, q, image_views=["front"])
    res = convert_logs([src], tmp_path / "ds", images="files")
    assert_valid(res.out)
    ds = Dataset(res.out)
    ep = ds.load_episodes([0])[0]
    eid = ep.episode_id
    assert ep.image_refs[0] == [f"images/{eid}/front/{t[0]}.jpg"]
    assert ep.image_refs[7] == [f"images/{eid}/front/{t[5]}.jpg"]
    files = sorted((res.out / "images" / eid / "front").iterdir())
    assert len(files) == len(range(0, len(t), 5))
    assert (res.out / ep.image_refs[0][0]).read_bytes() == b"\xff\xd8\xff\xd9"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".ds")]
    assert leftovers == []
    none = convert_logs([src], tmp_path / "ds_none", images="none")
    assert Dataset(none.out).load_episodes([0])[0].image_refs is None


def test_foxglove_json_images_and_poses(tmp_path, traj):
    """foxglove.CompressedImage in JSON (bytes as base64) next to foxglove.PoseInFrame."""
    import base64
    import json as _json

    from mcap.writer import Writer

    t, pos, q = traj
    path = tmp_path / "fox.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("", "test")
        ps = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        im = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        pc = w.register_channel("/pose", "json", ps)
        ic = w.register_channel("/cam/left/compressed", "json", im)
        for i in range(len(t)):
            sec, nsec = divmod(int(t[i]), 10**9)
            pose = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "frame_id": "map",
                "pose": {
                    "position": dict(zip("xyz", pos[i].tolist(), strict=True)),
                    "orientation": {"x": q[i, 1], "y": q[i, 2], "z": q[i, 3], "w": q[i, 0]},
                },
            }
            w.add_message(
                pc, log_time=int(t[i]), data=_json.dumps(pose).encode(), publish_time=int(t[i])
            )
            if i % 10 == 0:
                img = {
                    "timestamp": {"sec": sec, "nsec": nsec},
                    "frame_id": "cam",
                    "format": "png",
                    "data": base64.b64encode(bytes([i % 256]) * 3).decode(),
                }
                w.add_message(
                    ic, log_time=int(t[i]), data=_json.dumps(img).encode(), publish_time=int(t[i])
                )
        w.finish()
    res = convert_logs([path], tmp_path / "ds", images="files")
    assert_valid(res.out)
    ep = Dataset(res.out).load_episodes([0])[0]
    np.testing.assert_allclose(ep.positions, pos, atol=1e-12)
    ref = ep.image_refs[20][0]
    assert ref.endswith(f"/left/{t[20]}.png")
    assert (res.out / ref).read_bytes() == bytes([20]) * 3
