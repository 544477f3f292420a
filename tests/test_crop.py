import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import look_at_pose, transform_points


@pytest.mark.parametrize("dist", [None, [-0.2, 0.05, 0.001, -0.001, 0.0]])
def test_points_agree_in_crop_and_image(box, dist):
    cam = g.Camera([[650, 0, 320], [0, 650, 256], [0, 0, 1]], 640, 512, dist)
    T = look_at_pose([300, -250, 350])
    T[:3, 3] += [120, -60, 0]
    crop = g.make_crop(box, T, cam, size=224)
    P = box.sample_points(200)
    uv_img = cam.project(transform_points(T, P))
    uv_crop = crop.camera.project(transform_points(crop.pose_to_crop(T), P))
    assert np.abs(crop.crop_to_image(uv_crop) - uv_img).max() < 0.01
    assert np.abs(crop.image_to_crop(uv_img) - uv_crop).max() < 0.01
    np.testing.assert_allclose(crop.pose_from_crop(crop.pose_to_crop(T)), T, atol=1e-12)
    # the object is inside the crop
    assert uv_crop.min() > 0 and uv_crop.max() < 223


def test_warp_matches_rendering_in_crop(box, camera):
    """Warping a full-frame rendering into the crop equals rendering the crop directly."""
    T = look_at_pose([250, 150, 380])
    r = g.RaycastRenderer(box)
    full = r.render(T, camera)
    crop = g.make_crop(box, T, camera, size=160)
    direct = r.render(crop.pose_to_crop(T), crop.camera)
    warped = crop.warp(full.mask.astype(np.uint8) * 255) > 127
    iou = (warped & direct.mask).sum() / (warped | direct.mask).sum()
    assert iou > 0.95  # the crop is upsampled, so edges are resampled


def test_behind_camera_raises(box, camera):
    T = np.eye(4)
    T[2, 3] = -500
    with pytest.raises(InvalidInputError, match="behind"):
        g.make_crop(box, T, camera)
