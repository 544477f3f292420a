import numpy as np
import pytest

from gotrack_cv import geometry as G
from gotrack_cv.core.errors import InvalidInputError


def test_rvec_tvec_round_trip(rng):
    for _ in range(20):
        T = G.pose_from_rt(G.random_rotation(rng, 180), rng.normal(size=3) * 100)
        r, t = G.rvec_tvec_from_pose(T)
        np.testing.assert_allclose(G.pose_from_rvec_tvec(r, t), T, atol=1e-10)


def test_invert_compose(rng):
    A = G.pose_from_rt(G.random_rotation(rng, 90), [1, 2, 3])
    B = G.pose_from_rt(G.random_rotation(rng, 90), [-4, 5, 600])
    np.testing.assert_allclose(G.compose(A, G.invert(A)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(G.invert(G.compose(A, B)), G.compose(G.invert(B), G.invert(A)), atol=1e-12)
    p = rng.normal(size=(5, 3))
    np.testing.assert_allclose(G.transform_points(G.compose(A, B), p), G.transform_points(A, G.transform_points(B, p)))


def test_distances():
    A = G.pose_from_rvec_tvec([0, 0, np.radians(30)], [0, 0, 500])
    B = G.pose_from_rvec_tvec([0, 0, 0], [3, 4, 500])
    assert G.rotation_error_deg(A, B) == pytest.approx(30.0)
    assert G.translation_error(A, B) == pytest.approx(5.0)


def test_perturb_exact_magnitudes(rng):
    T = G.look_at_pose([0, 0, 500])
    P = G.perturb_pose(T, rng, 15.0, 7.0)
    assert G.rotation_error_deg(P, T) == pytest.approx(15.0)
    assert G.translation_error(P, T) == pytest.approx(7.0)


def test_look_at_puts_target_on_axis():
    T = G.look_at_pose([100, -50, 300], target=[10, 20, 30])
    c = G.transform_points(T, [10, 20, 30])[0]
    assert c[0] == pytest.approx(0, abs=1e-9) and c[1] == pytest.approx(0, abs=1e-9) and c[2] > 0


def test_as_pose_rejects_bad_input():
    with pytest.raises(InvalidInputError, match="pose.*shape"):
        G.as_pose(np.eye(3))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        G.as_pose(bad)
    with pytest.raises(InvalidInputError, match="rotation"):
        G.as_pose(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError):  # hierarchy: also a ValueError
        G.as_pose(np.diag([-1.0, 1, 1, 1]))


def test_as_pose_projects_nearly_orthonormal():
    T = np.eye(4)
    T[:3, :3] += 1e-3
    R = G.as_pose(T)[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
