"""Region modality: colour statistics along contour normals pull a perturbed pose back (no
appearance match needed: the mesh is grey, the rendered object is coloured)."""
import cv2
import numpy as np
import pytest

from gotrack_cv.core.camera import Camera
from gotrack_cv.data import meshes
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import perturb_pose
from gotrack_cv.core.metrics import add
from gotrack_cv.core.model import ObjectModel
from gotrack_cv.cues.region import RegionModality, RegionParams
from gotrack_cv.fit.joint import fit_region
from gotrack_cv.core.render import RaycastRenderer
from scenes import orange_box

CAM = Camera([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], 640, 480)
FAST = RegionParams(viewpoints=300)  # a coarser sparse viewpoint model keeps the tests quick


@pytest.fixture(scope="module")
def scene():
    box, _, img, pose = orange_box(CAM)
    with pytest.warns(UserWarning, match="no vertex colours"):
        grey = ObjectModel(box.vertices, box.faces)  # the CAD model: no colour
    return grey, img, pose


def test_region_refine_pulls_a_perturbed_pose_back(scene):
    grey, img, pose = scene
    rng = np.random.default_rng(0)
    pts = grey.sample_points(300)
    region = RegionModality(grey, CAM, FAST)
    before, after = [], []
    for _ in range(4):
        T0 = perturb_pose(pose, rng, 8.0, 8.0)
        region.start(img, T0)          # statistics learned at the wrong pose, as a refiner must
        before.append(add(T0, pose, pts))
        after.append(add(fit_region(region, img, T0), pose, pts))
    assert np.mean(after) < 0.5 * np.mean(before)
    assert max(after) < 0.05 * grey.diameter


def test_score_prefers_the_true_pose(scene):
    grey, img, pose = scene
    region = RegionModality(grey, CAM, FAST)
    off = perturb_pose(pose, np.random.default_rng(1), 10.0, 10.0)
    assert region.score(img, pose) > region.score(img, off) + 0.1
    assert region.hist_f is None  # score() without start() does not keep the statistics it used


def test_out_of_view_pose_gives_no_lines_and_zero_score(scene):
    grey, img, pose = scene
    region = RegionModality(grey, CAM, FAST)
    behind = pose.copy()
    behind[2, 3] = -500.0
    assert region.prepare(img, behind) == 0
    assert len(region.residuals(behind)) == 0
    assert region.score(img, behind) == 0.0


def test_sparse_views_lie_on_the_rendered_contour(scene):
    grey, img, pose = scene
    region = RegionModality(grey, CAM, FAST)
    crop, _ = region._binned(img, pose)
    ln = region._lines_at(pose, crop)
    mask = RaycastRenderer(grey).render(ln.crop.pose_to_crop(pose), ln.crop.camera).mask
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    inner = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    xi = np.clip(np.rint(ln.c).astype(int), 0, mask.shape[0] - 1)
    # every line centre is within ~1.5 crop px of the silhouette boundary at the true pose
    assert np.percentile(np.maximum(dist, inner)[xi[:, 1], xi[:, 0]], 90) < 1.5
    assert len(ln.c) > 0.8 * FAST.n_lines


def test_bad_params_raise():
    grey = meshes.textured_blob(radius=50.0, triangles=500, textured=False)
    with pytest.raises(InvalidInputError, match="distribution_length"):
        RegionModality(grey, CAM, RegionParams(distribution_length=12))
    with pytest.raises(InvalidInputError, match="n_lines"):
        RegionModality(grey, CAM, RegionParams(n_lines=2))


def test_far_start_statistics_skip_the_contours_neighbourhood(scene):
    """A far start pose puts the true contour's neighbourhood on the wrong side: with ``fg_core``
    and ``bg_gap_px`` the statistics come from the object's core and from beyond a gap outside,
    so a blue rim just outside the silhouette and a green rim just inside do not enter them."""
    grey, img, pose = scene
    mask = RaycastRenderer(grey).render(pose, CAM).mask.astype(np.uint8)
    k = np.ones((13, 13), np.uint8)
    img = img.copy()
    img[(cv2.dilate(mask, k) > 0) & (mask == 0)] = (255, 0, 0)   # 6 px outside: blue
    img[(mask > 0) & (cv2.erode(mask, k) == 0)] = (0, 255, 0)    # 6 px inside: green
    blue, green = (int(RegionModality._bins(np.uint8([[c]]))[0, 0]) for c in ((255, 0, 0), (0, 255, 0)))
    near = RegionModality(grey, CAM, FAST)
    far = RegionModality(grey, CAM, RegionParams(viewpoints=300, fg_core=0.4, bg_gap_px=12))
    assert near.start(img, pose) and far.start(img, pose)
    assert near.hist_b[blue] > 0.2 and near.hist_f[green] > 0.2
    assert far.hist_b[blue] < 0.02 and far.hist_f[green] < 0.25 * near.hist_f[green]  # thin parts keep a little
    assert far.hist_f.sum() == pytest.approx(1.0) and far.hist_b.sum() == pytest.approx(1.0)
