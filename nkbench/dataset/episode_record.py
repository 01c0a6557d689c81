"""In-memory episodes: what producers (synth, convert) hand to the writer, and labels."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nkbench.geometry import (
    cumulative_arclength,
    interpolate_along,
    path_length,
    resample_path,
    yaw_from_quat,
    yaw_rotate_to_body,
)

EASY_MAX_M = 250.0  # TravelUAV code: <= 250 m easy, > 250 m hard.
REFERENCE_SPACING_M = 1.0


def difficulty_of(ref_path_length_m: float) -> str:
    """'easy' when the reference path is at most 250 m long, else 'hard' (TravelUAV code)."""
    return "easy" if ref_path_length_m <= EASY_MAX_M else "hard"


@dataclass
class EpisodeRecord:
    """One episode as producers build it before writing.

    Required: ``split``, ``episode_id``, ``timestamps`` (T,), ``positions`` (T, 3) ENU metres,
    ``orientations`` (T, 4) w,x,y,z. Everything else is optional and derived when missing:
    the dense ``reference_path`` from ``full_rate_positions`` (or the step positions), the
    labels (``waypoints``, ``lookahead``, ``stop``) from the reference path.
    """

    split: str
    episode_id: str
    timestamps: NDArray[np.float64]
    positions: NDArray[np.float64]
    orientations: NDArray[np.float64]
    instruction: str = ""
    scene_id: str | None = None
    target_category: str | None = None
    target_description: str | None = None
    target_position: NDArray[np.float64] | None = None
    source: str = ""
    source_hash: str = ""
    full_rate_positions: NDArray[np.float64] | None = None
    reference_path: NDArray[np.float64] | None = None
    ref_path_length_m: float | None = None
    step_arclength: NDArray[np.float64] | None = None
    velocities: NDArray[np.float32] | None = None
    features: NDArray[np.float32] | None = None  # (T, V, D) or (T, V*D)
    image_refs: list[list[str]] | None = None
    hints: list[str | None] | None = None
    waypoints: NDArray[np.float32] | None = None
    lookahead: NDArray[np.float32] | None = None  # (T, K, 3)
    stop: NDArray[np.bool_] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(len(self.timestamps))

    def finalize(self, k: int, spacing_m: float) -> EpisodeRecord:
        """Fill the derived fields in place (reference path, length, labels) and return self."""
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        self.positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        self.orientations = np.asarray(self.orientations, dtype=np.float64).reshape(-1, 4)
        full = self.full_rate_positions if self.full_rate_positions is not None else self.positions
        full = np.asarray(full, dtype=np.float64).reshape(-1, 3)
        if self.ref_path_length_m is None:
            self.ref_path_length_m = path_length(full)
        if self.reference_path is None:
            self.reference_path = resample_path(full, REFERENCE_SPACING_M)
        self.reference_path = np.asarray(self.reference_path, dtype=np.float64).reshape(-1, 3)
        ref_s = cumulative_arclength(self.reference_path)
        if self.step_arclength is None:
            self.step_arclength = project_onto_path(self.positions, self.reference_path, ref_s)
        if self.lookahead is None:
            self.lookahead = lookahead_labels(
                self.positions,
                self.orientations,
                self.reference_path,
                self.step_arclength,
                k,
                spacing_m,
                ref_s,
            )
        if self.waypoints is None:
            self.waypoints = step_waypoints(self.positions, self.orientations)
        if self.stop is None:
            stop = np.zeros(self.n_steps, dtype=bool)
            if self.n_steps:
                stop[-1] = True
            self.stop = stop
        return self


def project_onto_path(
    points: NDArray[np.float64],
    path: NDArray[np.float64],
    path_s: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Arc length along ``path`` of the nearest vertex to each point, kept non-decreasing.

    Works in chunks so long converted logs stay within bounded memory.
    """
    s_all = cumulative_arclength(path) if path_s is None else path_s
    out = np.empty(len(points))
    chunk = max(1, 2_000_000 // max(len(path), 1))
    for i in range(0, len(points), chunk):
        p = points[i : i + chunk]
        d = ((p[:, None, :] - path[None, :, :]) ** 2).sum(-1)
        out[i : i + chunk] = s_all[np.argmin(d, axis=1)]
    return np.maximum.accumulate(out) if len(out) else out


LABEL_CHUNK = 8_192  # steps per block of label work: bounded temporaries on long episodes


def lookahead_labels(
    positions: NDArray[np.float64],
    orientations: NDArray[np.float64],
    reference_path: NDArray[np.float64],
    step_arclength: NDArray[np.float64],
    k: int,
    spacing_m: float,
    ref_s: NDArray[np.float64] | None = None,
) -> NDArray[np.float32]:
    """K label waypoints per step in the heading frame: reference points at s_t + (k+1)*spacing.

    Computed in blocks of steps (every value depends on its own step only, so the result is
    the same as in one block) so a million-step episode needs no (T, K, 3) float64 temporaries.
    """
    ref_s = cumulative_arclength(reference_path) if ref_s is None else ref_s
    offsets = spacing_m * np.arange(1, k + 1)[None, :]
    out = np.empty((len(positions), k, 3), dtype=np.float32)
    for i in range(0, len(positions), LABEL_CHUNK):
        j = slice(i, i + LABEL_CHUNK)
        s = step_arclength[j, None] + offsets
        pts = interpolate_along(reference_path, s, ref_s)  # (T, K, 3)
        yaw = yaw_from_quat(orientations[j])
        rel = pts - positions[j, None, :]
        out[j] = yaw_rotate_to_body(rel, np.broadcast_to(yaw[:, None], rel.shape[:2]))
    return out


def step_waypoints(
    positions: NDArray[np.float64], orientations: NDArray[np.float64]
) -> NDArray[np.float32]:
    """Heading-frame displacement from each step to the next (zeros on the last step)."""
    d = np.zeros_like(positions)
    if len(positions) > 1:
        d[:-1] = positions[1:] - positions[:-1]
    out = np.empty(d.shape, dtype=np.float32)
    for i in range(0, len(d), LABEL_CHUNK):  # per-step values: blocks give the same result
        j = slice(i, i + LABEL_CHUNK)
        out[j] = yaw_rotate_to_body(d[j], yaw_from_quat(orientations[j]))
    return out
