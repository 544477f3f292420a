"""gotrack_cv.pose.foundpose: DINOv2 templates, retrieval and PnP on rendered data with known poses."""
from dataclasses import replace

import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import rotation_error_deg
from gotrack_cv.data.images import background
from gotrack_cv.pose.foundpose import FeatureEstimator, FeatureParams, projected_box
from test_dinov2 import MODEL, needs_model

pytestmark = needs_model
PARAMS = dict(n_views=8, n_inplane=3, crop_px=112, pca_dims=64, n_templates=3, model=str(MODEL))


@pytest.fixture(scope="module")
def est(box, camera):
    return FeatureEstimator(box, camera, FeatureParams(**PARAMS), progress=False)


def _scene(model, camera, T, seed):
    r = g.RaycastRenderer(model).render(T, camera)
    img = np.where(r.mask[..., None], r.bgr, background(camera.width, camera.height, seed=seed))
    return np.ascontiguousarray(img), projected_box(model, T, camera)


def _template_in_camera(est, k, camera, at=(0.08, -0.05)):
    """Template k's rotation seen on the camera's axis at 6 radii, moved a little off-centre."""
    T = est.templates.poses[k].copy()
    T[:3, 3] = -T[:3, :3] @ est.model.center + np.array([at[0], at[1], 1.0]) * 6.0 * est.model.radius
    return T


def test_retrieval_finds_the_rendered_template_and_pnp_recovers_the_pose(est, box, camera):
    t = est.templates
    assert len(t.poses) == 24 and t.feats.shape[1] == 64 and len(t.feats) == len(t.xyz) > 24 * 10
    hits, pnp_err = 0, []
    for i, k in enumerate((2, 9, 17)):
        T = _template_in_camera(est, k, camera)
        img, bb = _scene(box, camera, T, seed=i)
        st = est.hypotheses(img, bb, {})
        hyps, scores, crop = st.hypotheses, st.scores, st.crop
        # the template whose rotation (in the query crop's frame) is the truth's is among the 3 best
        Tc = crop.pose_to_crop(T)
        top = np.argsort(-scores)[:3]
        hits += min(rotation_error_deg(t.poses[j], Tc) for j in top) < 15.0
        pnp_err.append(rotation_error_deg(hyps[0].pose, T))
    assert hits == 3
    assert max(pnp_err) < 15.0  # the best PnP hypothesis: patch-level 2D-3D matches pin the rotation down


def test_feature_templates_are_cached(est, box, camera):
    again = FeatureEstimator(box, camera, FeatureParams(**PARAMS), progress=False, encoder=est.encoder)
    assert again.templates.from_cache and not est.templates.from_cache
    assert np.array_equal(again.templates.feats, est.templates.feats)


def test_box_too_small_for_the_patch_grid(est, box, camera):
    img, _ = _scene(box, camera, _template_in_camera(est, 0, camera), seed=0)
    with pytest.raises(InvalidInputError, match="patch"):
        est.hypotheses(img, (300, 200, 10, 40), {})
    with pytest.raises(InvalidInputError, match="patch"):
        est.hypotheses(img, (100, 200, 300, 15), {})  # a sliver: too few patches inside the box


def test_estimator_method_dinov2(box, camera):
    """PoseEstimator(method="dinov2") runs the learned coarse stage and then the refiner."""
    p = g.PoseEstimator.Params(method="dinov2", learned=FeatureParams(**PARAMS), progress=False, top_k=2)
    est = g.PoseEstimator.create(box, camera, p)
    T = _template_in_camera(est.features, 5, camera, at=(-0.05, 0.04))
    img, bb = _scene(box, camera, T, seed=3)
    res = est.estimate(img, bb)
    assert rotation_error_deg(res.pose, T) < 10.0 and res.timings["encoder_ms"] > 0
    with pytest.raises(InvalidInputError, match="method"):
        g.PoseEstimator.create(box, camera, g.PoseEstimator.Params(method="dino"))


def test_estimator_method_combined_mixes_both_coarse_stages(box, camera, tmp_path):
    """method="combined": top_k hypotheses = the classical ones, the last n_learned replaced by
    DINOv2 PnP poses; the refined winner is right and bad n_learned values are refused."""
    from gotrack_cv.pose.onboarding import OnboardingParams
    p = g.PoseEstimator.Params(method="combined", learned=FeatureParams(**PARAMS), n_learned=1, top_k=3,
                               onboarding=OnboardingParams(n_views=12, n_inplane=4), cache_dir=str(tmp_path))
    est = g.PoseEstimator.create(box, camera, p)
    assert est.features is not None and est.templates is not None
    T = _template_in_camera(est.features, 9, camera, at=(0.04, 0.05))
    img, bb = _scene(box, camera, T, seed=5)
    res = est.estimate(img, bb)
    learned = [c for c in res.retrieved if c.inplane == 0 and c.scale == 1.0]  # the DINOv2 candidates
    assert 2 <= len(res.retrieved) <= 3 and len(learned) >= 1 and res.timings["encoder_ms"] > 0
    assert rotation_error_deg(res.pose, T) < 10.0
    for bad in (0, 3):
        with pytest.raises(InvalidInputError, match="n_learned"):
            g.PoseEstimator.create(box, camera, replace(p, n_learned=bad))
