"""MultiTracker on rendered multi-object sequences with known ground truth."""
import warnings

import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.images import background
from gotrack_cv.data.motion import crossing_trajectories, motion_stats
from gotrack_cv.data.synthetic import composite, multi_object_sequence
from gotrack_cv.core.errors import GoTrackError, InvalidInputError
from gotrack_cv.core.geometry import pose_from_rt, rotation_error_deg, transform_points
from gotrack_cv.tracking.f2f import object_roi
from gotrack_cv.tracking.multi import _overlap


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
        x = np.round(mt.trackers[1].tracked_pixels).astype(int)
        assert len(x) >= 12 and not cover[x[:, 1], x[:, 0]].any()
        assert rotation_error_deg(res[1][1], poses[1][i]) < 3.0


def _turn(axis, deg):
    a = np.asarray(axis, float)
    return cv2.Rodrigues(a / np.linalg.norm(a) * np.radians(deg))[0]


@pytest.fixture(scope="module")
def crossing(box, blob, camera):
    """The box, 450 mm away, sliding across the blob at 700 mm and covering up to ~half of it:
    frames, poses per object, and the blob's visible share (z-buffer)."""
    n = 16
    blob_poses = np.stack([pose_from_rt(_turn([0, 1, 0.3], i) @ _turn([1, 2, 0.5], 40), [0, 0, 700]) for i in range(n)])
    box_poses = np.stack([pose_from_rt(_turn([1, 0, 0.2], 0.8 * i) @ _turn([0.3, 1, 0.2], -30),
                                       [-90 + 180 * i / (n - 1), -40, 450]) for i in range(n)])
    renderers = [g.RaycastRenderer(box), g.RaycastRenderer(blob)]
    bg = background(camera.width, camera.height, 3)
    out = [composite(renderers, camera, [box_poses[i], blob_poses[i]], bg) for i in range(n)]
    return [o[0] for o in out], (box_poses, blob_poses), np.array([o[1][1] for o in out])


def test_an_object_passing_behind_another_keeps_its_cues_off_it(box, blob, camera, crossing):
    # the blob's region lines and edge samples never sit on the box in front of it, and it stays on track
    frames, (box_poses, blob_poses), visible = crossing
    assert visible.min() < 0.6  # the box really covers a good part of the blob
    mt = g.MultiTracker.create(camera)
    mt.add(box, frames[0], box_poses[0])
    mt.add(blob, frames[0], blob_poses[0])
    front = g.RaycastRenderer(box)
    covered = 0
    for i in range(1, len(frames)):
        (ok_a, _), (ok_b, pose) = mt.update(frames[i])
        assert ok_a and ok_b
        assert rotation_error_deg(pose, blob_poses[i]) < 5.0 and np.linalg.norm(pose[:3, 3] - blob_poses[i][:3, 3]) < 30.0
        cover = front.render(box_poses[i], camera, roi=True).mask
        t = mt.trackers[1]
        lines = np.round(t.region.lines.crop.crop_to_image(t.region.lines.c)).astype(int)
        samples = np.round(camera.project(transform_points(pose, t.edges.X))).astype(int)
        for uv in (lines, samples):
            uv = uv[(uv >= 0).all(1) & (uv[:, 0] < camera.width) & (uv[:, 1] < camera.height)]
            assert not cover[uv[:, 1], uv[:, 0]].any()
        covered += visible[i] < 0.9
    assert covered >= 5


def test_crossing_trajectories(box, blob, camera):
    # the crossing scene moves as stated, stays in view, never interpenetrates, and objects do cross
    models = [box, blob, blob]
    poses = crossing_trajectories(models, camera, 150, seed=3)
    centres = [P[:, :3, :3] @ m.center + P[:, :3, 3] for m, P in zip(models, poses)]
    for m, P, c in zip(models, poses, centres):
        st = motion_stats(P, m.center)
        assert abs(st["trans_mean"] - 4.0) < 0.3 and abs(st["rot_mean"] - 1.5) < 0.15
        assert st["trans_max"] > 8.0  # the bursts
        r = m.radius * camera.K[0, 0] / c[:, 2]
        uv = camera.project(c)
        assert (uv[:, 0] - r >= 0).all() and (uv[:, 0] + r <= camera.width).all()
        assert (uv[:, 1] - r >= 0).all() and (uv[:, 1] + r <= camera.height).all()
    crossings = 0
    for a in range(3):
        for b in range(a + 1, 3):
            assert (np.linalg.norm(centres[a] - centres[b], axis=1) > 0.7 * (models[a].radius + models[b].radius)).all()
            boxes = [[object_roi(models[k], poses[k][i], camera, 0) for i in range(150)] for k in (a, b)]
            crossings += sum(_overlap(p, q) for p, q in zip(*boxes))
    assert crossings > 20


def test_a_3x4_pose_is_a_pose_for_the_covers_too(box, blob, camera, crossing):
    # the one pose-or-box rule (tracking.from_box.is_box): [R|t] as 3x4 is a pose, so the box in
    # front covers the blob's colour statistics exactly as with the 4x4 pose
    frames, (box_poses, blob_poses), visible = crossing
    i = int(np.argmin(visible))
    hists = []
    for P in (blob_poses[i], blob_poses[i][:3]):
        mt = g.MultiTracker.create(camera)
        mt.add(box, frames[i], box_poses[i])
        mt.add(blob, frames[i], P)
        hists.append(mt.trackers[1].region.hist_f)
    assert np.array_equal(*hists)
    assert g.tracking.from_box.is_box((10, 20, 30, 40)) and not g.tracking.from_box.is_box(blob_poses[i][:3])
