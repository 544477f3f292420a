"""The GoTrack network (issue 20): training pairs with exact flow, the decoder's contract, the matcher
and its use as the refiner's registration."""
import cv2
import numpy as np
import pytest

from gotrack_cv.core.camera import Camera
from gotrack_cv.core.errors import ModelFileError
from gotrack_cv.core.render import RaycastRenderer
from gotrack_cv.data.domain_gap import Gap
from gotrack_cv.data.meshes import textured_box
from gotrack_cv.data.pairs import PairGenerator, PairParams
from gotrack_cv.learned import dinov2
from gotrack_cv.learned.gotrack import DECODER_CONTRACT, DECODER_FILE, GoTrackNet
from gotrack_cv.learned.onnx import shipped_model
from test_learned import node, save_model

DINO = dinov2.model_path()  # resolved before conftest redirects the cache (see test_dinov2.py)
DECODER = shipped_model(DECODER_FILE)
MAX_MEDIAN_EPE = 2.0  # px on a 224 px crop: the DIS-refined matches (the decoder alone: 4-9 px on such pairs)
needs_net = pytest.mark.skipif(not DINO.is_file(), reason=f"DINOv2 not fetched: run `{dinov2.FETCH_COMMAND}`")


@pytest.fixture(scope="module")
def box():
    return textured_box(seed=3)


def easy_params(**kw):
    """Pairs without occluders, clutter or camera effects beyond the albedo / light gap."""
    p = dict(occlusion=0.0, clutter=0, grey_camera=0.0, jpeg=(95, 95), max_rot_deg=12.0, diameter_px=(150.0, 160.0),
             gap=Gap(clutter=0, blur=0, noise=0, hue_deg=0, saturation=0, albedo_gain=0, specular=0, light_color=0,
                     white_balance=0))
    return PairParams(**{**p, **kw})


def test_pairs_are_deterministic_and_their_flow_is_exact(box):
    """A pair is a function of (seed, index); following the flow from a visible template pixel
    lands on the same surface point: the model rendered (like the template) at the true pose
    shows the template's colour there, which it does not without the flow."""
    gen = PairGenerator([box], easy_params(), seed=5)
    k = next(i for i in range(20) if gen.pair(i).rot_deg > 9)
    a, b = gen.pair(k), gen.pair(k)
    assert np.array_equal(a.crop, b.crop) and np.array_equal(a.flow, b.flow)
    assert not np.array_equal(gen.pair(k + 1).crop, a.crop)
    cam = Camera(a.K, a.crop.shape[1], a.crop.shape[0])
    gt = RaycastRenderer(box).render(a.pose_gt, cam)
    ys, xs = np.nonzero(a.visible)
    assert len(ys) > 0.5 * a.template_mask.sum()
    uc = np.stack([xs, ys], 1) + a.flow[ys, xs]
    xi, yi = np.round(uc).astype(int).T
    diff_flow = np.abs(a.template[ys, xs].astype(int) - gt.bgr[yi, xi].astype(int)).mean(1)
    diff_none = np.abs(a.template[ys, xs].astype(int) - gt.bgr[ys, xs].astype(int)).mean(1)
    assert diff_flow.mean() < 4 and diff_none.mean() > 2.5 * diff_flow.mean()
    assert np.abs(a.flow).max() > 3  # the start pose is off


def _decoder(path, inputs, outputs):
    """A graph with these (name, shape) float32 inputs and outputs (outputs copy the last input)."""
    save_model(path, [node("Identity", [inputs[-1][0]], n) for n, _ in outputs], inputs, outputs)


def test_decoder_contract_errors_name_the_file_and_the_contract(tmp_path):
    with pytest.raises(ModelFileError) as e:
        GoTrackNet(tmp_path / "missing.onnx", encoder=object())
    assert "missing.onnx" in str(e.value) and DECODER_CONTRACT in str(e.value)
    bad = tmp_path / "bad.onnx"
    _decoder(bad, [("template", ["N", 384, 12, 12]), ("crop_tokens", ["N", 384, 12, 12]),
                   ("template_mask", ["N", 1, 168, 168])],
             [("flow", ["N", 1, 168, 168]), ("visibility_logits", ["N", 1, 168, 168]),
              ("certainty_logits", ["N", 1, 168, 168])])
    with pytest.raises(ModelFileError) as e:
        GoTrackNet(bad, encoder=object())
    assert "bad.onnx" in str(e.value) and "template_tokens" in str(e.value)
    wrong_channels = tmp_path / "channels.onnx"
    _decoder(wrong_channels, [("template_tokens", ["N", 768, 12, 12]), ("crop_tokens", ["N", 384, 12, 12]),
                              ("template_mask", ["N", 1, 168, 168])],
             [("flow", ["N", 2, 168, 168]), ("visibility_logits", ["N", 1, 168, 168]),
              ("certainty_logits", ["N", 1, 168, 168])])
    with pytest.raises(ModelFileError) as e:
        GoTrackNet(wrong_channels, encoder=object())
    assert "'template_tokens' has shape" in str(e.value)


@needs_net
def test_a_decoder_with_image_inputs_gets_both_images_imagenet_normalised(tmp_path):
    """The fine head of recipe 'photo' reads the template and crop images: a decoder whose flow is
    the crop image's first two channels must return them (normalised, at the input's size)."""
    path = tmp_path / "images.onnx"
    tok, img, px = ["N", 384, 12, 12], ["N", 3, 168, 168], ["N", 1, 168, 168]
    inits = [("c0", np.int64([0])), ("c2", np.int64([2])), ("ax1", np.int64([1]))]
    nodes = [node("Slice", ["crop_image", "c0", "c2", "ax1"], "flow"),
             node("Identity", ["template_mask"], "visibility_logits"),
             node("Identity", ["template_mask"], "certainty_logits")]
    save_model(path, nodes, [("template_tokens", tok), ("crop_tokens", tok), ("template_mask", px),
                             ("template_image", img), ("crop_image", img)],
               [("flow", ["N", 2, 168, 168]), ("visibility_logits", px), ("certainty_logits", px)], inits)
    net = GoTrackNet(path, encoder=str(DINO))
    assert net.reads_images
    crop = np.zeros((168, 168, 3), np.uint8)
    crop[..., 2], crop[..., 1] = 255, 0  # BGR: red 1, green 0
    got = net.predict(np.zeros_like(crop), np.ones((168, 168), bool), crop)
    want = ((1.0 - 0.485) / 0.229, (0.0 - 0.456) / 0.224)  # ImageNet-normalised R, G
    np.testing.assert_allclose(got.flow[84, 84], want, atol=1e-4)


@pytest.fixture(scope="module")
def matcher():
    from gotrack_cv.matchers import create_matcher

    return create_matcher("gotrack", encoder=str(DINO))


def _template(pair):
    from gotrack_cv.matchers import Template

    cam = Camera(pair.K, pair.crop.shape[1], pair.crop.shape[0])
    return Template(pair.template, pair.template_depth, pair.template_mask, cam, pair.pose0)


@needs_net
def test_matcher_on_a_rendered_pair_with_known_flow(box, matcher):
    """On a held-out pair (a mesh and seed the decoder never saw, a hand over part of it) the
    matches follow the known flow to within MAX_MEDIAN_EPE px, carry the dense maps, and lie on
    the template pixels that are visible, not on those the hand hides."""
    gen = PairGenerator([box], easy_params(occlusion=1.0, hand=1.0), seed=11)
    pair = next(p for p in map(gen.pair, range(20)) if 0.25 < 1 - p.visible.sum() / p.template_mask.sum() < 0.7)
    got = matcher.match(_template(pair), pair.crop)
    xi, yi = got.template_xy.astype(int).T
    vis = pair.visible[yi, xi]
    err = np.linalg.norm(got.crop_xy - (got.template_xy + pair.flow[yi, xi]), axis=1)[vis]
    m = pair.template_mask
    assert vis.sum() > 100 and np.median(err) < MAX_MEDIAN_EPE
    assert vis.mean() > pair.visible[m].mean() + 0.2
    v = got.visibility
    assert got.flow.shape == (*m.shape, 2) and np.all(got.weights > 0) and not v[~m].any()


def test_fill_and_invert_flow():
    """fill_flow keeps the flow on the mask and extends it smoothly off it; invert_flow of a
    uniform shift is the opposite shift where the shifted mask lands (and near it)."""
    from gotrack_cv.matchers.gotrack import fill_flow, invert_flow

    mask = np.zeros((60, 80), bool)
    mask[20:40, 20:40] = True
    flow = np.zeros((60, 80, 2), np.float32)
    flow[mask] = (12.0, -5.0)
    flow[~mask] = np.nan
    filled = fill_flow(flow, mask)
    assert np.isfinite(filled).all() and np.allclose(filled[mask], (12.0, -5.0))
    assert np.allclose(filled[5, 5], (12.0, -5.0), atol=1e-3)  # far off: the mask's flow, not 0
    inv = invert_flow(np.nan_to_num(flow), mask)
    assert np.allclose(inv[15:35, 32:52], (-12.0, 5.0), atol=1e-3)
    assert not fill_flow(flow, np.zeros_like(mask)).any()


@needs_net
def test_gotrack_matcher_makes_a_coarse_proposal_precise(box, matcher, monkeypatch):
    """A 52 px motion of a textured view, beyond DIS from zero: given the true flow off by 9 px (a
    network's coarse proposal), the matcher's DIS stage lands on the true motion (median < 1 px),
    and the classical matcher, started from zero, does not; a proposal that is off by far more
    than ``max_correction`` yields no network-started matches, so only the classical ones remain."""
    import gotrack_cv as gt
    from gotrack_cv.learned.gotrack import Prediction
    from gotrack_cv.matchers import Template, create_matcher
    from gotrack_cv.data.synthetic import rbot_camera

    cam = rbot_camera()
    crop = gt.make_crop(box, np.eye(4) @ _front_pose(box), cam, 224)
    r = gt.RaycastRenderer(box).render(crop.pose_to_crop(_front_pose(box)), crop.camera)
    tmpl = Template(r.bgr, r.depth, r.mask, crop.camera, crop.pose_to_crop(_front_pose(box)))
    shift = np.float32([50.0, 16.0])
    moved = cv2.warpAffine(r.bgr, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (224, 224),
                           borderMode=cv2.BORDER_REPLICATE)
    H, W = r.mask.shape

    def proposal(offset):
        flow = np.broadcast_to(shift + np.float32(offset), (H, W, 2)).copy()
        ones = np.ones((H, W), np.float32)
        return lambda template, crop_bgr: (Prediction(flow, ones, ones, {}), template.mask)

    def median_error(m):
        return float(np.median(np.linalg.norm(m.crop_xy - m.template_xy - shift, axis=1)))

    monkeypatch.setattr(matcher, "predict", proposal((9.0, -4.0)))
    near = matcher.match(tmpl, moved)
    classical = create_matcher("flow", shading=False).match(tmpl, moved)
    assert len(near) > 200 and median_error(near) < 1.0
    assert len(classical) < 0.5 * len(near) or median_error(classical) > 3.0
    monkeypatch.setattr(matcher, "predict", proposal((60.0, 0.0)))
    far = matcher.match(tmpl, moved)
    assert len(far) < 0.5 * len(near)


def _front_pose(box):
    from gotrack_cv.core.geometry import pose_from_rt

    return pose_from_rt(np.eye(3), np.array([0.0, 0.0, 4.0 * box.diameter]) - box.center)


@needs_net
def test_gotrack_as_the_refiners_registration_does_no_harm(box):
    """gt.GoTrackRefiner(matcher="gotrack") on a domain-gap frame returns a finite pose that is
    either vouched for by q (ok) or exactly the start pose; a blank image gives ok=False and the
    start pose back, never an exception."""
    import gotrack_cv as gt
    from gotrack_cv.core.geometry import perturb_pose
    from gotrack_cv.data.domain_gap import make_gap_samples
    from gotrack_cv.data.synthetic import rbot_camera

    cam = rbot_camera()
    frame = next(make_gap_samples(box, cam, n=1, seed=2, gap=Gap(clutter=2)))
    p0 = perturb_pose(frame.pose, np.random.default_rng(0), 10.0, 10.0)
    params = gt.GoTrackRefiner.Params(matcher="gotrack", matcher_kwargs=dict(encoder=str(DINO)), iterations=2,
                                           hypotheses_deg=0.0)
    ref = gt.GoTrackRefiner.create(box, cam, params)
    res = ref.refine(frame.bgr, p0)
    assert np.isfinite(res.pose).all() and (res.ok and res.score >= params.min_q or np.array_equal(res.pose, p0))
    blank = ref.refine(np.zeros_like(frame.bgr), p0)
    assert not blank.ok and np.array_equal(blank.pose, p0)


@needs_net
def test_tracker_registrations_and_reacquisition_through_gotrack(box):
    """TrackerGoTrack with the network as its registration matcher (init, periodic registrations and
    re-acquisition after the camera is covered): ok=False while covered, tracking again after, never
    an exception."""
    import gotrack_cv as gt
    from gotrack_cv.core.geometry import rotation_error_deg
    from gotrack_cv.data.synthetic import make_sequence, rbot_camera
    from gotrack_cv.matchers.gotrack import GoTrackMatcher

    cam = rbot_camera()
    frames = list(make_sequence(box, cam, n_frames=14, seed=4, rot_speed_deg=1.0))
    reg = gt.GoTrackRefiner.Params(matcher="gotrack", matcher_kwargs=dict(encoder=str(DINO)), hypotheses_deg=0.0)
    tr = gt.TrackerGoTrack.create(box, cam, gt.TrackerGoTrack.Params(refiner=reg, recovery=gt.TrackerGoTrack.RecoveryParams(init_iterations=2)))
    assert isinstance(tr.refiner.matcher, GoTrackMatcher)
    assert tr.init(frames[0].bgr, frames[0].pose)
    out = [tr.update(np.zeros_like(f.bgr) if 5 <= i < 8 else f.bgr) for i, f in enumerate(frames[1:], 1)]
    assert not any(ok for ok, _ in out[4:7])  # covered
    ok, pose = out[-1]
    assert ok and rotation_error_deg(pose, frames[-1].pose) < 5.0
    assert tr.stats.registrations >= 1 and tr.stats.reacquisitions >= 1
