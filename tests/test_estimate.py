"""PoseEstimator (pose from a 2D box) and its template cache, on rendered scenes with known poses."""
import time
import warnings

import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.images import background
from gotrack_cv.data.synthetic import random_pose
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.pose.estimate import PoseEstimator, RefinementParams
from gotrack_cv.core.geometry import rotation_error_deg, translation_error
from gotrack_cv.pose.onboarding import OnboardingParams, cache_path


def scene(model, camera, pose, seed=0):
    """The model rendered at ``pose`` over a real photo, and its box (x, y, w, h)."""
    r = g.RaycastRenderer(model).render(pose, camera)
    img = np.where(r.mask[..., None], r.bgr, background(camera.width, camera.height, seed=seed))
    return np.ascontiguousarray(img), cv2.boundingRect(r.mask.astype(np.uint8))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """The template folder (``$GOTRACK_CV_CACHE/templates`` for the CLI test)."""
    return tmp_path_factory.mktemp("cache") / "templates"


@pytest.fixture(scope="module")
def estimator(box, camera, cache):
    return PoseEstimator.create(box, camera, PoseEstimator.Params(cache_dir=str(cache), progress=False))


def test_right_template_is_retrieved_for_a_template_pose(estimator, box, camera):
    t = estimator.templates
    rng = np.random.default_rng(5)
    hits = 0
    for view, inplane in [(3, 2), (20, 7), (41, 11), (60, 0)]:
        # the template's own rotation, moved off the image centre (the crop's ray correction applies)
        c = t.pose(view, inplane)
        c[:3, 3] = [rng.uniform(-40, 40), rng.uniform(-30, 30), 450.0] - c[:3, :3] @ box.center
        img, bx = scene(box, camera, c, seed=view)
        cand = estimator.retrieve(img, bx, 3)
        errs = [rotation_error_deg(k.pose, c) for k in cand]
        hits += errs[0] < 12.0
        assert min(errs) < 12.0, errs
        # translation from the box: centre ray and distance from the template's scale
        assert translation_error(cand[int(np.argmin(errs))].pose, c) < 0.08 * np.linalg.norm(c[:3, 3])
    assert hits >= 3


def test_retrieval_survives_a_jittered_box(estimator, box, camera):
    """A detector's box: moved by up to 10 % of its size and scaled by 0.85-1.15.  Templates are also
    placed at boxes around the given one (retrieval.box_scales, box_shift): of 24 random scenes, a
    template within 15 deg of the truth is among the top 10 in at least 20 (21 measured; 18 with
    the given box alone)."""
    rng, jit = np.random.default_rng(0), np.random.default_rng(1)
    found = 0
    for k in range(24):
        T = random_pose(box, camera, rng)
        img, (x, y, w, h) = scene(box, camera, T, seed=k)
        s = jit.uniform(0.85, 1.15)
        cx, cy = x + w / 2 + jit.uniform(-0.1, 0.1) * w, y + h / 2 + jit.uniform(-0.1, 0.1) * h
        cands = estimator.retrieve(img, (cx - s * w / 2, cy - s * h / 2, s * w, s * h), 10)
        found += min(rotation_error_deg(c.pose, T) for c in cands) < 15.0
    assert found >= 20, found


def test_estimate_and_refine_recover_a_known_pose(estimator, box, camera):
    rng = np.random.default_rng(11)
    ok = 0
    for k in range(3):
        T = random_pose(box, camera, rng)
        img, bx = scene(box, camera, T, seed=k)
        res = estimator.estimate(img, bx)
        assert res.pose.shape == (4, 4) and np.isfinite(res.pose).all()
        assert len(res.hypotheses) >= 1 and res.hypotheses[0][1] == pytest.approx(res.score)
        assert set(res.timings) >= {"retrieval_ms", "refine_ms", "total_ms"}
        good = rotation_error_deg(res.pose, T) < 3.0 and translation_error(res.pose, T) < 5.0
        ok += good
        if good:
            assert res.ok
    assert ok >= 2


def test_ranking_tells_a_textured_box_from_its_half_turn(estimator, box, camera):
    # a box turned by 180 deg about its own axis has the same silhouette (the same contour q):
    # the colour agreement of the render with the photo puts the right pose first
    from gotrack_cv.pose.refine import RefineResult
    T = random_pose(box, camera, np.random.default_rng(7))
    img, bx = scene(box, camera, T, seed=7)
    flip = T.copy()
    flip[:3, :3] = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    flip[:3, 3] = T[:3, 3] + (T[:3, :3] - flip[:3, :3]) @ box.center
    crop = estimator.box_crop(bx)
    results = [RefineResult(flip, score=0.9), RefineResult(T, score=0.88), RefineResult(flip, score=0.5)]
    assert estimator.order(crop, crop.warp(img), results)[0] == 1
    # without the colour term, q alone ranks
    q_only = PoseEstimator(box, camera, PoseEstimator.Params(cache_dir=estimator.params.cache_dir, progress=False,
                                                             refinement=RefinementParams(colour_weight=0.0), top_k=0))
    assert q_only.order(crop, crop.warp(img), results) == [0, 1, 2]


def test_box_agreement_tells_the_box_s_object_from_a_far_pose():
    """ok's box check (refinement.ok_box): a pose whose object box is 3 x too large or half a box
    off does not stand for the given box (LM-O dev: a glue pose 12 diameters off with q 0.91 was ok)."""
    from gotrack_cv.core.boxes import box_agreement
    b = (100, 100, 40, 20)
    assert box_agreement(b, b) == pytest.approx(1.0)
    assert box_agreement((95, 98, 44, 22), b) > 0.7                       # a detector's box
    assert box_agreement((80, 90, 80, 40), b) == pytest.approx(0.25)       # twice the size, same centre
    assert box_agreement((120, 100, 40, 20), b) == pytest.approx(0.5)      # half a box off
    assert box_agreement(None, b) == 0.0


def test_template_cache_is_reused(estimator, box, camera, cache):
    path = cache_path(box, estimator.params.onboarding, estimator.params.light, str(cache))
    assert path.exists() and not estimator.templates.from_cache
    t0 = time.perf_counter()
    again = PoseEstimator.create(box, camera, PoseEstimator.Params(cache_dir=str(cache), progress=False, top_k=0))
    # (a ratio, not seconds: the machine may be shared; alone, a cached create takes ~0.5 s)
    assert again.templates.from_cache and time.perf_counter() - t0 < 0.5 * estimator.onboarding_s
    np.testing.assert_array_equal(again.templates.points, estimator.templates.points)
    img, bx = scene(box, camera, random_pose(box, camera, np.random.default_rng(2)))
    np.testing.assert_allclose(again.retrieve(img, bx, 1)[0].pose, estimator.retrieve(img, bx, 1)[0].pose)


def test_corrupt_or_stale_cache_is_rebuilt_with_a_warning(box, camera, tmp_path):
    params = PoseEstimator.Params(onboarding=OnboardingParams(n_views=12, n_inplane=4), cache_dir=str(tmp_path),
                                  progress=False, top_k=0)
    first = PoseEstimator.create(box, camera, params)
    path = cache_path(box, params.onboarding, params.light, str(tmp_path))
    for damage in (b"not a zip file", None):
        if damage is None:  # stale: written by another format version
            np.savez(path, version=-1)
        else:
            path.write_bytes(damage)
        with pytest.warns(UserWarning, match="rebuilding"):
            rebuilt = PoseEstimator.create(box, camera, params)
        assert not rebuilt.templates.from_cache
        np.testing.assert_allclose(rebuilt.templates.points, first.templates.points)
    assert PoseEstimator.create(box, camera, params).templates.from_cache


@pytest.mark.parametrize("bad", [(10, 10, 0, 20), (10, 10, 20, -5), (float("nan"), 1, 2, 3), (1, 2, 3),
                                 (5000, 10, 20, 20), (-100, -100, 50, 50), (10, 10, 1e9, 1e9), "abc", None])
def test_bad_boxes_raise_naming_box(estimator, camera, bad):
    img = np.zeros((camera.height, camera.width, 3), np.uint8)
    with pytest.raises((InvalidInputError, TypeError), match="box"):
        estimator.estimate(img, bad)


def test_box_on_empty_background_is_not_ok(estimator, camera):
    img = np.full((camera.height, camera.width, 3), 90, np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = estimator.estimate(img, (200, 150, 120, 100))
    assert not res.ok and np.isfinite(res.pose).all()


def test_tracker_init_from_a_box_tracks(box, camera, cache):
    from gotrack_cv.data.synthetic import make_sequence
    frames = list(make_sequence(box, camera, n_frames=12, seed=3))
    tr = g.TrackerGoTrack.create(box, camera)
    tr.estimator = PoseEstimator.create(box, camera, PoseEstimator.Params(cache_dir=str(cache), progress=False))
    bx = cv2.boundingRect(frames[0].mask.astype(np.uint8))
    with pytest.raises(InvalidInputError, match="box"):
        tr.init(frames[0].bgr, (10, 10, -5, 20))
    tr.init(frames[0].bgr, bx)
    assert rotation_error_deg(tr.pose, frames[0].pose) < 5.0
    out = [tr.update(f.bgr) for f in frames[1:]]
    assert sum(ok for ok, _ in out) >= len(out) - 1
    assert rotation_error_deg(out[-1][1], frames[-1].pose) < 5.0


@pytest.mark.slow
def test_cli_estimate_writes_pose_and_overlay(box, camera, tmp_path, monkeypatch):
    import json

    from gotrack_cv.app.cli import main
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path / "cache"))
    T = random_pose(box, camera, np.random.default_rng(4))
    img, (x, y, w, h) = scene(box, camera, T, seed=4)
    cv2.imwrite(str(tmp_path / "img.png"), img)
    box.save(tmp_path / "box.obj")
    (tmp_path / "cam.json").write_text(json.dumps(camera.to_dict()))
    args = ["estimate", "--mesh", str(tmp_path / "box.obj"), "--camera", str(tmp_path / "cam.json"),
            "--image", str(tmp_path / "img.png"), "--out", str(tmp_path / "pose.json"),
            "--overlay", str(tmp_path / "o.png")]
    assert main(args + ["--box", f"{x},{y},{w},{h}"]) == 0
    out = json.loads((tmp_path / "pose.json").read_text())
    assert np.asarray(out["pose"]).shape == (4, 4) and len(out["hypotheses"]) >= 1
    assert (tmp_path / "o.png").exists() and (tmp_path / "cache" / "templates").is_dir()


def test_cli_estimate_rejects_a_bad_box(tmp_path, capsys):
    from gotrack_cv.app.cli import main
    assert main(["estimate", "--mesh", "m.ply", "--camera", "c.json", "--image", __file__, "--box", "1,2,3"]) == 2
    assert "--box" in capsys.readouterr().err


def test_cli_estimate_dinov2_without_the_model_names_the_fetch_command(box, camera, tmp_path, monkeypatch, capsys):
    """`estimate --method dinov2` before the set-up command: one line naming the missing file and the
    command that fetches it, no traceback, no onboarding."""
    import json

    from gotrack_cv.app.cli import main
    from gotrack_cv.learned.dinov2 import FETCH_COMMAND
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path / "empty_cache"))
    img = np.zeros((camera.height, camera.width, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "img.png"), img)
    box.save(tmp_path / "box.obj")
    (tmp_path / "cam.json").write_text(json.dumps(camera.to_dict()))
    rc = main(["estimate", "--mesh", str(tmp_path / "box.obj"), "--camera", str(tmp_path / "cam.json"),
               "--image", str(tmp_path / "img.png"), "--box", "100,100,80,60", "--method", "dinov2"])
    err = capsys.readouterr().err
    assert rc == 2 and FETCH_COMMAND in err and "dinov2_vits14.onnx" in err and "Traceback" not in err
    assert not (tmp_path / "empty_cache" / "dinov2_templates").exists()


@pytest.fixture(scope="module")
def demo_frames(box):
    """The demo's clip (examples/_demo_inputs.py: the textured box over a photo, RBOT camera at half
    size): frames 10 and 20 with their true poses."""
    from itertools import islice

    from gotrack_cv.data.synthetic import make_sequence, rbot_camera
    cam = rbot_camera().scaled(0.5)
    frames = list(islice(make_sequence(box, cam, 30, seed=0), 21))
    return cam, [frames[10], frames[20]]


def test_grey_frames_are_never_ok_far_off(box, demo_frames, cache):
    """Grey frames (single-channel, or grey converted to BGR) of the demo's clip: in grey the box's
    colours cannot break its near-symmetries, and the contour score ranks wrong poses first; before
    issue 28 estimate returned poses 81 and 156 deg off with ok=True on frames 10 and 20.  Now: an
    ambiguous pose is not ok (ok=True only within 30 deg of the truth); the colour frame stays right and ok."""
    cam, frames = demo_frames
    est = PoseEstimator.create(box, cam, PoseEstimator.Params(cache_dir=str(cache), progress=False))
    for f in frames:
        box_px = cv2.boundingRect(f.mask.astype(np.uint8))
        grey = cv2.cvtColor(f.bgr, cv2.COLOR_BGR2GRAY)
        for img in (grey, cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)) if f is frames[1] else (grey,):
            res = est.estimate(img, box_px)
            err = rotation_error_deg(res.pose, f.pose)
            assert np.isfinite(res.pose).all() and (not res.ok or err < 30.0), (err, res.score, res.margin)
    res = est.estimate(f.bgr, box_px)
    assert res.ok and rotation_error_deg(res.pose, f.pose) < 5.0
