"""Edge cue and domain-gap images: known poses, rendered scenes."""
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.domain_gap import Gap, make_gap_samples
from gotrack_cv.cues.base import Frame
from gotrack_cv.cues.edges import EdgeModality
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, translation_error
from gotrack_cv.fit.optimize import FitParams, fit


@pytest.fixture(scope="module")
def gap_frames(box, grey_blob, camera):
    return list(make_gap_samples(box, camera, n=2, seed=21, others=(grey_blob,)))


def test_gap_frames_differ_from_templates_but_keep_the_geometry(gap_frames, box, camera):
    lambert = g.RaycastRenderer(box).render(gap_frames[0].pose, camera)
    f = gap_frames[0]
    np.testing.assert_array_equal(f.mask, lambert.mask)
    diff = np.abs(f.bgr.astype(float) - lambert.bgr.astype(float))[f.mask].mean()
    assert diff > 15.0  # drawn differently: shading, light colour, albedo jitter, white balance
    # deterministic per seed
    same = next(make_gap_samples(box, camera, n=1, seed=21, gap=Gap(), others=()))
    np.testing.assert_array_equal(same.bgr, next(make_gap_samples(box, camera, n=1, seed=21, others=())).bgr)


def test_edge_fit_converges_across_the_gap(gap_frames, box, camera):
    edges = EdgeModality(box, camera)
    rng = np.random.default_rng(4)
    for f in gap_frames:
        P = perturb_pose(f.pose, rng, 4.0, 4.0)
        frame = Frame(f.bgr, camera)
        pose = P
        for s in (4, 2, 1):
            assert edges.prepare(frame, pose, s) > 50
            pose = fit([edges], pose, box.center, box.diameter,
                       FitParams(iterations=3, step_rot=1000.0, step_trans=2e4)).pose
        assert rotation_error_deg(pose, f.pose) < 0.6 * rotation_error_deg(P, f.pose)
        assert translation_error(pose, f.pose) < translation_error(P, f.pose)


def test_scores_peak_at_the_true_pose(gap_frames, box, grey_blob, camera):
    edges = EdgeModality(box, camera)
    f = gap_frames[1]
    frame = Frame(f.bgr, camera)
    off = perturb_pose(f.pose, np.random.default_rng(2), 10.0, 8.0)
    assert edges.score(frame, f.pose) > edges.score(frame, off) + 0.2
    assert edges.interior_score(frame, f.pose) > edges.interior_score(frame, off)
    grey = EdgeModality(grey_blob, camera)
    assert grey.interior_score(frame, f.pose) is None  # no texture edges: no interior evidence either way


def test_every_cue_takes_the_same_calls(gap_frames, box, camera):
    """Region, edges and points behind one interface: ``prepare(frame, pose, scale)`` -> how many
    residuals, ``residuals(pose)``, ``score(frame, pose)`` in [0, 1] and higher at the true pose;
    one :class:`Frame` validates the image once for all of them."""
    from gotrack_cv.core.geometry import transform_points
    from gotrack_cv.cues.points import PointModality
    from gotrack_cv.cues.region import RegionModality, RegionParams

    f = gap_frames[0]
    frame = Frame(f.bgr, camera)
    assert frame.bgr is frame.image and frame.grey.shape == f.bgr.shape[:2]
    off = perturb_pose(f.pose, np.random.default_rng(3), 8.0, 6.0)
    X = box.sample_points(200)
    region = RegionModality(box, camera, RegionParams(viewpoints=300))
    region.start(frame, f.pose)
    cues = [region, EdgeModality(box, camera), PointModality(camera.K, X, camera.project(transform_points(f.pose, X)))]
    for cue in cues:
        assert cue.prepare(frame, off, 2) > 20, type(cue).__name__
        r = cue.residuals(off)
        assert len(r) and np.isfinite(r.J).all() and (r.w >= 0).all()
        assert 0.0 <= cue.score(frame, off) < cue.score(frame, f.pose) <= 1.0, type(cue).__name__
    grey = Frame(frame.grey, camera)
    assert grey.image is frame.grey and grey.bgr.shape == f.bgr.shape
