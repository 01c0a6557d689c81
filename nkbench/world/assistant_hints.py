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
    index: ReferenceIndex | None = None,
) -> NDArray[np.int64]:
    """Stage hint from the reference path (TravelUAV ``use_gt`` rules, ENU).

    Args:
        positions: (B, 3) current positions.
        yaws: (B,) current ENU headings.
        n_states: (B,) states seen so far in the episode (the step index).
        reference_paths: (B, N, 3) reference paths padded to N points.
        ref_lengths: (B,) valid points per row (at least 1).
        down_depth: (B,) metres of clearance below (down view); None skips that rule.
        index: A :class:`ReferenceIndex` of exactly these paths; the same result, found
            without scanning every point (build it once per batch of episodes).

    Returns:
        (B,) int64 indices into HINT_WORDS.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    goal, end = reference_goal(p, reference_paths, ref_lengths, index)
    return hint_from_goal(p, yaws, n_states, goal, end, down_depth)


def reference_goal(
    positions: ArrayLike,
    reference_paths: ArrayLike,
    ref_lengths: ArrayLike,
    index: ReferenceIndex | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The look-ahead goal point (B, 3) and the path's end (B, 3) of :func:`reference_hint`."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    b = len(p)
    ref = np.asarray(reference_paths, dtype=np.float64).reshape(b, -1, 3)
    n = ref.shape[1]
    lengths = np.clip(np.asarray(ref_lengths, dtype=np.int64).reshape(b), 1, n)
    tgt = _look_ahead_brute(p, ref, lengths) if index is None else index.look_ahead(p)
    rows = np.arange(b)
    return ref[rows, tgt], ref[rows, lengths - 1]


def hint_from_goal(
    positions: ArrayLike,
    yaws: ArrayLike,
    n_states: ArrayLike,
    goal: NDArray[np.float64],
    end: NDArray[np.float64],
    down_depth: ArrayLike | None = None,
) -> NDArray[np.int64]:
    """:func:`reference_hint` from its goal and end points (row by row, any batch)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    b = len(p)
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


def _look_ahead_brute(
    p: NDArray[np.float64], ref: NDArray[np.float64], lengths: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Index of the first reference point at or past the nearest (xy) that is > 3 m away."""
    n = ref.shape[1]
    valid = np.arange(n)[None, :] < lengths[:, None]
    dxy = np.hypot(ref[..., 0] - p[:, None, 0], ref[..., 1] - p[:, None, 1])
    dxy = np.where(valid, dxy, np.inf)
    nearest = np.argmin(dxy, axis=1)
    ahead = (np.arange(n)[None, :] >= nearest[:, None]) & valid & (dxy > LOOK_AHEAD_M)
    return np.where(ahead.any(axis=1), np.argmax(ahead, axis=1), lengths - 1)


def _dist(pts: NDArray[np.float64], p: NDArray[np.float64], dims: int) -> NDArray[np.float64]:
    """Distances (B, M) from p (B, 3) to pts (B, M, 3): xy (hypot) or 3-D (norm)."""
    if dims == 2:
        return np.hypot(pts[..., 0] - p[:, None, 0], pts[..., 1] - p[:, None, 1])
    return np.linalg.norm(pts - p[:, None, :], axis=2)


class ReferenceIndex:
    """Exact nearest-point queries on padded reference paths without scanning every point.

    Each path is cut into chunks of ``chunk`` consecutive points with a bounding circle (xy)
    and sphere (3-D). A query measures the few chunks whose bound can hold the nearest point
    and checks that every other chunk's bound is farther than the best point found; rows where
    that check fails (far off a convoluted path) fall back to the full scan, so results are
    identical to the brute-force definitions (same distance expressions, lowest index on ties).

    Args:
        reference_paths: (B, N, 3) padded paths (see :func:`pad_paths`).
        ref_lengths: (B,) valid points per row.
        chunk: Points per chunk.
        candidates: Chunks measured per query before the check.
    """

    def __init__(
        self,
        reference_paths: ArrayLike,
        ref_lengths: ArrayLike,
        chunk: int = 16,
        candidates: int = 3,
    ) -> None:
        ref = np.asarray(reference_paths, dtype=np.float64)
        b = ref.shape[0]
        self.ref = ref.reshape(b, -1, 3)
        n = self.ref.shape[1]
        self.lengths = np.clip(np.asarray(ref_lengths, dtype=np.int64).reshape(b), 1, n)
        self.chunk = int(chunk)
        nc = -(-n // self.chunk)
        self.n_chunks = nc
        self.candidates = min(int(candidates), nc)
        j = np.arange(nc * self.chunk)
        valid = j[None, :] < self.lengths[:, None]
        padded = self.ref[:, np.minimum(j, n - 1)].reshape(b, nc, self.chunk, 3)
        ok = valid.reshape(b, nc, self.chunk)
        self.chunk_valid = ok[:, :, 0]
        # Rounding slack so a bound never exceeds a distance computed in float64.
        scale = 1.0 + float(np.abs(self.ref).max(initial=0.0))
        self._bounds = {}
        for dims in (2, 3):
            q = padded[..., :dims]
            lo = np.where(ok[..., None], q, np.inf).min(axis=2)
            hi = np.where(ok[..., None], q, -np.inf).max(axis=2)
            has = self.chunk_valid[..., None]
            centre = (np.where(has, lo, 0.0) + np.where(has, hi, 0.0)) / 2.0
            rad = np.sqrt(((q - centre[:, :, None, :]) ** 2).sum(-1))
            rad = np.where(ok, rad, 0.0).max(axis=2) + 1e-9 * scale + 1e-6
            # Coordinates split per axis: bounds are measured with broadcasting on (B, C).
            self._bounds[dims] = (
                tuple(np.ascontiguousarray(centre[..., a]) for a in range(dims)),
                rad,
            )
        # Flat (B * N, 3) points and per-axis copies for gathers by row * N + index.
        self._flat = np.ascontiguousarray(self.ref.reshape(-1, 3))
        self._x = np.ascontiguousarray(self._flat[:, 0])
        self._y = np.ascontiguousarray(self._flat[:, 1])
        self._row0 = (np.arange(b) * n)[:, None]

    def take(self, rows: NDArray[np.int64]) -> ReferenceIndex:
        """The index of paths ``rows`` only (the same padded width and bounds per row, so
        every query of a kept row gives what it gave here)."""
        rows = np.asarray(rows, dtype=np.int64)
        out = object.__new__(ReferenceIndex)
        out.ref = self.ref[rows]
        out.lengths = self.lengths[rows]
        out.chunk, out.n_chunks, out.candidates = self.chunk, self.n_chunks, self.candidates
        out.chunk_valid = self.chunk_valid[rows]
        out._bounds = {
            dims: (tuple(np.ascontiguousarray(c[rows]) for c in centre), rad[rows])
            for dims, (centre, rad) in self._bounds.items()
        }
        out._flat = np.ascontiguousarray(out.ref.reshape(-1, 3))
        out._x = np.ascontiguousarray(out._flat[:, 0])
        out._y = np.ascontiguousarray(out._flat[:, 1])
        out._row0 = (np.arange(len(rows)) * out.ref.shape[1])[:, None]
        return out

    def _dist_at(self, j: NDArray[np.int64], p: NDArray[np.float64], dims: int) -> NDArray:
        """:func:`_dist` to the points at indices j (B, M) (clipped to the padded width)."""
        flat = self._row0 + np.minimum(j, self.ref.shape[1] - 1)
        if dims == 2:
            return np.hypot(
                np.take(self._x, flat) - p[:, None, 0], np.take(self._y, flat) - p[:, None, 1]
            )
        return _dist(np.take(self._flat, flat, axis=0), p, 3)

    def nearest(
        self, positions: ArrayLike, dims: int = 2
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Index (B,) of the nearest valid point (xy if dims == 2, else 3-D) and its distance.

        Ties go to the lowest index, as ``np.argmin`` over the full path would.
        """
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        b, k, n = len(p), self.chunk, self.ref.shape[1]
        centre, rad = self._bounds[dims]
        sq = (centre[0] - p[:, 0:1]) ** 2
        for a in range(1, dims):
            sq += (centre[a] - p[:, a : a + 1]) ** 2
        lb = np.where(self.chunk_valid, np.sqrt(sq) - rad, np.inf)
        m = self.candidates
        if self.n_chunks > m:
            cand = np.argpartition(lb, m - 1, axis=1)[:, :m]
        else:
            cand = np.broadcast_to(np.arange(self.n_chunks), (b, self.n_chunks))
        j = (cand[:, :, None] * k + np.arange(k)).reshape(b, -1)
        ok = j < self.lengths[:, None]
        d = np.where(ok, self._dist_at(j, p, dims), np.inf)
        best = d.min(axis=1)
        idx = np.where(d == best[:, None], j, np.iinfo(np.int64).max).min(axis=1)
        rest = lb.copy()
        np.put_along_axis(rest, cand, np.inf, axis=1)
        redo = np.nonzero(~(rest.min(axis=1, initial=np.inf) > best))[0]
        if len(redo):
            valid = np.arange(n)[None, :] < self.lengths[redo, None]
            full = np.where(valid, _dist(self.ref[redo], p[redo], dims), np.inf)
            idx[redo] = np.argmin(full, axis=1)
            best[redo] = full[np.arange(len(redo)), idx[redo]]
        return idx.astype(np.int64), best

    def look_ahead(self, positions: ArrayLike) -> NDArray[np.int64]:
        """:func:`reference_hint`'s goal index: first point at/after the nearest > 3 m away."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        from nkbench.world.kernels.lookahead import look_ahead_rows  # noqa: PLC0415 (numba: lazy)

        (cx, cy), rad = self._bounds[2]
        out = np.empty(len(p), np.int64)
        look_ahead_rows(
            np.ascontiguousarray(p[:, 0]),
            np.ascontiguousarray(p[:, 1]),
            self._x,
            self._y,
            self.ref.shape[1],
            self.lengths,
            self.chunk,
            cx,
            cy,
            rad,
            self.chunk_valid,
            LOOK_AHEAD_M,
            out,
        )
        return out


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
    positions: ArrayLike,
    reference_paths: ArrayLike,
    ref_lengths: ArrayLike,
    index: ReferenceIndex | None = None,
) -> NDArray[np.float64]:
    """3-D distance (B,) from each position to the nearest point of its padded reference.

    ``index`` (a :class:`ReferenceIndex` of these paths) gives the same values faster.
    """
    if index is not None:
        return index.nearest(positions, 3)[1]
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
