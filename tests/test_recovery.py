"""Losing an object and finding it again: the loss detector's rule, the whole-image search and the
recovery events of the tracking benchmark (known ground truth throughout)."""
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.metrics import cm_deg_success
from gotrack_cv.core.geometry import rotation_error_deg, translation_error
from gotrack_cv.cues.region import RegionModality, RegionParams
from gotrack_cv.data import events, images
from gotrack_cv.data.meshes import printed_carton
from gotrack_cv.tracking.health import Health, LossDetector, LossParams
from gotrack_cv.tracking.search import GlobalSearch


def test_loss_is_declared_after_lose_after_bad_frames_in_a_row():
    det = LossDetector(LossParams(lose_after=3))
    good, bad = Health(edge=0.9, region=0.8, points=0.9), Health(edge=0.0, region=0.0, points=0.0)
    det.reset(good)
    assert det.update(good)[1:] == (True, False)
    lost = [det.update(Health(**vars(bad)))[2] for _ in range(2)]
    assert lost == [False, False]  # two bad frames are not yet a loss ...
    assert det.update(Health(**vars(good)))[1:] == (True, False)  # ... and a good one starts the count again
    lost = [det.update(Health(**vars(bad)))[2] for _ in range(3)]
    assert lost == [False, False, True]  # the third bad frame in a row is


def _scene(model, camera, pose, seed=3):
    img = images.background(camera.width, camera.height, seed=seed).copy()
    r = g.RaycastRenderer(model).render(pose, camera)
    img[r.mask] = r.bgr[r.mask]
    return img


@pytest.fixture(scope="module")
def carton():
    return printed_carton((150.0, 100.0, 50.0), seed=4)


@pytest.fixture(scope="module")
def moved(carton, camera):
    """Poses A (start) and B (150 mm to the side, turned 12 deg): where the object was last seen
    and where it comes back."""
    A = g.geometry.look_at_pose([120.0, -180.0, 420.0])
    A[:3, 3] += [-80.0, 0.0, 0.0]
    B = A.copy()
    turn = g.geometry.rotated_about_center(A, carton.center, 12.0)[2]  # about the camera's y axis
    B[:3, :3] = turn[:3, :3]
    B[:3, 3] = turn[:3, 3] + [150.0, 30.0, 0.0]
    return A, B


def test_search_finds_the_object_where_it_came_back(carton, camera, moved):
    A, B = moved
    region = RegionModality(carton, camera, RegionParams(view_distance=10.0))
    assert region.start(_scene(carton, camera, A), A)
    search = GlobalSearch()
    c = B[:3, :3] @ carton.center + B[:3, 3]
    radius = carton.radius * camera.K[0, 0] / c[2]
    found = search.candidates(_scene(carton, camera, B), region, radius)
    uv = camera.project(c[None])[0]
    assert found and np.hypot(found[0][0] - uv[0], found[0][1] - uv[1]) < 0.5 * radius
    # with the object gone there is nothing like it in the photo
    assert search.candidates(images.background(camera.width, camera.height, seed=3), region, radius) == []


def test_tracker_finds_an_object_that_moved_while_covered(carton, camera, moved):
    A, B = moved
    at_a, at_b = _scene(carton, camera, A), _scene(carton, camera, B)
    empty = images.background(camera.width, camera.height, seed=3)
    tr = g.TrackerGoTrack.create(carton, camera)
    assert tr.init(at_a, A)
    for _ in range(3):
        assert tr.update(at_a)[0]
    states = []
    for _ in range(6):  # the object is gone
        ok, _ = tr.update(empty)
        assert not ok
        states.append(tr.state)
    assert tr.last_event == "lost"
    # lost (the update that declares it, then search.after lost updates near the last poses), then searching
    k, n = states.index("lost"), tr.params.recovery.search.after + 1
    assert states[k:] == ["lost"] * n + ["searching"] * (len(states) - k - n), states
    back = []
    for _ in range(10):  # it is back, 150 mm away
        ok, pose = tr.update(at_b)
        back.append(ok and cm_deg_success(pose, B))
    assert any(back[:8]) and back[-1] and tr.state == "tracking"
    assert rotation_error_deg(pose, B) < 3.0 and translation_error(pose, B) < 10.0
    assert tr.stats.reacquisitions >= 1


def test_event_sequences_hide_and_show_the_object(camera):
    model = printed_carton(seed=1)
    p = events.EventParams(start=6, ramp=3, hold=6)
    for event, hidden in (("blackout", True), ("leave", True), ("passing", False)):
        frames = list(events.event_sequence(model, camera, 26, seed=2, event=event, params=p))
        shown = np.array([f.meta["shown"] for f in frames])
        assert shown[:5].min() > 0.9 and shown[-3:].min() > 0.9  # seen before and after the event
        window = events.event_window(shown)
        if hidden:  # gone (less than 10 % seen) for the held frames, back (half seen) after them
            assert window is not None and window[0] <= p.start + p.ramp and window[1] >= p.start + p.ramp + p.hold
            assert shown[p.start + p.ramp + 1:p.start + p.ramp + p.hold - 1].max() < 0.1
        else:  # a passing object covers a good part of it, all of it for a few frames at most
            assert shown.min() < 0.7 and (shown < 0.1).sum() <= 3
    with pytest.raises(ValueError, match="event"):
        next(events.event_sequence(model, camera, 5, event="vanish"))


def test_points_reacquisition_needs_the_loss_detectors_ok_and_keeps_the_colours(carton, camera, moved):
    """Points that Lucas-Kanade finds again may sit on whatever covers the object: a restart from
    them (PnP) must be called ok by the loss detector, against the separation seen while tracking,
    and leaves the colour statistics learned while tracking as they were.  Here the object's pixels
    come back where they were, but inside and outside no longer differ (its surroundings are drawn
    from its own colours): the points agree, the contour does not.  No time for registration steps
    (``budget_ms``): a trusted registration may restart anywhere, the points alone may not."""
    A, _ = moved
    at_a = _scene(carton, camera, A)
    mask = g.RaycastRenderer(carton).render(A, camera).mask
    rng = np.random.default_rng(0)
    blend = at_a.copy()
    obj = at_a[mask]
    blend[~mask] = obj[rng.integers(0, len(obj), int((~mask).sum()))]
    tr = g.TrackerGoTrack.create(carton, camera, g.TrackerGoTrack.Params(
        recovery=g.TrackerGoTrack.RecoveryParams(budget_ms=1e-3)))
    assert tr.init(at_a, A)
    for _ in range(3):
        assert tr.update(at_a)[0]
    hist_f = tr.region.hist_f.copy()
    assert not tr.update(np.zeros_like(at_a))[0] and tr.state == "lost"
    events_seen = []
    for _ in range(3):
        ok, _ = tr.update(blend)
        events_seen.append((ok, tr.state))
        assert not ok  # the contour separates nothing: never ok ...
    assert all(state != "tracking" for _, state in events_seen), events_seen  # ... nor a restart
    np.testing.assert_array_equal(tr.region.hist_f, hist_f)
