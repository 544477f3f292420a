"""JointRefiner (joint) and GoTrackRefiner (GoTrack's PnP registrations): convergence from known
perturbations on rendered scenes (also drawn with a domain gap), do no harm, failure as a state."""
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.synthetic import make_refinement_samples
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, translation_error
from gotrack_cv.pose.register import Registration


@pytest.fixture(scope="module")
def scenes(box, camera):
    return list(make_refinement_samples(box, camera, n=4, seed=11))


@pytest.fixture(scope="module")
def refiner(box, camera):
    return g.JointRefiner.create(box, camera)


def test_fit_only_uses_region_and_edges_alone(box, camera, scenes):
    """The joint fit without registrations (region + edge cues only; the fastest configuration,
    and the safest at small errors on real photos): every 5 deg start ends within ADD 0.1 d, and
    the rotation error drops on average."""
    from gotrack_cv.core.metrics import add

    p = g.JointRefiner.Params()
    p.joint.registrations = 0
    ref = g.JointRefiner.create(box, camera, p)
    pts = box.sample_points(500)
    rng = np.random.default_rng(8)
    before, after = [], []
    for s in scenes:
        P = perturb_pose(s.pose, rng, 5.0, 4.0)
        res = ref.refine(s.bgr, P)
        assert res.registration is None and "match" not in res.timings
        assert add(res.pose, s.pose, pts) < 0.1 * box.diameter
        before.append(rotation_error_deg(P, s.pose))
        after.append(rotation_error_deg(res.pose, s.pose))
    assert np.mean(after) < 0.8 * np.mean(before)


@pytest.fixture(scope="module")
def pnp_refiner(box, camera):
    return g.GoTrackRefiner.create(box, camera)


@pytest.mark.parametrize("deg", [5.0, 15.0])
def test_converges_from_perturbation(refiner, scenes, box, deg):
    rng = np.random.default_rng(int(deg))
    for s in scenes:
        P = perturb_pose(s.pose, rng, deg, deg * box.diameter / 200)
        res = refiner.refine(s.bgr, P)
        assert res.ok and res.score > res.score_start
        assert rotation_error_deg(res.pose, s.pose) < 2.0
        assert translation_error(res.pose, s.pose) < 0.03 * box.diameter
        assert 1 <= res.iterations and {"fit", "score", "total"} <= set(res.timings)


def test_pnp_method_converges_and_reports_registration(pnp_refiner, scenes, box):
    rng = np.random.default_rng(7)
    for s in scenes[:2]:
        res = pnp_refiner.refine(s.bgr, perturb_pose(s.pose, rng, 10.0, 5.0))
        assert res.ok and res.score > 0.6 and res.n_inliers >= 30
        assert rotation_error_deg(res.pose, s.pose) < 2.0
        assert {"render", "match", "pnp"} <= set(res.timings)
        reg = res.registration
        assert isinstance(reg, Registration) and reg.q == res.score
        assert reg.template.mask.any() and len(reg.correspondences) == len(reg.matches)


def test_register_returns_a_typed_registration(pnp_refiner, scenes):
    s = scenes[0]
    tm = {}
    reg = pnp_refiner.register(s.bgr, perturb_pose(s.pose, np.random.default_rng(1), 3.0, 2.0), timings=tm)
    assert reg.pose is not None and 0.5 < reg.q <= 1.0
    assert rotation_error_deg(reg.pose, s.pose) < 1.5
    assert set(reg.timings) == {"crop", "render", "match", "pnp"} and tm == reg.timings
    c = reg.correspondences
    assert c.points3d.shape[1] == 3 and c.points2d.shape == (len(c), 2) and c.inliers.sum() >= 30


REFINERS = {"joint": lambda m, c: g.JointRefiner.create(m, c),
            "pnp": lambda m, c: g.GoTrackRefiner.create(m, c, g.GoTrackRefiner.Params(hypotheses_deg=0))}


@pytest.mark.parametrize("method", list(REFINERS))
def test_do_no_harm_on_an_unrelated_image(method, box, camera, scenes):
    """Started on a photo the object is not in, the refiner returns its start pose, not ok."""
    from gotrack_cv.data.images import background

    ref = REFINERS[method](box, camera)
    img = background(camera.width, camera.height, seed=5, name="coffee")
    for s in scenes[:2]:
        res = ref.refine(img, s.pose)
        assert not res.ok
        np.testing.assert_array_equal(res.pose, s.pose)
        assert res.score == res.score_start and res.reason


def test_converges_across_a_domain_gap(box, grey_blob, camera):
    """Test images drawn differently from the templates (Phong + coloured light, colour jitter,
    white balance, look-alike clutter, blur, noise): the joint fit still converges."""
    from gotrack_cv.data.domain_gap import make_gap_samples

    ref = g.JointRefiner.create(box, camera)
    rng = np.random.default_rng(3)
    for s in make_gap_samples(box, camera, n=2, seed=4, others=(grey_blob,)):
        P = perturb_pose(s.pose, rng, 8.0, 6.0)
        res = ref.refine(s.bgr, P)
        assert res.ok and res.score > res.score_start
        assert rotation_error_deg(res.pose, s.pose) < 3.0
        assert translation_error(res.pose, s.pose) < min(0.03 * box.diameter, translation_error(P, s.pose))


def test_pose_convention_survives_refinement(refiner, scenes):
    """Refining the ground truth keeps it: no hidden axis flip or unit change."""
    s = scenes[0]
    res = refiner.refine(s.bgr, s.pose)
    assert rotation_error_deg(res.pose, s.pose) < 1.0
    assert translation_error(res.pose, s.pose) < 2.0  # mm


def test_poorly_textured_object_converges(grey_blob, camera):
    """A uniformly coloured blob over a photo, lit from the side (its shadowed rim is dark on a
    dark background): silhouette and shading carry the signal (the joint fit's region and edge
    cues; the pnp method's shading matcher)."""
    from gotrack_cv.core.metrics import adds

    s = next(make_refinement_samples(grey_blob, camera, n=1, seed=3))
    P = perturb_pose(s.pose, np.random.default_rng(0), 5.0, 3.0)
    pts = grey_blob.sample_points(500)
    for method, max_rot in (("joint", 3.5), ("pnp", 2.0)):
        res = (g.JointRefiner if method == "joint" else g.GoTrackRefiner).create(grey_blob, camera).refine(s.bgr, P)
        assert rotation_error_deg(res.pose, s.pose) < min(max_rot, rotation_error_deg(P, s.pose))
        assert translation_error(res.pose, s.pose) < translation_error(P, s.pose)
        assert adds(res.pose, s.pose, pts) < min(0.02 * grey_blob.diameter, adds(P, s.pose, pts))
        assert res.ok and res.score > res.score_start
    # flow alone (brightness constancy on shading) cannot do it: that is what the shading part adds
    flow_only = g.GoTrackRefiner.create(grey_blob, camera, g.GoTrackRefiner.Params(
        matcher_kwargs=dict(shading=False), hypotheses_deg=0))
    assert not flow_only.refine(s.bgr, P).ok


def test_hypotheses_pick_the_right_one(refiner, scenes, box):
    s = scenes[1]
    rng = np.random.default_rng(5)
    wrong = [perturb_pose(s.pose, rng, 90.0, 0.0), perturb_pose(s.pose, rng, 120.0, 20.0)]
    right = perturb_pose(s.pose, rng, 4.0, 3.0)
    fast = refiner
    best = fast.refine_hypotheses(s.bgr, [wrong[0], right, wrong[1]])
    assert len(best.candidates) == 3
    assert best is best.candidates[1]
    assert best.score > max(best.candidates[0].score, best.candidates[2].score)
    assert rotation_error_deg(best.pose, s.pose) < 2.0


def test_out_of_view_is_a_state_not_an_exception(refiner, scenes):
    s = scenes[0]
    P = s.pose.copy()
    P[0, 3] += 5000.0  # far to the right of the image
    res = refiner.refine(s.bgr, P)
    assert not res.ok and res.score == 0.0 and "out of view" in res.reason


def test_a_pose_in_metres_is_not_ok_and_never_nan(refiner, scenes):
    # the mesh in mm, the pose's translation in metres: the object sits a fraction of a mm from the
    # camera, where no score can be measured; that must not pass as an improvement
    s = scenes[0]
    P = s.pose.copy()
    P[:3, 3] /= 1000.0
    res = refiner.refine(s.bgr, P)
    assert not res.ok and np.isfinite(res.score) and np.array_equal(res.pose, P)


def test_blank_image_is_not_ok(refiner, scenes):
    s = scenes[0]
    res = refiner.refine(np.zeros_like(s.bgr), s.pose)
    assert not res.ok


def test_bad_input_raises(refiner, scenes):
    s = scenes[0]
    bad = s.pose.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidInputError, match="pose0"):
        refiner.refine(s.bgr, bad)
    behind = s.pose.copy()
    behind[2, 3] = -behind[2, 3]
    with pytest.raises(InvalidInputError, match="behind"):
        refiner.refine(s.bgr, behind)
    with pytest.raises(InvalidInputError, match="empty"):
        refiner.refine(np.zeros((0, 0, 3), np.uint8), s.pose)
    with pytest.raises(InvalidInputError, match="does not match"):
        refiner.refine(s.bgr[:100], s.pose)
    with pytest.raises(TypeError, match="model"):
        g.JointRefiner.create("mesh.ply", refiner.camera)


def test_grayscale_and_bgra_input(refiner, scenes):
    import cv2

    s = scenes[2]
    P = perturb_pose(s.pose, np.random.default_rng(2), 4.0, 3.0)
    for img in (cv2.cvtColor(s.bgr, cv2.COLOR_BGR2GRAY), cv2.cvtColor(s.bgr, cv2.COLOR_BGR2BGRA)):
        res = refiner.refine(img, P)
        assert res.ok and rotation_error_deg(res.pose, s.pose) < 2.0


def test_pnp_degenerate_input_reports_failure():
    K = np.array([[500.0, 0, 100], [0, 500, 100], [0, 0, 1]])
    X = np.zeros((20, 3))
    res = g.solve_pnp(X, np.random.rand(20, 2), K)
    assert not res.ok and res.pose is None
    assert not g.solve_pnp(np.random.rand(3, 3), np.random.rand(3, 2), K).ok


@pytest.mark.parametrize("method", ["epnp", "usac_magsac"])
def test_pnp_recovers_known_pose(method, rng):
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    T = g.geometry.pose_from_rvec_tvec([0.1, -0.2, 0.3], [10, -5, 400])
    X = rng.uniform(-50, 50, (500, 3))
    x = (X @ T[:3, :3].T + T[:3, 3]) @ K.T
    x = x[:, :2] / x[:, 2:]
    x[:150] += rng.uniform(-60, 60, (150, 2))  # 30% outliers
    res = g.solve_pnp(X, x, K, g.PnPParams(method=method))
    assert res.ok
    assert rotation_error_deg(res.pose, T) < 0.05 and translation_error(res.pose, T) < 0.1
    assert res.inliers[150:].mean() > 0.99 and res.inliers[:150].mean() < 0.1


def test_score_ranks_poses_by_their_error(box, grey_blob, camera):
    """The joint score (contour orientation agreement) and the refiner's ranking score
    (gotrack_cv.pose.hypotheses.RankScore) on a domain-gap image: the first close to 1 at the true
    pose, both lower the farther the pose is from it; the refinement reports the ranking score's
    features (``res.features``) and the joint score's terms (``res.terms``) at its pose."""
    from gotrack_cv.data.domain_gap import make_gap_samples
    from gotrack_cv.pose.hypotheses import RankScore

    ref = g.JointRefiner.create(box, camera)
    rng = np.random.default_rng(7)
    for s in make_gap_samples(box, camera, n=2, seed=6, others=(grey_blob,)):
        ref.joint.start(s.bgr, s.pose)
        scores = [ref.joint.score(perturb_pose(s.pose, rng, deg, deg * 0.6) if deg else s.pose)
                  for deg in (0.0, 10.0, 25.0)]
        assert scores[0] >= 0.9 and scores[0] > scores[1] > scores[2]
        rank = RankScore(ref.joint, s.pose)
        ranked = [rank(perturb_pose(s.pose, rng, deg, deg * 0.6) if deg else s.pose) for deg in (0.0, 10.0, 25.0)]
        assert ranked[0] > ranked[1] > ranked[2]
        res = ref.refine(s.bgr, perturb_pose(s.pose, rng, 8.0, 5.0))
        assert res.terms is not None and res.terms.contour == res.features["contour"]
        assert res.score == pytest.approx(ref.rank.combine(res.features))


def test_each_refiner_takes_only_its_own_params(box, camera):
    """The two refiners' settings do not mix: the wrong Params is refused by name, and the
    registrations of the joint refiner use its matcher and crop."""
    with pytest.raises(TypeError, match="GoTrackRefiner"):
        g.JointRefiner.create(box, camera, g.GoTrackRefiner.Params())
    with pytest.raises(TypeError, match="JointRefiner"):
        g.GoTrackRefiner.create(box, camera, g.JointRefiner.Params())
    ref = g.JointRefiner.create(box, camera, g.JointRefiner.Params(matcher="shading", crop_size=160))
    assert ref.registrar.params.matcher == "shading" and ref.registrar.params.crop_size == 160


def test_registration_refiner_runs_one_registration_per_iteration(pnp_refiner, scenes, monkeypatch):
    """``iterations`` registrations at most, the first at the start pose (its q there is
    ``score_start``), no extra registration to score the start."""
    s = scenes[0]
    calls = []
    real = pnp_refiner.register
    monkeypatch.setattr(pnp_refiner, "register", lambda img, pose, *a, **k: calls.append(pose) or real(img, pose, *a, **k))
    P = perturb_pose(s.pose, np.random.default_rng(4), 6.0, 4.0)
    res = pnp_refiner.refine(s.bgr, P, iterations=3)
    assert len(calls) == res.iterations <= 3
    np.testing.assert_array_equal(calls[0], P)
    assert res.ok and 0.0 <= res.score_start < res.score


def test_tracker_registers_whatever_refiner_params_it_is_given(box, camera):
    """``TrackerGoTrack.Params(refiner=JointRefiner.Params(matcher=...))`` (the README's form) keeps the
    tracker on GoTrack's registrations with that matcher; it no longer switches its method."""
    for rp in (g.JointRefiner.Params(matcher="shading"), g.GoTrackRefiner.Params(matcher="shading")):
        t = g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(refiner=rp))
        assert type(t.refiner) is g.GoTrackRefiner and t.refiner.params.matcher == "shading"
    assert g.TrackerGoTrack.create(box, camera, g.TrackerGoTrack.Params(
        refiner=g.JointRefiner.Params())).refiner.params.hypotheses_deg == 0


def test_demo_frame_ends_within_a_degree(box):
    """The demo's frame 0 from its ``init_pose.json`` (textured box over a photo, 5 deg / 5 mm off;
    built as ``gotrack_cv.app.demo.run_demo`` builds it): the default refiner ends within 1 deg and
    2 mm of the true pose, as the registration refiner does.  The joint fit alone stops about 4-6 deg
    off on this frame (the score saturates there); the refit from the registration's pose, with its
    PnP inliers weighted enough, is what finishes it."""
    from gotrack_cv.app.demo import DemoParams, _photo
    from gotrack_cv.data import synthetic
    p = DemoParams()
    camera = synthetic.rbot_camera()
    frame = next(iter(synthetic.make_sequence(box, camera, 1, p.seed, background_name=_photo(p))))
    pose0 = perturb_pose(frame.pose, np.random.default_rng(p.seed), p.init_rot_deg, p.init_trans)
    res = g.JointRefiner.create(box, camera).refine(frame.bgr, pose0)
    assert res.ok
    assert rotation_error_deg(res.pose, frame.pose) < 1.0
    assert translation_error(res.pose, frame.pose) < 2.0


def test_hypotheses_turn_about_the_centre(box):
    """The candidates of the refiner and the tracker's recovery search
    (gotrack_cv.pose.hypotheses.around): the pose (after the kept-up turn when given), then +-deg
    about each camera axis; every one keeps the object's centre where it was and lies exactly
    deg from the first."""
    import cv2
    from gotrack_cv.pose.hypotheses import around
    T = perturb_pose(np.eye(4), np.random.default_rng(1), 40.0, 5.0)
    T[2, 3] += 600.0
    turn = cv2.Rodrigues(np.array([0.0, 0.1, 0.0]))[0]
    centre = lambda P: P[:3, :3] @ box.center + P[:3, 3]  # noqa: E731
    for hyps, first in ((around(T, box.center, 20.0), T), (around(T, box.center, 20.0, turn), None)):
        first = hyps[0] if first is None else first
        assert len(hyps) == (7 if first is T else 8)
        np.testing.assert_allclose(hyps[0], first)
        for P in hyps[-6:]:
            np.testing.assert_allclose(centre(P), centre(T), atol=1e-9)
            assert rotation_error_deg(P, hyps[0]) == pytest.approx(20.0)
    assert rotation_error_deg(around(T, box.center, 20.0, turn)[0], T) == pytest.approx(np.degrees(0.1))
    assert len(around(T, box.center, 0.0)) == 1
