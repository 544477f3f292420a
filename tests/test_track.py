"""TrackerGoTrack on rendered sequences with known ground truth."""
import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.metrics import cm_deg_success
from gotrack_cv.data.motion import MotionParams, motion_stats, rbot_sequence, rbot_trajectory
from gotrack_cv.data.synthetic import make_sequence
from gotrack_cv.core.errors import GoTrackError, InvalidInputError
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, transform_points, translation_error


@pytest.fixture(scope="module")
def sequence(box, camera):
    return list(make_sequence(box, camera, n_frames=50, seed=3))


@pytest.fixture(scope="module")
def slow_sequence(box, camera):
    return list(make_sequence(box, camera, n_frames=40, seed=4, rot_speed_deg=1.0))


@pytest.fixture(scope="module")
def burst(box, camera):
    """36 frames of RBOT-like motion with one burst (15 mm / 5 deg per frame at its peak)."""
    return list(rbot_sequence(box, camera, n_frames=36, seed=5, params=MotionParams(bursts_per_200=6.0)))


@pytest.fixture(scope="module")
def grey_burst(grey_box, camera):
    """The burst's motion with the untextured box."""
    return list(rbot_sequence(grey_box, camera, n_frames=36, seed=5, params=MotionParams(bursts_per_200=6.0)))


def run(tracker, frames):
    tracker.init(frames[0].bgr, frames[0].pose)
    out = [tracker.update(f.bgr) for f in frames[1:]]
    rot = [rotation_error_deg(p, f.pose) for (_, p), f in zip(out, frames[1:])]
    tra = [translation_error(p, f.pose) for (_, p), f in zip(out, frames[1:])]
    return out, np.array(rot), np.array(tra)


def test_tracks_accurately_and_uses_frame_to_frame(box, camera, sequence):
    tr = g.TrackerGoTrack.create(box, camera)
    out, rot, tra = run(tr, sequence)
    assert all(ok for ok, _ in out)
    # (a face-on view of the box late in this sequence makes rotation ill-conditioned for any
    # monocular method: bound the 90th percentile rather than the worst frame)
    assert np.percentile(rot, 90) < 5.0 and np.median(rot) < 2.0
    assert np.percentile(tra, 90) < 10.0 and np.median(tra) < 4.0  # mm, object 500 mm away
    st = tr.stats
    assert st.frames == len(sequence) - 1
    assert st.f2f_accepted >= 0.75 * st.frames  # most frames need no registration
    assert st.registrations <= 0.25 * st.frames
    assert 0.8 <= tr.score <= 1.0
    assert set(st.stage_ms) >= {"f2f_flow", "f2f_fit", "edges"}


def test_loss_is_reported_and_recovered(box, camera, slow_sequence):
    frames = slow_sequence
    tr = g.TrackerGoTrack.create(box, camera)
    tr.init(frames[0].bgr, frames[0].pose)
    oks, events = [], []
    for i, f in enumerate(frames[1:], 1):
        img = np.zeros_like(f.bgr) if 15 <= i < 19 else f.bgr  # blank frames: camera covered
        ok, pose = tr.update(img)
        oks.append(ok)
        events.append(tr.last_event)
        if 15 <= i < 19:
            assert not ok and tr.score < 0.5 and tr.last_event == "lost"
            # the points and their frame stay those of the last tracked frame (Lucas-Kanade from there re-acquires)
            assert tr.last_grey.max() > 0 and len(tr.tracked_pixels) >= tr.params.points.min_points
        if tr.last_event == "reacquired":
            assert rotation_error_deg(pose, f.pose) < 3.0
    assert all(oks[:14])
    assert all(oks[-10:])  # re-acquired without user action
    assert tr.stats.reacquisitions >= 1 and "reacquired" in events


def test_object_leaving_view_is_a_state(box, camera, sequence):
    tr = g.TrackerGoTrack.create(box, camera)
    tr.init(sequence[0].bgr, sequence[0].pose)
    bg = sequence[0].bgr.copy()
    bg[:] = cv2.GaussianBlur(sequence[0].bgr, (0, 0), 30)  # object gone
    oks = [tr.update(bg)[0] for _ in range(3)]
    assert not any(oks)
    ok, pose = tr.update(sequence[1].bgr)  # it comes back near the last pose
    assert ok and rotation_error_deg(pose, sequence[1].pose) < 3.0


@pytest.mark.parametrize("flow", ["lk"] + [f for f in g.available_flows() if f != "onnx"])
def test_every_flow_backend_tracks(box, camera, sequence, flow):
    tr = g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(points=g.TrackerGoTrack.PointParams(flow=flow, flow_kwargs={})))
    out, rot, _ = run(tr, sequence[:4])
    assert all(ok for ok, _ in out) and rot.max() < 3.0


def test_user_flow_object(box, camera, sequence):
    class Farneback(g.FlowBackend):
        calls = 0

        def calc(self, a, b):
            Farneback.calls += 1
            return cv2.calcOpticalFlowFarneback(g.core.camera.as_gray(a), g.core.camera.as_gray(b), None,
                                                0.5, 3, 15, 3, 5, 1.2, 0)

    tr = g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(points=g.TrackerGoTrack.PointParams(flow=Farneback())))
    out, rot, _ = run(tr, sequence[:4])
    assert Farneback.calls >= 3 and rot.max() < 3.0


def test_bad_input(box, camera, sequence):
    tr = g.TrackerGoTrack.create(box, camera)
    with pytest.raises(GoTrackError, match="before init"):
        tr.update(sequence[0].bgr)
    bad = sequence[0].pose.copy()
    bad[1, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        tr.init(sequence[0].bgr, bad)
    # a malformed box is refused before the pose estimator onboards the model
    with pytest.raises(InvalidInputError, match="box"):
        tr.init(sequence[0].bgr, (10.0, 10.0, -5.0, 20.0))
    assert tr.estimator is None
    tr.init(sequence[0].bgr, sequence[0].pose)
    with pytest.raises(InvalidInputError, match="does not match"):
        tr.update(cv2.resize(sequence[1].bgr, (320, 256)))
    with pytest.raises(InvalidInputError, match="tau_i"):
        g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(points=g.TrackerGoTrack.PointParams(tau_i=1.5)))
    # grayscale and BGRA frames are converted, not rejected
    ok1, _ = tr.update(cv2.cvtColor(sequence[1].bgr, cv2.COLOR_BGR2GRAY))
    ok2, p2 = tr.update(cv2.cvtColor(sequence[2].bgr, cv2.COLOR_BGR2BGRA))
    assert ok1 and ok2 and rotation_error_deg(p2, sequence[2].pose) < 3.0


@pytest.fixture(scope="module")
def grey_box(box):
    # the box's geometry without its texture: registration has nothing to match, tracking must not care
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return g.ObjectModel(box.vertices, box.faces, name="grey_box")


def test_tracking_starts_when_registration_cannot(grey_box, camera, sequence):
    tr = g.TrackerGoTrack.create(grey_box, camera)
    # no registration can be trusted on a grey model; the silhouette-edge check agrees with the pose
    assert tr.init(sequence[0].bgr, sequence[0].pose)
    out = [tr.update(f.bgr) for f in sequence[1:20]]
    rot = [rotation_error_deg(p, f.pose) for (_, p), f in zip(out, sequence[1:20])]
    assert all(ok for ok, _ in out) and max(rot) < 3.0
    assert tr.stats.f2f_accepted == 19 and tr.stats.lost_frames == 0


def test_drift_is_corrected_without_appearance(grey_box, camera, sequence):
    # the user's pose is 3 deg off and no registration runs: the points seeded at that pose carry
    # the error along; the contour cues (the silhouette edges and the region's colour statistics)
    # pull it in
    pts = grey_box.sample_points(300)

    def px(P, T):  # mean reprojection distance of the model's surface points
        return np.linalg.norm(camera.project(transform_points(P, pts)) - camera.project(transform_points(T, pts)), axis=1).mean()

    pose0 = perturb_pose(sequence[0].pose, np.random.default_rng(0), 3.0, 0.0)
    err = {}
    for edges in (False, True):
        # no registration at all (none at init, no corrections): only the contour cues can pull
        params = g.TrackerGoTrack.Params(joint=g.TrackerGoTrack.JointParams(edges=edges, region=edges),
                                         recovery=g.TrackerGoTrack.RecoveryParams(init_iterations=0, register_every=0))
        tr = g.TrackerGoTrack.create(grey_box, camera, params)
        tr.init(sequence[0].bgr, pose0)
        for f in sequence[1:16]:
            ok, pose = tr.update(f.bgr)
        err[edges] = px(pose, sequence[15].pose)
    assert px(pose0, sequence[0].pose) > 2.5
    assert err[False] > 2.5 and err[True] < 1.2


def test_a_wrong_pose_is_flagged(grey_box, camera, sequence):
    rng = np.random.default_rng(1)
    tr = g.TrackerGoTrack.create(grey_box, camera)
    assert not tr.init(sequence[0].bgr, perturb_pose(sequence[0].pose, rng, 15.0, 20.0))
    out = [tr.update(f.bgr) for f in sequence[1:6]]
    assert not out[0][0]
    # ok only once the tracker has found the object again (re-acquisition), never while off
    assert all(rotation_error_deg(p, f.pose) < 5.0 for (ok, p), f in zip(out, sequence[1:6]) if ok)


class _Clock:
    """A stand-in for ``time``: every reading advances ``tick_ms``, so a registration step costs the
    same number of ticks whatever the machine's load (the budget is tested on counted work)."""

    def __init__(self, tick_ms: float):
        self.t, self.tick = 0.0, tick_ms / 1e3

    def perf_counter(self) -> float:
        self.t += self.tick
        return self.t


def test_time_while_lost_is_bounded(box, camera, slow_sequence, monkeypatch):
    from gotrack_cv.tracking import reacquire, step, track

    frames = slow_sequence
    blank = np.zeros_like(frames[0].bgr)
    for budget in (1e-3, 30.0):
        tr = g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(recovery=g.TrackerGoTrack.RecoveryParams(budget_ms=budget)))
        tr.init(frames[0].bgr, frames[0].pose)
        clock = _Clock(2.0)
        for mod in (track, step, reacquire):
            monkeypatch.setattr(mod, "time", clock)
        tr.update(blank)  # lost
        regs, per_update = tr.stats.registrations, []
        for _ in range(4):
            ms0 = tr.stats.total_ms
            ok, _ = tr.update(blank)
            assert not ok and tr.last_event == "lost"
            per_update.append(tr.stats.registrations - regs)
            regs = tr.stats.registrations
            if budget > 1:  # a step starts only while its measured cost still fits the budget
                assert tr.stats.total_ms - ms0 <= budget
        # a tiny budget leaves no room for registration steps; 30 ms runs them on every update, and
        # no more than fit: a step reads the clock 5 times (10 ms here), so at most 2 per update
        assert per_update == [0] * 4 if budget < 1 else all(1 <= n <= 2 for n in per_update)
        assert tr.stats.reacquire_ms > 0 and "reacquire" in tr.stats.stage_ms
        monkeypatch.undo()


def test_motion_has_rbot_statistics(box, camera):
    st = motion_stats(rbot_trajectory(box, camera, 200, seed=0), box.center)
    assert 6.0 < st["trans_mean"] < 6.7 and 2.0 < st["rot_mean"] < 2.4  # mm, deg per frame
    assert 13.0 < st["trans_max"] < 15.5 and 4.5 < st["rot_max"] < 5.3  # the bursts
    assert 450 < st["distance_mean"] < 650
    x2 = motion_stats(rbot_trajectory(box, camera, 200, seed=0, params=MotionParams(speed=2.0)), box.center)
    assert x2["trans_mean"] == pytest.approx(2 * st["trans_mean"], rel=0.05)


def test_tracking_survives_a_burst(grey_box, camera, grey_burst):
    # an untextured object: Lucas-Kanade finds little to hold on to, the prediction and the contour cues must
    burst = grey_burst
    st = motion_stats(np.stack([f.pose for f in burst]), grey_box.center)
    assert st["trans_max"] > 12.0 and st["rot_max"] > 4.0  # the burst is in the sequence
    tr = g.TrackerGoTrack.create(grey_box, camera)
    tr.init(burst[0].bgr, burst[0].pose)
    out = [tr.update(f.bgr) for f in burst[1:]]
    assert all(cm_deg_success(p, f.pose) for (_, p), f in zip(out, burst[1:]))
    assert sum(ok for ok, _ in out) >= 0.9 * len(out)


def test_tracking_goes_on_when_the_points_fail(grey_box, camera):
    # RBOT's noisy variant with a burst on an untextured object: Gaussian noise starves
    # Lucas-Kanade (most points fail their forward-backward check) while the contour still holds;
    # the region and edge cues carry the fit and the loss detector, not the point count, decides
    frames = list(rbot_sequence(grey_box, camera, n_frames=30, seed=5, variant="noisy",
                                params=MotionParams(bursts_per_200=6.0)))
    tr = g.TrackerGoTrack.create(grey_box, camera)
    tr.init(frames[0].bgr, frames[0].pose)
    starved = 0
    for f in frames[1:]:
        ok, pose = tr.update(f.bgr)
        assert tr.last_event != "lost" and cm_deg_success(pose, f.pose)
        starved += tr.health.points < tr.params.points.tau_i
    assert starved >= 3  # the points really failed on several frames


def test_a_misaligned_pose_is_reported_within_a_few_frames(grey_box, camera, burst):
    # started 12 deg / 30 mm off the truth: no more than 3 frames in a row may be ok while off
    tr = g.TrackerGoTrack.create(grey_box, camera)
    tr.init(burst[0].bgr, perturb_pose(burst[0].pose, np.random.default_rng(2), 12.0, 30.0))
    off = streak = 0
    for f in burst[1:16]:
        ok, pose = tr.update(f.bgr)
        bad = not cm_deg_success(pose, f.pose)
        off += bad
        streak = streak + 1 if ok and bad else 0
        assert streak <= 3
    assert off >= 3  # the start really was misaligned for a while


def test_reacquisition_recovers_during_fast_motion(box, camera, burst):
    # the camera is covered for 3 frames while the object goes on moving at RBOT's speed
    tr = g.TrackerGoTrack.create(box, camera)
    tr.init(burst[0].bgr, burst[0].pose)
    out = []
    for i, f in enumerate(burst[1:], 1):
        ok, pose = tr.update(np.zeros_like(f.bgr) if 12 <= i < 15 else f.bgr)
        out.append((ok, cm_deg_success(pose, f.pose)))
        if 12 <= i < 15:
            assert not ok and tr.last_event == "lost"
    assert tr.stats.reacquisitions >= 1
    assert all(ok and s for ok, s in out[-12:])  # found again within a few frames, and says so


def test_region_cue_leads_where_the_points_lack_texture(box, camera, sequence):
    """Lucas-Kanade points on weak texture slide (smooth vertex colours, blur): there the region
    cue's weight in the joint fit grows to ``region_boost``; on a well textured object the points
    lead (factor ~1), and ``region_boost=1`` switches it off."""
    tr = g.TrackerGoTrack.create(box, camera)
    tr.init(sequence[0].bgr, sequence[0].pose)
    x = tr.tracked_pixels
    sharp = g.tracking.f2f.Frame(sequence[0].bgr, camera)
    smooth = g.tracking.f2f.Frame(cv2.GaussianBlur(sequence[0].bgr, (0, 0), 4), camera)
    assert tr.cues.region_boost(sharp, x) < 1.5
    assert tr.cues.region_boost(smooth, x) == pytest.approx(tr.params.joint.region_boost)
    off = g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(joint=g.TrackerGoTrack.JointParams(region_boost=1.0)))
    assert off.cues.region_boost(smooth, x) == 1.0
