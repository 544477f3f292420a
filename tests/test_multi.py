"""MultiTracker on rendered multi-object sequences with known ground truth."""
import warnings

import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.synthetic import multi_object_sequence
from gotrack_cv.core.errors import GoTrackError, InvalidInputError
from gotrack_cv.core.geometry import rotation_error_deg


def _scene(models, camera, n, offsets, seed=5):
    """Frames of several objects side by side over one photo (z-buffered), and their poses."""
    return multi_object_sequence(models, camera, n, offsets, seed, rot_speed_deg=1.0)


@pytest.fixture(scope="module")
def two(box, blob, camera):
    # the box on the left, the blob on the right, 600 mm away
    return _scene([box, blob], camera, 12, [np.array([-130.0, 0, 100]), np.array([130.0, 0, 100])])


def test_tracks_several_objects(box, blob, camera, two):
    frames, poses = two
    mt = g.MultiTracker.create(camera)
    assert mt.add(box, frames[0], poses[0][0]) == 0
    assert mt.add(blob, frames[0], poses[1][0]) == 1
    for i in range(1, len(frames)):
        res = mt.update(frames[i])
        assert len(res) == 2
        for (ok, pose), P in zip(res, poses):
            assert ok and rotation_error_deg(pose, P[i]) < 3.0
            assert np.linalg.norm(pose[:3, 3] - P[i][:3, 3]) < 15.0


def test_a_lost_object_never_stops_the_others(box, blob, camera, two):
    frames, poses = two
    mt = g.MultiTracker.create(camera)
    mt.add(box, frames[0], poses[0][0])
    mt.add(blob, frames[0], poses[1][0])
    for i in range(1, len(frames)):
        img = frames[i].copy()
        if 3 <= i < 7:
            img[:, : camera.width // 2] = 0  # the box's half of the view is covered
        (ok_a, _), (ok_b, pose_b) = mt.update(img)
        if 3 <= i < 7:
            assert not ok_a
        assert ok_b and rotation_error_deg(pose_b, poses[1][i]) < 3.0
    assert ok_a  # the box came back on its own


def test_bad_input(box, camera, two):
    frames, poses = two
    mt = g.MultiTracker.create(camera)
    with pytest.raises(GoTrackError, match="before add"):
        mt.update(frames[0])
    behind = poses[0][0].copy()
    behind[2, 3] = -behind[2, 3]
    with pytest.raises(InvalidInputError, match="behind the camera"):
        mt.add(box, frames[0], behind)
    with pytest.raises(InvalidInputError, match="box"):
        mt.add(box, frames[0], (10.0, 10.0, -5.0, 20.0))  # refused before any estimator is built
    with pytest.raises(g.InvalidTypeError, match="camera"):
        g.MultiTracker.create("camera")
    assert len(mt) == 0
    # the single tracker's unit rule: a mesh in m with a pose in mm is warned about, as init does
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        metres = g.ObjectModel(box.vertices / 1000.0, box.faces, name="box_in_metres")
    with pytest.warns(UserWarning, match="units"):
        mt.add(metres, frames[0], poses[0][0])
    with pytest.warns(UserWarning, match="units"):
        g.TrackerGoTrack.create(metres, camera).init(frames[0], poses[0][0])


def test_add_takes_a_box(box, blob, camera, two):
    # a box goes to the object's estimator (here one that knows the answer), with no units question
    frames, poses = two

    class Known:
        def __init__(self, pose):
            self.pose, self.boxes = pose, []

        def estimate(self, image, box):
            self.boxes.append(box)
            return self

    est = Known(poses[1][0])
    mt = g.MultiTracker.create(camera)
    mt.add(box, frames[0], poses[0][0])
    b = g.box_from_pose(blob, camera, poses[1][0])
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*units")
        assert mt.add(blob, frames[0], b, estimator=est) == 1
    assert est.boxes == [b]
    for i in range(1, 5):
        (ok_a, _), (ok_b, pose_b) = mt.update(frames[i])
        assert ok_a and ok_b and rotation_error_deg(pose_b, poses[1][i]) < 3.0


def test_objects_occlude_each_other(box, blob, camera):
    # the box in front covers 28-39 % of the blob: the blob's tracked points never sit on the box
    frames, poses = _scene([box, blob], camera, 8, [np.array([40.0, 20, -100]), np.array([60.0, 0, 150])])
    mt = g.MultiTracker.create(camera)
    mt.add(box, frames[0], poses[0][0])
    mt.add(blob, frames[0], poses[1][0])
    front = g.RaycastRenderer(box)
    for i in range(1, len(frames)):
        res = mt.update(frames[i])
        assert all(ok for ok, _ in res)
        cover = front.render(poses[0][i], camera, roi=True).mask
        x = np.round(mt.trackers[1].tracks.x).astype(int)
        assert len(x) >= 12 and not cover[x[:, 1], x[:, 0]].any()
        assert rotation_error_deg(res[1][1], poses[1][i]) < 3.0
