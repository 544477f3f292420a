import numpy as np
import pytest

from gotrack_cv import Camera
from gotrack_cv.core.camera import as_bgr
from gotrack_cv.core.errors import InvalidInputError, InvalidTypeError

K = [[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]]


def test_validation():
    with pytest.raises(InvalidInputError, match="K.*shape"):
        Camera(np.eye(4), 640, 480)
    with pytest.raises(InvalidInputError, match="focal"):
        Camera([[0, 0, 1], [0, 1, 1], [0, 0, 1]], 640, 480)
    with pytest.raises(InvalidInputError, match="NaN"):
        Camera([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]], 640, 480)
    with pytest.raises(InvalidInputError, match="width"):
        Camera(K, 0, 480)
    with pytest.raises(InvalidTypeError, match="height"):
        Camera(K, 640, "480")
    with pytest.raises(InvalidInputError, match="dist"):
        Camera(K, 640, 480, dist=[0.1, 0.2, 0.3])


@pytest.mark.parametrize("dist", [None, [-0.2, 0.05, 0.001, -0.002, 0.0]])
def test_project_backproject_round_trip(dist, rng):
    cam = Camera(K, 640, 480, dist)
    P = np.c_[rng.uniform(-100, 100, (50, 2)), rng.uniform(300, 900, 50)]
    uv = cam.project(P)
    np.testing.assert_allclose(cam.backproject(uv, P[:, 2]), P, atol=1e-5)


def test_from_dict_bop_and_scaled():
    cam = Camera.from_dict({"fx": 600, "fy": 610, "cx": 320, "cy": 240, "width": 640, "height": 480})
    np.testing.assert_allclose(cam.K, K)
    half = cam.scaled(0.5)
    assert half.size == (320, 240)
    # the same 3D point lands on the same (scaled) image location
    P = np.array([[30.0, -20.0, 500.0]])
    np.testing.assert_allclose((cam.project(P) + 0.5) * 0.5 - 0.5, half.project(P), atol=1e-9)


def test_as_bgr_conversions():
    g = np.full((4, 5), 7, np.uint8)
    assert as_bgr(g).shape == (4, 5, 3)
    assert as_bgr(np.zeros((4, 5, 4), np.uint8)).shape == (4, 5, 3)
    assert as_bgr(np.ones((4, 5, 3), np.float32))[0, 0, 0] == 255
    with pytest.raises(InvalidInputError, match="empty"):
        as_bgr(np.zeros((0, 5, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="None"):
        as_bgr(None)
    with pytest.raises(InvalidTypeError, match="dtype"):
        as_bgr(np.zeros((4, 5, 3), np.int64))
    with pytest.raises(InvalidInputError, match="does not match"):
        as_bgr(np.zeros((4, 5, 3), np.uint8), camera=Camera(K, 640, 480))
