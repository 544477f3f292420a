"""The contracts users rely on, each written so that breaking its guarded line turns it red
(the line and the red result of each hand mutation are in the commit that added this file):

- do no harm: a refinement that cannot beat the start pose's own score returns the start pose
  unchanged with ``ok=False`` (both refiners);
- the tracker's registration consistency gate: a registration that is confident (high q, many
  inliers) but disagrees with the tracked points never replaces the tracked pose;
- the tracker's loss declaration: once the object has vanished from the frames, or another object
  stands in its place, ``update`` says ``ok=False``.

They use public behaviour only: the refiners' and the tracker's results, with a refinement step
replaced by one that proposes a known-bad pose (the only way to make every candidate worse than
the start on purpose).
"""
import dataclasses

import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg
from gotrack_cv.data.images import background
from gotrack_cv.data.synthetic import PHOTOS, make_refinement_samples, make_sequence

SEED = 3


@pytest.fixture(scope="module")
def scene(box, camera):
    return next(make_refinement_samples(box, camera, n=1, seed=11))


@pytest.fixture(scope="module")
def frames(box, camera):
    return list(make_sequence(box, camera, n_frames=13, seed=SEED))


def test_joint_refiner_returns_an_outscoring_start_unchanged(box, camera, scene, monkeypatch):
    from gotrack_cv.pose.hypotheses import RankScore
    ref = g.JointRefiner.create(box, camera)
    worse = perturb_pose(scene.pose, np.random.default_rng(0), 2.0, 2.0)
    ref.joint.start(scene.bgr, scene.pose)
    rank = RankScore(ref.joint, scene.pose)  # the refiner's ranking score (res.score)
    s_true, s_worse = rank(scene.pose), rank(worse)
    # the test means something: the worse pose would pass every other check (it scores above
    # min_score), only the comparison with the start's score can refuse it
    assert ref.params.min_score <= s_worse < s_true
    monkeypatch.setattr(ref.joint, "run", lambda pose, *a, **k: worse.copy())  # fit and refit both propose it
    res = ref.refine(scene.bgr, scene.pose)
    assert not res.ok and "no improvement" in res.reason
    np.testing.assert_array_equal(res.pose, scene.pose)
    assert res.score == res.score_start == pytest.approx(s_true)


def test_registration_refiner_returns_an_outscoring_start_unchanged(box, camera, scene, monkeypatch):
    ref = g.GoTrackRefiner.create(box, camera, g.GoTrackRefiner.Params(hypotheses_deg=0))
    worse = perturb_pose(scene.pose, np.random.default_rng(0), 3.0, 3.0)
    real = ref.register

    def worse_registration(image, pose, *a, **k):  # the true correspondences, a worse pose and q
        reg = real(image, pose, *a, **k)
        return dataclasses.replace(reg, pose=worse.copy(), q=0.9 * reg.quality_at(pose, ref.params.pnp.threshold))

    monkeypatch.setattr(ref, "register", worse_registration)
    res = ref.refine(scene.bgr, scene.pose)
    # without the comparison with the start, q and the inliers would pass min_q / min_inliers
    assert res.registration.q >= ref.params.min_q and res.n_inliers >= ref.params.min_inliers
    assert not res.ok and "no improvement" in res.reason
    np.testing.assert_array_equal(res.pose, scene.pose)
    assert res.score == res.score_start > res.registration.q


class _ConfidentlyWrong(g.GoTrackRefiner):
    """A registration step that, once ``wrong`` is set, reports a pose ``deg`` degrees off the pose
    it was asked about with q 0.95 and every match an inlier: trustworthy by q and inliers alone."""

    wrong, deg, calls = False, 20.0, 0

    def register(self, image, pose, *args, **kwargs):
        reg = super().register(image, pose, *args, **kwargs)
        if not self.wrong or reg.pose is None:
            return reg
        self.calls += 1
        c = reg.correspondences
        off = perturb_pose(pose, np.random.default_rng(self.calls), self.deg, 0.0)
        return dataclasses.replace(reg, pose=off, q=0.95,
                                   correspondences=dataclasses.replace(c, inliers=np.ones(len(c), bool)))


def test_tracker_refuses_a_registration_that_disagrees_with_the_tracked_points(box, camera, frames):
    params = g.TrackerGoTrack.Params(recovery=g.TrackerGoTrack.RecoveryParams(register_every=2))
    liar = _ConfidentlyWrong(box, camera, params.refiner)
    tr = g.TrackerGoTrack.create(box, camera, params, refiner=liar)
    assert tr.init(frames[0].bgr, frames[0].pose)
    liar.wrong = True
    errs = []
    for f in frames[1:]:
        ok, pose = tr.update(f.bgr)
        errs.append(rotation_error_deg(pose, f.pose))
        assert ok
    assert liar.calls >= 2  # wrong registrations were asked for (refused ones are asked less often)
    assert tr.stats.corrections == 0
    assert max(errs) < 2.0, errs


def test_tracker_declares_loss_when_the_object_vanishes_or_is_replaced(box, grey_blob, camera, frames):
    empty = background(camera.width, camera.height, SEED, name=PHOTOS[SEED % 9])  # the sequence's own photo
    assert (empty[~frames[5].mask] == frames[5].bgr[~frames[5].mask]).mean() > 0.99
    other = [f.bgr for f in make_sequence(grey_blob, camera, n_frames=6, seed=SEED)]  # same photo, another object
    for name, gone in (("vanished", [empty] * 5), ("replaced", other[1:])):
        tr = g.TrackerGoTrack.create(box, camera)
        tr.init(frames[0].bgr, frames[0].pose)
        before = [tr.update(f.bgr)[0] for f in frames[1:6]]
        assert all(before), name
        after = [tr.update(img)[0] for img in gone]
        assert not any(after[1:]), (name, after)  # at most the first frame after the change may pass
