"""The assistant's stage hints (UAV-Need-Help), shared by the generator and the sim.

TravelUAV gives the model one stage word per step: ``take off``, ``cruise``, ``left``,
``right`` or ``landing`` (indices into :data:`nkbench.spec.HINT_WORDS`). Two rule sets exist
(shared/reference/TRAVELUAV.md), here in ENU (z up, yaw counter-clockwise, left positive):

* with the reference path (:func:`reference_hint`): look at the first reference point past
  the nearest one that is more than 3 m away in xy. ``take off`` while fewer than 6 states
  were seen, when that point is more than 3 m higher, or when climbing with less than 7 m
  below; ``landing`` when it is more than 7 m lower or the reference end is within 10 m (xy);
  ``left``/``right`` when its bearing differs from the heading by more than 20 degrees;
  otherwise ``cruise``.
* rules only (:func:`rule_hint`): target seen ahead or below -> ``landing``; a side closer
  than 7 m -> turn away; target seen left/right -> turn toward it; less than 7 m below ->
  ``take off``; front closer than 10 m -> turn toward the target's side. No rule -> -1.

Without a hint the model falls back to :func:`default_hint` (``take off`` for the first 20
steps, then ``cruise``). Assistant levels as nkbench composes them: L1 = reference hint every
step (stored in the dataset), L2 = reference hint only when :func:`help_triggered`, L3 =
rule hint only when triggered.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nkbench.spec import HINT_WORDS

TAKE_OFF, CRUISE, LEFT, RIGHT, LANDING = (
    HINT_WORDS.index(w) for w in ("take off", "cruise", "left", "right", "landing")
)
NO_HINT = -1
FRONT, REAR, LEFT_VIEW, RIGHT_VIEW, DOWN = range(5)  # order of nkbench.world.VIEW_NAMES

LOOK_AHEAD_M = 3.0
TAKEOFF_STATES = 6
CLIMB_DZ_M = 3.0
DESCEND_DZ_M = 7.0
DOWN_CLEARANCE_M = 7.0
END_RADIUS_M = 10.0
TURN_DEG = 20.0
SIDE_CLEARANCE_M = 7.0
FRONT_CLEARANCE_M = 10.0
DEFAULT_TAKEOFF_STEPS = 20


def reference_hint(
    positions: ArrayLike,
    yaws: ArrayLike,
    n_states: ArrayLike,
    reference_paths: ArrayLike,
    ref_lengths: ArrayLike,
    down_depth: ArrayLike | None = None,
) -> NDArray[np.int64]:
    """Stage hint from the reference path (TravelUAV ``use_gt`` rules, ENU).

    Args:
        positions: (B, 3) current positions.
        yaws: (B,) current ENU headings.
        n_states: (B,) states seen so far in the episode (the step index).
        reference_paths: (B, N, 3) reference paths padded to N points.
        ref_lengths: (B,) valid points per row (at least 1).
        down_depth: (B,) metres of clearance below (down view); None skips that rule.

    Returns:
        (B,) int64 indices into HINT_WORDS.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    b = len(p)
    ref = np.asarray(reference_paths, dtype=np.float64).reshape(b, -1, 3)
    n = ref.shape[1]
    lengths = np.clip(np.asarray(ref_lengths, dtype=np.int64).reshape(b), 1, n)
    valid = np.arange(n)[None, :] < lengths[:, None]
    dxy = np.hypot(ref[..., 0] - p[:, None, 0], ref[..., 1] - p[:, None, 1])
    dxy = np.where(valid, dxy, np.inf)
    nearest = np.argmin(dxy, axis=1)
    ahead = (np.arange(n)[None, :] >= nearest[:, None]) & valid & (dxy > LOOK_AHEAD_M)
    last = lengths - 1
    tgt = np.where(ahead.any(axis=1), np.argmax(ahead, axis=1), last)
    rows = np.arange(b)
    goal = ref[rows, tgt]
    end = ref[rows, last]
    dz = goal[:, 2] - p[:, 2]
    end_xy = np.hypot(end[:, 0] - p[:, 0], end[:, 1] - p[:, 1])
    bearing = np.arctan2(goal[:, 1] - p[:, 1], goal[:, 0] - p[:, 0])
    turn = (bearing - np.asarray(yaws, dtype=np.float64).reshape(b) + np.pi) % (2 * np.pi) - np.pi
    # A goal straight above or below has no meaningful bearing.
    has_bearing = np.hypot(goal[:, 0] - p[:, 0], goal[:, 1] - p[:, 1]) > 1e-6

    take_off = (np.asarray(n_states).reshape(b) < TAKEOFF_STATES) | (dz > CLIMB_DZ_M)
    if down_depth is not None:
        take_off |= (dz > 0) & (
            np.asarray(down_depth, dtype=np.float64).reshape(b) < DOWN_CLEARANCE_M
        )
    landing = (dz < -DESCEND_DZ_M) | (end_xy < END_RADIUS_M)
    limit = np.radians(TURN_DEG)
    out = np.full(b, CRUISE, dtype=np.int64)
    out = np.where(has_bearing & (turn > limit), LEFT, out)
    out = np.where(has_bearing & (turn < -limit), RIGHT, out)
    out = np.where(landing, LANDING, out)
    return np.where(take_off, TAKE_OFF, out).astype(np.int64)


def rule_hint(
    min_depth: ArrayLike,
    target_visible: ArrayLike,
    target_side: ArrayLike | None = None,
) -> NDArray[np.int64]:
    """Stage hint from the views alone (TravelUAV rules without the reference).

    Args:
        min_depth: (B, V) metres of clearance per view (order of VIEW_NAMES).
        target_visible: (B, V) target detected per view.
        target_side: (B,) sign of the target's bearing (+ left, - right, 0 unknown), used
            when the front is blocked; unknown turns left.

    Returns:
        (B,) int64 hint indices, -1 where no rule fires.
    """
    d = np.asarray(min_depth, dtype=np.float64)
    tv = np.asarray(target_visible, dtype=bool)
    b = len(d)
    side = np.zeros(b) if target_side is None else np.asarray(target_side, dtype=np.float64)
    out = np.full(b, NO_HINT, dtype=np.int64)
    # Lowest priority first; later assignments override.
    front_blocked = d[:, FRONT] < FRONT_CLEARANCE_M
    out = np.where(front_blocked, np.where(side < 0, RIGHT, LEFT), out)
    out = np.where(d[:, DOWN] < DOWN_CLEARANCE_M, TAKE_OFF, out)
    out = np.where(tv[:, RIGHT_VIEW], RIGHT, out)
    out = np.where(tv[:, LEFT_VIEW], LEFT, out)
    left_close = d[:, LEFT_VIEW] < SIDE_CLEARANCE_M
    right_close = d[:, RIGHT_VIEW] < SIDE_CLEARANCE_M
    both = left_close & right_close
    away = np.where(
        both,
        np.where(d[:, LEFT_VIEW] >= d[:, RIGHT_VIEW], LEFT, RIGHT),
        np.where(left_close, RIGHT, LEFT),
    )
    out = np.where(left_close | right_close, away, out)
    out = np.where(tv[:, FRONT] | tv[:, DOWN], LANDING, out)
    return out.astype(np.int64)


def default_hint(n_states: ArrayLike) -> NDArray[np.int64]:
    """What a model assumes without a hint: ``take off`` for 20 steps, then ``cruise``."""
    s = np.asarray(n_states)
    return np.where(s < DEFAULT_TAKEOFF_STEPS, TAKE_OFF, CRUISE).astype(np.int64)


def danger(min_depth: ArrayLike) -> NDArray[np.bool_]:
    """Obstacle proximity per row: side < 7 m, below < 7 m or front < 10 m."""
    d = np.asarray(min_depth, dtype=np.float64)
    return (
        (d[:, LEFT_VIEW] < SIDE_CLEARANCE_M)
        | (d[:, RIGHT_VIEW] < SIDE_CLEARANCE_M)
        | (d[:, DOWN] < DOWN_CLEARANCE_M)
        | (d[:, FRONT] < FRONT_CLEARANCE_M)
    )


def help_triggered(
    min_depth: ArrayLike,
    target_visible: ArrayLike,
    deviation_m: ArrayLike | None = None,
    deviation_threshold_m: float = 10.0,
) -> NDArray[np.bool_]:
    """Whether the assistant speaks this step when it does not always help.

    Triggers: obstacle proximity (:func:`danger`), the target detected in any view, and (L2,
    when ``deviation_m`` is given) a deviation from the reference above the threshold.
    """
    trig = danger(min_depth) | np.asarray(target_visible, dtype=bool).any(axis=1)
    if deviation_m is not None:
        trig |= np.asarray(deviation_m, dtype=np.float64) > deviation_threshold_m
    return trig


def reference_deviation(
    positions: ArrayLike, reference_paths: ArrayLike, ref_lengths: ArrayLike
) -> NDArray[np.float64]:
    """3-D distance (B,) from each position to the nearest point of its padded reference."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(reference_paths, dtype=np.float64).reshape(len(p), -1, 3)
    valid = np.arange(ref.shape[1])[None, :] < np.asarray(ref_lengths).reshape(-1, 1)
    d = np.linalg.norm(ref - p[:, None, :], axis=2)
    return np.where(valid, d, np.inf).min(axis=1)


def pad_paths(paths: list[NDArray[np.float64]]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Pad a list of (N_i, 3) paths to (B, max N, 3) (repeating the last point) + lengths."""
    lengths = np.array([max(len(q), 1) for q in paths], dtype=np.int64)
    n = int(lengths.max(initial=1))
    out = np.zeros((len(paths), n, 3))
    for k, q in enumerate(paths):
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        if len(q):
            out[k, : len(q)] = q
            out[k, len(q) :] = q[-1]
    return out, lengths
