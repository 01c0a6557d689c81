"""TravelUAV episode folders (``<map>/<uuid>/``), AirSim NED -> ENU.

Layout (TravelUAV public data): ``log/NNNNNN.json`` one per logged frame with
``sensors.state.position`` [x, y, z] and ``sensors.state.orientation`` (quaternion stored
x, y, z, w; FRD body -> NED world), ``mark.json`` (``object_name``, ``target.position``),
``object_description.json`` (captions), ``merged_data.json`` (``trajectory_raw_detailed``,
``conversations`` with the instruction, ...). The map folder name is the scene id.
Frames have no common clock field; a frame's ``timestamp`` (ns) is used when present,
otherwise frame index x 1 s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.atomic import write_text
from nkbench.convert.frames import to_enu
from nkbench.convert.sources import SOURCES
from nkbench.convert.track import LogTrack, SourceOptions
from nkbench.errors import ConvertError
from nkbench.geometry import (
    enu_to_ned,
    ned_to_enu,
    path_length,
    quat_enu_flu_to_ned_frd,
    quat_from_euler,
    yaw_from_quat,
    yaw_rotate_to_body,
)

FRAME_PERIOD_NS = 1_000_000_000
IMAGE_EVERY = 5  # TravelUAV logs images about every 5th frame


def is_episode_dir(path: Path) -> bool:
    """A TravelUAV episode folder has log/*.json or a merged_data.json."""
    return path.is_dir() and (
        (path / "merged_data.json").is_file()
        or ((path / "log").is_dir() and any((path / "log").glob("*.json")))
    )


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConvertError(f"{path}: unreadable JSON ({e})") from None


def instruction_of(merged: dict[str, Any]) -> str:
    """The human instruction from ``conversations`` (``<image>`` tags removed)."""
    for turn in merged.get("conversations") or []:
        if turn.get("from") == "human":
            return str(turn.get("value", "")).replace("<image>", "").strip()
    return ""


def _raw_detailed(path: Path, rows: list) -> tuple[np.ndarray, np.ndarray]:
    """Positions and FRD->NED w,x,y,z quaternions from ``trajectory_raw_detailed`` rows.

    Accepts ``{position, orientation}`` dicts, flat [x, y, z, qx, qy, qz, qw] rows, or
    [x, y, z, pitch, roll, yaw] rows (radians).
    """
    pos, quat = [], []
    for i, r in enumerate(rows):
        if isinstance(r, dict):
            p, o = r.get("position"), r.get("orientation")
        elif isinstance(r, list) and len(r) == 7:
            p, o = r[:3], r[3:]
        elif isinstance(r, list) and len(r) == 6:
            p = r[:3]
            pitch, roll, yaw = r[3:]
            w, x, y, z = quat_from_euler(roll, pitch, yaw)
            o = [x, y, z, w]
        else:
            raise ConvertError(f"{path}: trajectory_raw_detailed[{i}] has an unknown shape")
        pos.append([float(v) for v in p])
        x, y, z, w = (float(v) for v in o)
        quat.append([w, x, y, z])
    return np.asarray(pos).reshape(-1, 3), np.asarray(quat).reshape(-1, 4)


@SOURCES.register("traveluav", "TravelUAV episode folders: log/*.json, mark.json, merged_data.json")
class TravelUavSource:
    """One TravelUAV episode folder."""

    name = "traveluav"

    @staticmethod
    def detect(path: Path, head: bytes) -> bool:
        return is_episode_dir(path)

    @staticmethod
    def read(path: Path, opts: SourceOptions) -> LogTrack:
        merged_path = path / "merged_data.json"
        merged = _load(merged_path) if merged_path.is_file() else {}
        if not isinstance(merged, dict):
            raise ConvertError(f"{merged_path}: expected a JSON object")
        frames = sorted((path / "log").glob("*.json")) if (path / "log").is_dir() else []
        feats: list[list[float]] | None = []
        t_ns: list[int] = []
        if frames:
            pos, quat = [], []
            for i, fp in enumerate(frames):
                rec = _load(fp)
                try:
                    state = rec["sensors"]["state"]
                    p = [float(v) for v in state["position"]]
                    x, y, z, w = (float(v) for v in state["orientation"])
                except (KeyError, TypeError, ValueError):
                    raise ConvertError(
                        f"{fp}: no sensors.state.position/orientation in this log frame"
                    ) from None
                if len(p) != 3:
                    raise ConvertError(f"{fp}: sensors.state.position needs 3 values")
                pos.append(p)
                quat.append([w, x, y, z])
                ts = rec.get("timestamp", state.get("timestamp"))
                t_ns.append(int(ts) if ts is not None else i * FRAME_PERIOD_NS)
                ext = rec.get("nkbench") or {}
                if feats is not None and "features" in ext:
                    feats.append(ext["features"])
                else:
                    feats = None
            pos_ned = np.asarray(pos)
            q_ned = np.asarray(quat)
        elif merged.get("trajectory_raw_detailed"):
            pos_ned, q_ned = _raw_detailed(merged_path, merged["trajectory_raw_detailed"])
            t_ns = [i * FRAME_PERIOD_NS for i in range(len(pos_ned))]
            feats = None
        else:
            raise ConvertError(f"{path}: no log/*.json frames and no trajectory_raw_detailed")
        positions, orientations, _ = to_enu(pos_ned, q_ned, None, "ned")
        track = LogTrack(path, np.asarray(t_ns, dtype=np.int64), positions, orientations)
        track.meta = {"frames": len(pos_ned), "frame": "ned"}
        track.scene_id = path.parent.name or None
        track.instruction = instruction_of(merged)
        mark_path = path / "mark.json"
        if mark_path.is_file():
            mark = _load(mark_path)
            track.target_category = mark.get("object_name") or None
            tgt = (mark.get("target") or {}).get("position")
            if tgt is not None:
                track.target_position = ned_to_enu(np.asarray(tgt, dtype=np.float64)[:3])
        desc_path = path / "object_description.json"
        if desc_path.is_file():
            desc = _load(desc_path)
            if isinstance(desc, list) and desc:
                track.target_description = str(desc[0])
            elif isinstance(desc, str):
                track.target_description = desc
        views = merged.get("nkbench_views")
        if feats and views:
            track.features = np.asarray(feats, dtype=np.float32).reshape(len(feats), -1)
            track.feature_t_ns = track.t_ns.copy()
            track.views = views
        return track


# -- writer ---------------------------------------------------------------------------------


def write_traveluav_episode(
    folder: str | Path,
    t_ns: np.ndarray,
    positions: np.ndarray,
    orientations: np.ndarray,
    *,
    instruction: str = "",
    target_category: str | None = None,
    target_description: str | None = None,
    target_position: np.ndarray | None = None,
    features: np.ndarray | None = None,
    views: dict[str, Any] | None = None,
) -> Path:
    """Write one TravelUAV episode folder (AirSim NED; quaternions stored x, y, z, w).

    View features, which TravelUAV does not log, go into an ``nkbench`` key of each log
    frame (TravelUAV's own readers ignore unknown keys).
    """
    folder = Path(folder)
    ned = enu_to_ned(np.asarray(positions, dtype=np.float64))
    q = quat_enu_flu_to_ned_frd(np.asarray(orientations, dtype=np.float64))
    q_xyzw = q[:, [1, 2, 3, 0]]
    for i in range(len(ned)):
        frame = {
            "timestamp": int(t_ns[i]),
            "sensors": {"state": {"position": ned[i].tolist(), "orientation": q_xyzw[i].tolist()}},
        }
        if features is not None:
            frame["nkbench"] = {"features": np.asarray(features[i], np.float64).ravel().tolist()}
        write_text(folder / "log" / f"{i:06d}.json", json.dumps(frame))
    mark = {
        "object_name": target_category or "",
        "target": {
            "position": None
            if target_position is None
            else enu_to_ned(np.asarray(target_position, np.float64)).tolist()
        },
    }
    write_text(folder / "mark.json", json.dumps(mark))
    write_text(
        folder / "object_description.json",
        json.dumps([target_description] if target_description else []),
    )
    idx = list(range(0, len(ned), IMAGE_EVERY))
    if idx[-1] != len(ned) - 1:
        idx.append(len(ned) - 1)
    yaw0 = float(yaw_from_quat(q[0]))
    # TravelUAV's ``trajectory``: positions in the start heading's frame, then roll, pitch, yaw.
    local = yaw_rotate_to_body(ned[idx] - ned[0], yaw0)
    rel = [
        [*local[j].tolist(), 0.0, 0.0, float(yaw_from_quat(q[i])) - yaw0] for j, i in enumerate(idx)
    ]
    raw = [[*ned[i].tolist(), *q_xyzw[i].tolist()] for i in range(len(ned))]
    merged = {
        "trajectory": rel,
        "trajectory_raw": [raw[i] for i in idx],
        "trajectory_raw_detailed": raw,
        "index": idx,
        "length": path_length(ned),
        "conversations": [
            {"from": "human", "value": "<image>\n" + instruction},
            {"from": "gpt", "value": ""},
        ],
    }
    if views is not None and features is not None:
        merged["nkbench_views"] = views
    write_text(folder / "merged_data.json", json.dumps(merged))
    return folder
