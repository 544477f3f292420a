import numpy as np
import pytest

from gotrack_cv.core.cache import cache_path
from gotrack_cv.data import meshes
from gotrack_cv.core.geometry import fibonacci_sphere
from gotrack_cv.core.model import ObjectModel
from gotrack_cv.cues.viewpoints import FORMAT_VERSION, VIEW_DISTANCE, sparse_views


@pytest.mark.parametrize("n", [500, 1000])
def test_fibonacci_sphere_is_unit_and_evenly_spread(n):
    """Unit directions with even gaps: every nearest-neighbour angle within 0.85-1.02 of the
    spacing sqrt(4 pi / n) of n equal patches (500: 9.1 deg, measured 7.9-9.0; 1000: 6.4 deg,
    measured 5.6-6.3), and every direction of the sphere within 0.8 of it from a sample (the
    view models' ``viewpoints`` comments rely on it: 1000 directions ~6 deg apart)."""
    d = fibonacci_sphere(n)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    spacing = np.degrees(np.sqrt(4 * np.pi / n))
    dots = d @ d.T
    np.fill_diagonal(dots, -1)
    nn = np.degrees(np.arccos(np.clip(dots.max(1), -1, 1)))
    assert 0.85 * spacing < nn.min() and nn.max() < 1.02 * spacing, (nn.min(), nn.max(), spacing)
    probe = np.random.default_rng(0).normal(size=(20000, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    cover = np.degrees(np.arccos(np.clip((probe @ d.T).max(1), -1, 1)))
    assert cover.max() < 0.8 * spacing, (cover.max(), spacing)


def test_views_are_cached_on_disk_and_a_corrupt_file_is_rebuilt():
    box = meshes.textured_box(size=(60.0, 40.0, 30.0), texture_size=64)
    a = sparse_views(box, 40, 32)
    same_mesh = ObjectModel(box.vertices.copy(), box.faces.copy(), triangle_uvs=box.triangle_uvs,
                            texture=box.texture)
    b = sparse_views(same_mesh, 40, 32)           # another object, same content: from the disk
    np.testing.assert_array_equal(a.X, b.X)
    path = cache_path("viewpoints", box, dict(n_views=40, n_lines=32, size=128, distance=VIEW_DISTANCE, extent=64,
                                             version=FORMAT_VERSION))
    assert path.exists()
    path.write_bytes(b"not a cache file")
    with pytest.warns(UserWarning, match="unreadable"):
        c = sparse_views(ObjectModel(box.vertices.copy(), box.faces.copy(), triangle_uvs=box.triangle_uvs,
                                     texture=box.texture), 40, 32)
    np.testing.assert_allclose(c.X, a.X)


def test_contour_points_project_onto_the_box_outline():
    box = meshes.textured_box(size=(60.0, 40.0, 30.0), texture_size=64)
    v = sparse_views(box, 40, 32)
    used = v.fg > 0
    assert used.mean() > 0.9
    # every contour point lies on the box surface (|coordinate| = half size on at least one axis)
    half = np.array([30.0, 20.0, 15.0])
    on_face = (np.abs(np.abs(v.X[used]) - half) < 1.0).any(1)
    assert on_face.mean() > 0.98
    # normals are unit, perpendicular to the view direction
    n = v.N[used]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.abs((v.N * v.dirs[:, None]).sum(2)[used]).max() < 0.05


def test_view_silhouettes_are_the_renderer_s_masks_and_depths():
    """The build casts rays only inside each view's projected hull and skips shading: its masks
    and depths must be the full render's, pixel for pixel (a concave, a flat-sided and a thin
    mesh; views from 4 and 10 radii)."""
    from gotrack_cv.core.camera import Camera
    from gotrack_cv.core.geometry import look_at_pose
    from gotrack_cv.core.render import RaycastRenderer
    from gotrack_cv.cues.viewpoints import VIEW_SIZE, _silhouettes
    for model in (meshes.textured_blob(triangles=3000), meshes.textured_box(size=(60.0, 40.0, 30.0), texture_size=64),
                  meshes.textured_box(size=(80.0, 6.0, 3.0), texture_size=16)):
        rend = RaycastRenderer(model)
        for dist in (4.0, 10.0):
            f = 0.4 * VIEW_SIZE * dist
            cam = Camera([[f, 0, 63.5], [0, f, 63.5], [0, 0, 1]], VIEW_SIZE, VIEW_SIZE)
            poses = [look_at_pose(model.center + d * dist * model.radius, model.center) for d in fibonacci_sphere(60)]
            for T, (mask, depth) in zip(poses, _silhouettes(rend, poses, cam, batch=16)):
                r = rend.render(T, cam)
                assert mask.any()
                np.testing.assert_array_equal(mask, r.mask)
                np.testing.assert_array_equal(depth, r.depth)


def test_a_build_says_so_in_one_line(capsys):
    box = meshes.textured_box(size=(50.0, 30.0, 20.0), texture_size=16)
    sparse_views(box, 24, 16, use_cache=False)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sparse viewpoint model" in err and err.rstrip().endswith(" s"), err
    sparse_views(box, 24, 16, use_cache=False)  # this process has it: no build, no word
    assert capsys.readouterr().err == ""
