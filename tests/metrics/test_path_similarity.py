"""DTW / nDTW / SDTW against the r4r definition (Ilharco et al. 2019)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.metrics import dtw, dtw_batch, ndtw, ndtw_batch, sdtw

PRED = [(0, 0), (1, 0), (2, 0), (3, 0)]
REF = [(0, 0), (1, 0), (2, 1), (3, 2)]


def _naive_dtw(p, r):
    p, r = np.asarray(p, float), np.asarray(r, float)
    d = np.full((len(p) + 1, len(r) + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, len(p) + 1):
        for j in range(1, len(r) + 1):
            c = np.linalg.norm(p[i - 1] - r[j - 1])
            d[i, j] = c + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
    return d[-1, -1]


def test_ilharco_four_point_example():
    assert dtw(PRED, REF) == pytest.approx(3.0)
    assert ndtw(PRED, REF, threshold=3.0) == pytest.approx(0.77880078307140488, abs=1e-12)
    assert round(ndtw(PRED, REF, threshold=3.0), 4) == 0.7788
    assert sdtw(PRED, REF, success=1.0, threshold=3.0) == pytest.approx(0.7788007830714049)
    assert sdtw(PRED, REF, success=0.0, threshold=3.0) == 0.0


def test_default_threshold_is_20m():
    assert ndtw(PRED, REF) == pytest.approx(np.exp(-3.0 / (4 * 20.0)))


def test_dtw_hand_case_unequal_lengths():
    # path stays at the origin; reference walks 0,1,2: every reference point matches the
    # single path point -> 0 + 1 + 2.
    assert dtw([(0, 0, 0)], [(0, 0, 0), (1, 0, 0), (2, 0, 0)]) == pytest.approx(3.0)


def test_batch_matches_naive_dp_on_random_pairs():
    rng = np.random.default_rng(3)
    ps = [rng.normal(size=(rng.integers(1, 25), 3)) for _ in range(25)]
    rs = [rng.normal(size=(rng.integers(1, 25), 3)) for _ in range(25)]
    got = dtw_batch(ps, rs)
    want = np.array([_naive_dtw(p, r) for p, r in zip(ps, rs, strict=True)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        ndtw_batch(ps, rs), [ndtw(p, r) for p, r in zip(ps, rs, strict=True)], rtol=1e-12
    )


coords = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
paths = st.lists(st.tuples(coords, coords, coords), min_size=1, max_size=20)


@settings(max_examples=60, deadline=None)
@given(paths, paths)
def test_ndtw_range_and_identity(p, r):
    v = ndtw(p, r)
    assert 0.0 < v <= 1.0
    assert ndtw(r, r) == 1.0


def test_batch_exact_across_groups_blocks_and_orientation():
    # Lengths spread over several column groups, both orientations (path longer or shorter
    # than the reference) and tiny cost blocks, so every bookkeeping path of dtw_batch runs.
    rng = np.random.default_rng(11)
    sizes = [(1, 1), (1, 40), (40, 1), (3, 70), (70, 3), (12, 12), (55, 9), (9, 55), (30, 31)]
    sizes += [(int(a), int(b)) for a, b in rng.integers(1, 60, (15, 2))]
    ps = [np.cumsum(rng.normal(size=(n, 3)), 0) * 5 for n, _ in sizes]
    rs = [np.cumsum(rng.normal(size=(m, 3)), 0) * 5 for _, m in sizes]
    want = np.array([_naive_dtw(p, r) for p, r in zip(ps, rs, strict=True)])
    for cells in (7, 500, 1 << 20):
        got = dtw_batch(ps, rs, block_cells=cells)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # DTW is symmetric; the batch may swap each pair's roles without changing the value.
    np.testing.assert_allclose(dtw_batch(rs, ps), want, rtol=1e-12, atol=1e-12)
    # A pair's value does not depend on the other pairs of its batch.
    alone = np.array([dtw(p, r) for p, r in zip(ps, rs, strict=True)])
    np.testing.assert_allclose(alone, want, rtol=1e-12, atol=1e-12)


def test_episode_ndtw_uses_the_executed_path_resampled_at_1m():
    # The points that enter DTW (data_specs/metrics.md): the sim-rate executed path (start +
    # every flown point), resampled by arc length at <= 1 m, against the 1 m reference.
    from nkbench.geometry import resample_path
    from nkbench.metrics import EpisodeTrace, episode_metrics

    ref = np.column_stack([np.arange(11.0), np.zeros(11), np.full(11, 5.0)])  # 10 m, 1 m
    executed = np.column_stack([np.arange(21) * 0.5, np.zeros(21), np.full(21, 5.0)])  # 0.5 m
    decisions = executed[::10]  # one decision per 5 m

    def run(path):
        tr = EpisodeTrace(path, decisions, decisions, path[-1], False)
        return episode_metrics([tr], [ref], [ref[-1]], [10.0], [decisions])["ndtw"][0]

    assert run(executed) == 1.0  # resampled onto the reference's own points
    assert ndtw(executed, ref) < 1.0  # raw sim-rate points would not match
    assert ndtw(decisions, ref) < 1.0  # nor decision-rate points
    bent = executed + np.column_stack([np.zeros(21), np.sin(np.arange(21) / 3.0), np.zeros(21)])
    assert run(bent) == pytest.approx(ndtw(resample_path(bent, 1.0), ref), rel=1e-12)
