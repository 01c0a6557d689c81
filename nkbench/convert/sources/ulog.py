"""PX4 ULog flight logs (``.ulg``) via pyulog.

Positions come from ``vehicle_local_position`` (x, y, z NED metres, timestamps in
microseconds since boot); orientations from ``vehicle_attitude`` (q w,x,y,z, FRD body ->
NED) interpolated onto the position times, or from the local position's ``heading`` when
the log has no attitude. Rows PX4 flags invalid (``xy_valid``/``z_valid`` false) are dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nkbench.convert.frames import slerp_many, to_enu
from nkbench.convert.quiet import captured
from nkbench.convert.sources import SOURCES
from nkbench.convert.track import LogTrack, SourceOptions
from nkbench.errors import ConvertError
from nkbench.geometry import quat_from_yaw

ULOG_MAGIC = b"ULog\x01\x12\x35"
POSITION_TOPIC = "vehicle_local_position"
ATTITUDE_TOPIC = "vehicle_attitude"


@SOURCES.register("ulog", "PX4 ULog (.ulg): vehicle_local_position + vehicle_attitude, NED -> ENU")
class UlogSource:
    """PX4 native flight logs."""

    name = "ulog"

    @staticmethod
    def detect(path: Path, head: bytes) -> bool:
        return head.startswith(ULOG_MAGIC)

    @staticmethod
    def read(path: Path, opts: SourceOptions) -> LogTrack:
        from pyulog import ULog

        # pyulog prints its own lines on damaged logs; they become part of nkbench's message.
        with captured("pyulog") as said:
            try:
                log = ULog(str(path), [POSITION_TOPIC, ATTITUDE_TOPIC])
                error = None
            except Exception as e:  # pyulog raises assorted errors on damaged files
                error = e
        note = said.summary("pyulog")
        if error is not None:
            extra = f"; {note}" if note else ""
            raise ConvertError(f"{path}: unreadable ULog ({error}){extra}") from None
        names = sorted({d.name for d in log.data_list})
        try:
            lp = log.get_dataset(POSITION_TOPIC).data
        except (KeyError, IndexError, ValueError):
            raise ConvertError(
                f"{path}: no {POSITION_TOPIC} messages (topics: {', '.join(names) or 'none'})"
            ) from None
        warnings: list[str] = [note] if note else []
        t_us = np.asarray(lp["timestamp"], dtype=np.int64)
        keep = np.ones(len(t_us), dtype=bool)
        for flag in ("xy_valid", "z_valid"):
            if flag in lp:
                keep &= np.asarray(lp[flag]) != 0
        if not np.all(keep):
            warnings.append(f"dropped {int((~keep).sum())} poses PX4 flagged invalid")
        pos = np.stack([np.asarray(lp[a], dtype=np.float64) for a in "xyz"], axis=1)[keep]
        rows = np.flatnonzero(keep)
        t_us = t_us[keep]
        if len(t_us) and (t_us.max() > 2**63 // 1000 or t_us.min() < -(2**63) // 1000):
            i = int(np.argmax(np.abs(t_us.astype(np.float64))))
            raise ConvertError(
                f"{path}: {POSITION_TOPIC}.timestamp {int(t_us[i])} us at message "
                f"#{int(rows[i])} does not fit 64-bit nanoseconds"
            )
        if len(t_us) == 0:
            raise ConvertError(f"{path}: {POSITION_TOPIC} has no valid poses (empty episode)")
        q = None
        source = "none"
        try:
            att = log.get_dataset(ATTITUDE_TOPIC).data
            qa = np.stack([np.asarray(att[f"q[{i}]"], dtype=np.float64) for i in range(4)], 1)
            ta = np.asarray(att["timestamp"], dtype=np.float64)
            ok = np.all(np.isfinite(qa), axis=1)
            order = np.argsort(ta[ok], kind="stable")
            if ok.sum() >= 1:
                with np.errstate(all="ignore"):  # bad attitude rows surface as NaN poses
                    q = slerp_many(ta[ok][order], qa[ok][order], t_us.astype(np.float64))
                source = ATTITUDE_TOPIC
        except (KeyError, IndexError, ValueError):
            pass
        if q is None and "heading" in lp:
            q = quat_from_yaw(np.asarray(lp["heading"], dtype=np.float64)[keep])
            source = "heading"
        vel = None
        if all(k in lp for k in ("vx", "vy", "vz")):
            vel = np.stack([np.asarray(lp[k], dtype=np.float64) for k in ("vx", "vy", "vz")], 1)
            vel = vel[keep]
        with np.errstate(all="ignore"):
            p, qe, v = to_enu(pos, q, vel, "ned")
        return LogTrack(
            path,
            t_us * 1000,
            p,
            qe,
            v,
            warnings=warnings,
            meta={"topic": POSITION_TOPIC, "orientation": source, "frame": "ned"},
            origin=rows,
            origin_label=f"{POSITION_TOPIC} message #{{}}",
        )
