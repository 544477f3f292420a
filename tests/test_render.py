import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.geometry import invert, look_at_pose, transform_points


@pytest.fixture(scope="module")
def view(box, camera):
    T = look_at_pose([300, -200, 400])
    return T, g.RaycastRenderer(box).render(T, camera, normals=True, triangle_ids=True)


def test_depth_backprojects_onto_mesh(box, camera, view):
    T, r = view
    v, u = np.nonzero(r.mask)
    P = camera.backproject(np.c_[u, v], r.depth[v, u])
    Pm = transform_points(invert(T), P)
    # every back-projected point lies on a face of the 100x70x50 box
    dist_to_surface = np.min(np.abs(np.abs(Pm) - [50, 35, 25]), axis=1)
    assert np.percentile(dist_to_surface, 99) < 0.05
    assert np.all(np.abs(Pm) <= np.array([50, 35, 25]) + 0.05)


def test_mask_matches_projected_silhouette(box, camera, view):
    import cv2

    T = look_at_pose([180, -120, 240])  # close: the object spans ~300 px, edges weigh less
    r = g.RaycastRenderer(box).render(T, camera)
    # silhouette from projecting the mesh triangles with OpenCV
    uv = camera.project(transform_points(T, box.vertices))
    sil = np.zeros(r.mask.shape, np.uint8)
    for f in box.faces:
        cv2.fillConvexPoly(sil, np.round(uv[f] * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
    sil = sil.astype(bool)
    iou = (sil & r.mask).sum() / (sil | r.mask).sum()
    assert iou > 0.99


def test_outputs(view):
    _, r = view
    assert r.bgr.dtype == np.uint8 and r.bgr.shape == (512, 640, 3)
    assert r.depth.dtype == np.float32 and (r.depth[~r.mask] == 0).all()
    assert (r.triangle_ids[~r.mask] == -1).all() and (r.triangle_ids[r.mask] >= 0).all()
    n = r.normals[r.mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-4)
    assert (r.bgr[~r.mask] == 128).all()  # grey background


def test_light_changes_shading(box, camera, view):
    T, r = view
    dark = g.RaycastRenderer(box).render(T, camera, light=g.Light(ambient=0.1, diffuse=0.2))
    assert dark.bgr[r.mask].mean() < 0.5 * r.bgr[r.mask].mean()


def test_uncoloured_mesh_renders_grey(grey_blob, camera):
    with pytest.warns(UserWarning, match="mid-grey"):
        plain = g.ObjectModel(grey_blob.vertices, grey_blob.faces)
    r = g.RaycastRenderer(plain).render(look_at_pose([0, 0, 400]), camera)
    assert r.mask.any()
    px = r.bgr[r.mask].astype(float)
    assert np.abs(px[:, 0] - px[:, 2]).max() <= 1  # no hue


def test_distorted_camera_depth_consistent(box):
    cam = g.Camera([[600, 0, 320], [0, 600, 240], [0, 0, 1]], 640, 480, dist=[-0.25, 0.08, 0, 0, 0])
    T = look_at_pose([200, 100, 400])
    r = g.RaycastRenderer(box).render(T, cam)
    v, u = np.nonzero(r.mask)
    Pm = transform_points(invert(T), cam.backproject(np.c_[u, v], r.depth[v, u]))
    assert np.percentile(np.min(np.abs(np.abs(Pm) - [50, 35, 25]), axis=1), 99) < 0.05
