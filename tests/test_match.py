"""Matchers on rendered scenes with known motion: contour, flow, silhouette + shading, combined."""
import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.crop import make_crop
from gotrack_cv.data.images import background
from gotrack_cv.core.geometry import invert, perturb_pose, pose_from_rt, transform_points
from gotrack_cv.matchers import (CombinedMatcher, ContourMatcher, FlowMatcher, Matcher, Matches, ShadingMatcher,
                                 Template, available_matchers, create_matcher, quality)


def view(model, camera, seed=0):
    """A crop camera looking at ``model`` and the pose in it (object spans ~85% of 224 px)."""
    pose = g.data.synthetic.random_pose(model, camera, np.random.default_rng(seed))
    crop = make_crop(model, pose, camera, 224, 1.15)
    return crop.camera, crop.pose_to_crop(pose)


def render(renderer, pose, cam, light=None, bg=None):
    """Template at ``pose``; with ``bg`` the rendering composited over it (a "crop")."""
    r = renderer.render(pose, cam, light=light)
    t = Template(r.bgr, r.depth, r.mask, cam, pose)
    if bg is None:
        return t
    return t, np.where(r.mask[..., None], r.bgr, bg).astype(np.uint8)


@pytest.fixture(scope="module")
def grey_scene(grey_blob, camera):
    cam, pose = view(grey_blob, camera, seed=3)
    return grey_blob, g.RaycastRenderer(grey_blob), cam, pose


@pytest.fixture(scope="module")
def photo():
    return background(224, 224, seed=4)


def normal_offsets(cr):
    """Signed match displacement along each kept contour point's outward normal."""
    res, n = cr.matches, cr.normals[cr.kept]
    return ((res.crop_xy - res.template_xy) * n).sum(1), n


# -- ContourMatcher -----------------------------------------------------------------------------
def test_contour_follows_known_image_motion(grey_scene):
    """Template at pose A, crop = the object at pose B = A turned about the camera centre (pan 0.6
    deg, roll 3 deg) over a plain background: the image moves by the known homography K R K^-1, so
    each silhouette point's displacement along its normal is known."""
    _, ren, cam, A = grey_scene
    R = cv2.Rodrigues(np.array([0.0, np.radians(0.6), np.radians(3.0)]))[0]
    Hm = cam.K @ R @ np.linalg.inv(cam.K)
    t = render(ren, A, cam)
    _, crop = render(ren, pose_from_rt(R, [0, 0, 0]) @ A, cam, bg=np.uint8([70, 40, 30]))
    cr = ContourMatcher().match_detailed(t, crop)
    res = cr.matches
    assert len(res) > 0.8 * res.n_candidates and res.n_candidates >= 50
    assert ((res.weights > 0) & (res.weights <= 1)).all()
    x, y = np.round(res.template_xy).astype(int).T
    assert t.mask[y, x].all()  # contour points lie inside the mask: valid template depth
    d, n = normal_offsets(cr)
    moved = cv2.perspectiveTransform(res.template_xy[None].astype(np.float64), Hm)[0]
    gt = ((moved - res.template_xy) * n).sum(1)
    assert np.median(np.abs(gt)) > 3.0  # the motion is not trivially small
    err = np.abs(d - gt)
    assert np.median(err) < 0.35 and np.percentile(err, 90) < 1.0, (np.median(err), np.percentile(err, 90))


def test_contour_follows_3d_motion(grey_scene, photo):
    """Pose B = A perturbed by 4 deg / 2 mm (scene lit from the side): the matched crop points lie
    on B's true silhouette."""
    _, ren, cam, A = grey_scene
    B = perturb_pose(A, np.random.default_rng(7), 4.0, 2.0)
    t = render(ren, A, cam)
    _, crop = render(ren, B, cam, light=g.Light((0.4, -0.3, -1.0), 0.35, 0.7), bg=photo)
    res = ContourMatcher().match(t, crop)
    mb = ren.render(B, cam).mask.astype(np.uint8)
    edge = mb - cv2.erode(mb, np.ones((3, 3), np.uint8))
    dist = cv2.distanceTransform(1 - edge, cv2.DIST_L2, 5)
    at = lambda xy: dist[np.clip(np.round(xy[:, 1]).astype(int), 0, 223), np.clip(np.round(xy[:, 0]).astype(int), 0, 223)]  # noqa: E731
    assert np.median(at(res.template_xy)) > 2.0
    on = at(res.crop_xy) <= 1.0
    assert np.median(at(res.crop_xy)) < 0.5 and np.average(on, weights=res.weights) > 0.75


def test_contour_on_blank_or_featureless_input(grey_scene):
    _, ren, cam, A = grey_scene
    t = render(ren, A, cam)
    res = ContourMatcher().match(t, np.full((224, 224, 3), 90, np.uint8))
    assert len(res) == 0 and res.n_candidates > 50
    empty = Template(t.bgr, t.depth, np.zeros_like(t.mask), cam, A)
    assert len(ContourMatcher().match(empty, t.bgr)) == 0
    with pytest.raises(g.InvalidInputError):
        ContourMatcher(step=0)


# -- FlowMatcher ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def textured_view(box, camera):
    cam, pose = view(box, camera, seed=1)
    return render(g.RaycastRenderer(box), pose, cam)


@pytest.mark.parametrize("shading", [False, True])
def test_flow_recovers_known_shift(textured_view, shading):
    t = textured_view
    shift = np.array([3.0, -2.0])
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    crop = cv2.warpAffine(t.bgr, M, (224, 224), borderMode=cv2.BORDER_REPLICATE)
    res = FlowMatcher(shading=shading).match(t, crop)
    assert len(res) > 1000 and res.n_candidates >= len(res)
    err = np.linalg.norm(res.crop_xy - res.template_xy - shift, axis=1)
    assert np.median(err) < 0.5, np.median(err)
    assert quality(res.weights, err < 2.0, res.n_candidates) > 0.6


@pytest.mark.parametrize("matcher", ["flow", "contour", "shading", "flow+contour"])
def test_blank_crop_gives_no_quality(textured_view, grey_scene, matcher):
    for t in (textured_view, render(grey_scene[1], grey_scene[3], grey_scene[2])):
        res = create_matcher(matcher).match(t, np.full((224, 224, 3), 90, np.uint8))
        # even if every match were an inlier, q stays near 0: rejected candidates count
        assert quality(res.weights, np.ones(len(res), bool), res.n_candidates) < 0.1


def test_flow_ignores_untextured_pixels(grey_scene, textured_view):
    """Smooth shading and the rim are not texture: the flow part makes (almost) no candidates on a
    uniformly coloured object, the shading part covers it instead; on the textured box it is the
    other way round."""
    _, ren, cam, A = grey_scene
    t = render(ren, A, cam)
    flow_only = FlowMatcher(shading=False).match(t, t.bgr)
    assert flow_only.n_candidates < 0.15 * (t.mask[::2, ::2].sum())
    fm = FlowMatcher()
    fr = fm.match_detailed(t, t.bgr)
    both = fr.matches
    assert fr.shading.motion is not None and len(both) > 3 * len(flow_only)
    box_all = fm.match(textured_view, textured_view.bgr)
    box_flow = FlowMatcher(shading=False).match(textured_view, textured_view.bgr)
    assert box_all.n_candidates - box_flow.n_candidates < 0.15 * box_all.n_candidates  # mostly flow


# -- ShadingMatcher -------------------------------------------------------------------------------
def test_shading_recovers_3d_motion_under_other_light(grey_scene, photo):
    """A uniformly coloured object, template lit by the headlight, crop at a pose 5 deg / 2 mm away
    lit from the side: the matches agree with the true motion of the surface points."""
    model, ren, cam, A = grey_scene
    B = perturb_pose(A, np.random.default_rng(3), 5.0, 2.0)
    t = render(ren, A, cam)
    _, crop = render(ren, B, cam, light=g.Light((-0.5, 0.3, -1.0), 0.4, 0.7), bg=photo)
    sr = ShadingMatcher().match_detailed(t, crop)
    res = sr.matches
    assert len(res) > 500 and res.n_candidates >= len(res)
    xi = np.round(res.template_xy).astype(int)
    X = cam.backproject(res.template_xy, t.depth[xi[:, 1], xi[:, 0]])
    gt = cam.project(transform_points(B @ invert(A), X))
    before = np.linalg.norm(res.template_xy - gt, axis=1)
    err = np.linalg.norm(res.crop_xy - gt, axis=1)
    assert np.median(before) > 2.0
    assert np.median(err) < 0.8, (np.median(before), np.median(err))
    assert np.mean(err < 2.0) > 0.9
    assert sr.support > 0.4 and quality(res.weights, err < 4.0, res.n_candidates) > 0.4


def test_shading_needs_depth_and_camera(textured_view):
    t = textured_view
    assert len(ShadingMatcher().match(Template(t.bgr, None, t.mask, None, np.eye(4)), t.bgr)) == 0


# -- CombinedMatcher and the registry -------------------------------------------------------------
class Fixed(Matcher):
    def __init__(self, n, n_candidates, offset=0.0):
        xy = np.arange(2 * n, dtype=np.float32).reshape(n, 2)
        self.out = Matches(xy, xy + offset, np.full(n, 0.5, np.float32), n_candidates)
        self.name = f"fixed{n}"

    def match(self, template, crop_bgr):
        return self.out


def test_combined_concatenates_and_sums_candidates():
    a, b, c = Fixed(3, 10), Fixed(5, 0, 1.0), Fixed(0, 7)
    m = CombinedMatcher([a, b, c])
    out = m.match(None, None)
    assert m.name == "fixed3+fixed5+fixed0" and len(out) == 8
    assert out.n_candidates == 10 + 5 + 7  # unknown (0) counts as the matches themselves
    np.testing.assert_array_equal(out.crop_xy[3:], b.out.crop_xy)
    assert quality(out.weights, np.ones(8, bool), out.n_candidates) == pytest.approx(4.0 / (4.0 + 7 + 7))
    with pytest.raises(g.InvalidInputError, match="name no matcher"):
        CombinedMatcher(["flow"], contour={})


def test_registry():
    names = available_matchers()
    for n in ("flow", "contour", "shading", "flow+contour", "combined", "xfeat+flow"):
        assert n in names
    m = create_matcher("flow+contour", contour={"search_px": 8})
    assert isinstance(m, CombinedMatcher) and m.name == "flow+contour" and m.matchers[1].params.search_px == 8
    assert isinstance(create_matcher("flow"), FlowMatcher) and create_matcher("flow").shading is not None
    assert create_matcher("flow", shading=False).shading is None
