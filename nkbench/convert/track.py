"""What every log source produces: one time-stamped pose track plus what rode along with it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass
class SourceOptions:
    """Options a source reader honours (from the CLI flags and the topic map).

    Attributes:
        topic: Pose topic to use (MCAP); ``TOPIC:CHILD`` picks a TFMessage child frame.
        child_frame: Child frame for TFMessage topics.
        frame: Force the pose frame (``enu`` or ``ned``) instead of the message type's own.
        features_topic: Topic with view feature vectors (Float32MultiArray).
        instruction_topic: Topic with the instruction text (String).
        image_topics: ``{view name: topic}`` of compressed image topics.
        marker_topic: Topic whose messages start new episodes.
        times_file: KITTI timestamps file.
        images: ``refs`` (references into the source log), ``files`` (image bytes written
            under ``staging``, later copied into the dataset) or ``none``.
        staging: Folder for image files while converting (``files`` mode).
        salvage: Recover what is readable from damaged files and drop bad poses.
        fast: Use the vectorised CDR fast path where it applies.
    """

    topic: str | None = None
    child_frame: str | None = None
    frame: str | None = None
    features_topic: str | None = None
    instruction_topic: str | None = None
    image_topics: dict[str, str] = field(default_factory=dict)
    marker_topic: str | None = None
    times_file: str | None = None
    images: str = "refs"
    staging: Path | None = None
    salvage: bool = False
    fast: bool = True


@dataclass
class LogTrack:
    """A pose track read from one log, in the nkbench frames (world ENU, body FLU).

    Attributes:
        path: The source file or folder.
        t_ns: (N,) int64 pose timestamps in nanoseconds (source clock), not yet sorted.
        positions: (N, 3) ENU metres.
        orientations: (N, 4) w,x,y,z body FLU -> world ENU, or None when the source has none.
        velocities: (N, 3) ENU m/s, or None.
        features: (M, V*D) float32 view features with their times ``feature_t_ns``.
        views: ``{names, feature_dim, channels}`` describing ``features``.
        images: ``{view: (t_ns (M,), [reference, ...])}`` image references per view.
        markers_ns: Times at which a marker topic starts a new episode.
        instruction, target_*, scene_id: Episode text and target when the log carries them.
        warnings: Human-readable warnings raised while reading.
        meta: Reader details for the summary (topic, schema, encoding, decoder, counts).
    """

    path: Path
    t_ns: NDArray[np.int64]
    positions: NDArray[np.float64]
    orientations: NDArray[np.float64] | None = None
    velocities: NDArray[np.float64] | None = None
    features: NDArray[np.float32] | None = None
    feature_t_ns: NDArray[np.int64] | None = None
    views: dict[str, Any] | None = None
    images: dict[str, tuple[NDArray[np.int64], list[str]]] = field(default_factory=dict)
    markers_ns: NDArray[np.int64] | None = None
    instruction: str = ""
    target_category: str | None = None
    target_description: str | None = None
    target_position: NDArray[np.float64] | None = None
    scene_id: str | None = None
    warnings: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(len(self.t_ns))
