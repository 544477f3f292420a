import numpy as np
import pytest

from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, transform_points
from gotrack_cv.cues.base import projection_jacobian
from gotrack_cv.cues.points import PointModality
from gotrack_cv.fit.optimize import FitParams, apply_update, fit

K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def _pose():
    T = np.eye(4)
    T[:3, 3] = [20.0, -10.0, 500.0]
    return T


def _project(T, X):
    P = transform_points(T, X)
    return P[:, :2] / P[:, 2:] * 600.0 + [320, 240]


def test_projection_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    T, center = _pose(), np.array([5.0, 2.0, -3.0])
    X = rng.uniform(-50, 50, (20, 3))
    J = projection_jacobian(transform_points(T, X), T[:3, :3] @ center + T[:3, 3], K)
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        num = (_project(apply_update(T, d, center), X) - _project(apply_update(T, -d, center), X)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, k], num, rtol=1e-4, atol=1e-6)


def test_update_rotates_about_the_object_centre():
    T, center = _pose(), np.array([10.0, 0.0, 0.0])
    c = transform_points(T, center)[0]
    moved = apply_update(T, [0, 0.3, 0, 0, 0, 0], center)
    np.testing.assert_allclose(transform_points(moved, center)[0], c, atol=1e-9)
    assert rotation_error_deg(moved, T) == pytest.approx(np.degrees(0.3))


def test_point_fit_recovers_the_pose_despite_outliers():
    rng = np.random.default_rng(1)
    T = _pose()
    X = rng.uniform(-50, 50, (300, 3))
    x = _project(T, X) + rng.normal(0, 0.3, (300, 2))
    x[:60] += rng.uniform(-40, 40, (60, 2))  # 20 % gross outliers
    start = perturb_pose(T, rng, 5.0, 10.0)
    res = fit([PointModality(K, X, x)], start, np.zeros(3), 100.0, FitParams(iterations=15))
    assert rotation_error_deg(res.pose, T) < 0.3
    assert np.linalg.norm(res.pose[:3, 3] - T[:3, 3]) < 2.0
    assert res.cost < res.cost_start


def test_prior_keeps_an_unconstrained_fit_at_the_start_pose():
    T = _pose()
    res = fit([PointModality(K, np.zeros((0, 3)), np.zeros((0, 2)))], T, np.zeros(3), 100.0,
              FitParams(prior_rot=1.0, prior_trans=1.0))
    np.testing.assert_array_equal(res.pose, T)
    assert res.iterations == 0


def test_mismatched_points_raise():
    with pytest.raises(InvalidInputError, match="points2d"):
        PointModality(K, np.zeros((3, 3)), np.zeros((2, 2)))
