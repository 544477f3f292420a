"""2D boxes the cv2 way: gt.box_from_pose and tracker.box against the rendered silhouette's
cv2.boundingRect; boxes that cannot give a pose are refused in words about boxes."""
import warnings

import cv2
import numpy as np
import pytest

import gotrack_cv as gt
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.data.synthetic import random_pose
from gotrack_cv.core.boxes import validate_box
from gotrack_cv.pose.estimate import PoseEstimator
from gotrack_cv.pose.onboarding import OnboardingParams


def rendered_rect(model, camera, pose):
    return cv2.boundingRect(gt.viz.render_mask(model, camera, pose).astype(np.uint8))


def corner_gap(a, b) -> int:
    """Largest difference (px) between the first and last pixels of boxes a and b."""
    corners = lambda r: np.array([r[0], r[1], r[0] + r[2] - 1, r[1] + r[3] - 1])  # noqa: E731
    return int(np.abs(corners(a) - corners(b)).max())


def test_box_from_pose_is_the_silhouettes_bounding_rect(box, camera):
    rng = np.random.default_rng(4)
    for _ in range(5):
        T = random_pose(box, camera, rng)
        got, want = gt.box_from_pose(box, camera, T), rendered_rect(box, camera, T)
        assert corner_gap(got, want) <= 1, (got, want)  # the mask samples pixel centres


def test_box_from_pose_is_cut_to_the_image_or_none(box, camera):
    T = random_pose(box, camera, np.random.default_rng(1))
    z = T[2, 3]  # move the object's centre onto the right border of the image
    T[:3, 3] = z * np.linalg.inv(camera.K) @ [camera.width - 1, camera.height / 2, 1] - T[:3, :3] @ box.center
    got, want = gt.box_from_pose(box, camera, T), rendered_rect(box, camera, T)
    assert got[0] + got[2] == camera.width and corner_gap(got, want) <= 1, (got, want)
    far = T.copy()
    far[0, 3] += 10 * T[2, 3]  # far right of the image
    assert gt.box_from_pose(box, camera, far) is None
    assert gt.box_from_pose(box, camera, far, clip=False)[0] > camera.width
    behind = T.copy()
    behind[2, 3] = -behind[2, 3]
    assert gt.box_from_pose(box, camera, behind) is None


def test_tracker_box_follows_its_pose(box, camera):
    T = random_pose(box, camera, np.random.default_rng(2))
    r = gt.RaycastRenderer(box).render(T, camera)
    tracker = gt.TrackerGoTrack.create(box, camera)
    assert tracker.box is None  # before init
    tracker.init(r.bgr, T)
    assert tracker.box == gt.box_from_pose(box, camera, tracker.pose)
    assert corner_gap(tracker.box, rendered_rect(box, camera, T)) <= 2


@pytest.mark.parametrize("bad, words", [((300, 250, 1, 1), "too small"),
                                        ((600, 400, 200, 200), "inside"),
                                        ((-180, -180, 200, 200), "inside")])
def test_boxes_without_a_pose_are_refused_in_box_words(camera, bad, words):
    with pytest.raises(InvalidInputError, match=words):
        validate_box(bad, camera)


def test_a_box_partly_outside_is_accepted(camera):
    assert validate_box((-20, 100, 100, 80), camera) == (-20.0, 100.0, 100.0, 80.0)  # 80 % inside


def test_init_from_a_box_warns_about_no_units(box, camera, tmp_path):
    """The pose of a small box is the estimator's own: no m-vs-mm warning (the user gave no pose)."""
    T = random_pose(box, camera, np.random.default_rng(3))
    T[:3, 3] *= 4.0  # far away: a small box (the units check would warn for a pose this far)
    r = gt.RaycastRenderer(box).render(T, camera)
    tracker = gt.TrackerGoTrack.create(box, camera)
    tracker.estimator = PoseEstimator.create(box, camera, PoseEstimator.Params(
        onboarding=OnboardingParams(n_views=12, n_inplane=4), cache_dir=str(tmp_path), top_k=1))
    rect = cv2.boundingRect(r.mask.astype(np.uint8))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tracker.init(r.bgr, rect)
