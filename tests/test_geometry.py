import numpy as np
import pytest

from gotrack_cv import geometry as G
from gotrack_cv.core.errors import InvalidInputError, InvalidTypeError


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


GOOD = np.array([[0.0, -1, 0, 10], [1, 0, 0, 20], [0, 0, 1, 500], [0, 0, 0, 1]])  # 90 deg about z, 500 ahead


def _with(T, index, value):
    T = np.array(T, dtype=float)
    T[index] = value
    return T


# each row breaks one check of as_pose (deleting that check turns its row red)
@pytest.mark.parametrize("bad, error, message", [
    ("not a matrix", InvalidTypeError, r"mypose: expected a 4x4 numeric matrix, got str"),
    (np.eye(3), InvalidInputError, r"mypose: expected shape \(4, 4\)"),
    (np.eye(4)[:2], InvalidInputError, r"mypose: expected shape \(4, 4\)"),
    (_with(GOOD, (0, 3), np.nan), InvalidInputError, "mypose: contains NaN"),
    (_with(GOOD, (2, 3), np.inf), InvalidInputError, "mypose: contains NaN or infinite"),
    (_with(GOOD, (3, 2), 1.0), InvalidInputError, r"mypose: last row must be \[0, 0, 0, 1\]"),
    (_with(GOOD, (3, 3), 2.0), InvalidInputError, r"mypose: last row must be \[0, 0, 0, 1\]"),
    (np.diag([2.0, 1, 1, 1]), InvalidInputError, r"mypose: rotation part is not a rotation \(\|R R\^T - I\| = 3"),
    (_with(GOOD, (0, 0), 0.05), InvalidInputError, "mypose: rotation part is not a rotation"),
    (np.diag([-1.0, 1, 1, 1]), InvalidInputError, r"mypose: rotation part is not a rotation .*det = -1"),
])
def test_as_pose_names_each_problem(bad, error, message):
    with pytest.raises(error, match=message):
        G.as_pose(bad, "mypose")
    assert issubclass(error, (TypeError, ValueError))  # callers may catch the builtin kinds


def test_as_pose_accepts_3x4_and_returns_float64_4x4():
    T = G.as_pose(GOOD[:3].astype(np.float32).tolist())
    assert T.shape == (4, 4) and T.dtype == np.float64
    np.testing.assert_array_equal(T, GOOD)
    assert G.as_pose(GOOD) is not None and np.array_equal(G.as_pose(GOOD), GOOD)


def test_as_pose_projects_nearly_orthonormal_onto_the_nearest_rotation():
    T = GOOD.copy()
    T[:3, :3] += 1e-3  # as in BOP ground truth: orthonormal to about 1e-3
    out = G.as_pose(T)
    R = out[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert G.rotation_error_deg(out, GOOD) < 0.2 and np.array_equal(out[:3, 3], GOOD[:3, 3])
    assert not np.array_equal(T[:3, :3], R) and np.array_equal(T[:3, :3], GOOD[:3, :3] + 1e-3)  # input untouched
