"""ATE with Umeyama alignment and per-step drift errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.geometry import quat_from_euler, quat_to_matrix
from nkbench.metrics import AteResult, ate, step_errors, umeyama


def test_ate_raw_by_hand():
    ref = np.zeros((4, 3))
    est = np.array([[3.0, 4, 0], [0, 0, 0], [0, 0, 1], [0, 2, 0]])  # errors 5, 0, 1, 2
    r = ate(est, ref)
    assert isinstance(r, AteResult)
    assert r.rmse == pytest.approx(np.sqrt((25 + 0 + 1 + 4) / 4))
    assert r.mean == pytest.approx(2.0)
    assert r.median == pytest.approx(1.5)
    assert r.max == pytest.approx(5.0) and r.min == 0.0
    assert r.std == pytest.approx(np.std([5, 0, 1, 2]))
    assert float(r) == r.rmse
    assert ate(est, ref, stat="max") == pytest.approx(5.0)
    with pytest.raises(ValueError):
        ate(est, ref, align="se2")


def test_step_errors_clamp_to_last_reference():
    est = np.array([[0.0, 0, 0], [1, 0, 0], [5, 0, 0]])
    ref = np.array([[0.0, 0, 0], [2, 0, 0]])
    np.testing.assert_allclose(step_errors(est, ref), [0.0, 1.0, 3.0])


def _rot(r, p, y):
    return quat_to_matrix(quat_from_euler(r, p, y))


angles = st.floats(-3.0, 3.0)


@settings(max_examples=40, deadline=None)
@given(angles, angles, angles, st.floats(-50, 50), st.floats(0.2, 5.0), st.integers(0, 10_000))
def test_rigid_copy_is_zero_after_se3_and_scaled_copy_after_sim3(a, b, c, shift, scale, seed):
    ref = np.random.default_rng(seed).normal(scale=20.0, size=(30, 3))
    rot = _rot(a, b, c)
    moved = ref @ rot.T + shift
    assert ate(moved, ref, align="se3", stat="rmse") == pytest.approx(0.0, abs=1e-6)
    scaled = scale * ref @ rot.T + shift
    assert ate(scaled, ref, align="sim3", stat="rmse") == pytest.approx(0.0, abs=1e-6)
    # se3 cannot undo a real scale change
    if abs(scale - 1.0) > 0.1:
        assert ate(scaled, ref, align="se3", stat="rmse") > 1e-3


def test_umeyama_recovers_transform():
    ref = np.random.default_rng(1).normal(size=(50, 3))
    rot = _rot(0.3, -0.2, 1.1)
    est = 0.5 * (ref - 2.0) @ rot  # est = 0.5 R^T (ref - 2)
    r, t, c = umeyama(est, ref, with_scale=True)
    np.testing.assert_allclose(c * est @ r.T + t, ref, atol=1e-9)
    assert c == pytest.approx(2.0)
