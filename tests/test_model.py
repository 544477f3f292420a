import warnings

import numpy as np
import open3d as o3d
import pytest

from gotrack_cv import ObjectModel
from gotrack_cv.core.errors import InvalidInputError, ModelFileError


def test_box_metadata(box):
    assert box.diameter == pytest.approx(np.linalg.norm([100, 70, 50]))
    np.testing.assert_allclose(box.center, 0, atol=1e-12)
    pts = box.sample_points(500)
    assert pts.shape == (500, 3)
    # all samples lie on the surface of the box: inside it, and on one of its faces
    assert (np.abs(pts) <= np.array([50, 35, 25]) + 1e-6).all()
    on_face = np.isclose(np.abs(pts), [50, 35, 25], atol=1e-6).any(1)
    assert on_face.all()
    np.testing.assert_array_equal(pts, box.sample_points(500))  # deterministic


def test_ply_round_trip_keeps_vertex_colours(tmp_path):
    m = o3d.geometry.TriangleMesh.create_box(10, 20, 30)
    m.vertex_colors = o3d.utility.Vector3dVector(np.random.default_rng(0).random((8, 3)))
    o3d.io.write_triangle_mesh(str(tmp_path / "b.ply"), m)
    om = ObjectModel.load(tmp_path / "b.ply")
    assert om.vertex_colors is not None and len(om.faces) == 12
    np.testing.assert_allclose(om.vertex_colors, np.asarray(m.vertex_colors), atol=1 / 255)


def test_obj_texture_round_trip(tmp_path, box):
    box.save(tmp_path / "box.obj")
    om = ObjectModel.load(tmp_path / "box.obj")
    assert om.texture is not None
    # the texture keeps the image's own orientation (row 0 = top of the file)
    np.testing.assert_array_equal(om.texture, box.texture)
    np.testing.assert_allclose(om.triangle_uvs, box.triangle_uvs, atol=1e-6)


def test_stl_without_colour_warns(tmp_path):
    m = o3d.geometry.TriangleMesh.create_box(1, 1, 1)
    m.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "b.stl"), m)
    with pytest.warns(UserWarning, match="mid-grey"):
        ObjectModel.load(tmp_path / "b.stl")


def test_bad_meshes(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        ObjectModel.load(tmp_path / "missing.ply")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.rand(10, 3)))
    o3d.io.write_point_cloud(str(tmp_path / "pc.ply"), pc)
    with pytest.raises(ModelFileError, match="no faces"):
        ObjectModel.load(tmp_path / "pc.ply")
    (tmp_path / "junk.ply").write_bytes(b"not a mesh at all")
    with pytest.raises(ModelFileError):
        ObjectModel.load(tmp_path / "junk.ply")
    V = np.random.rand(4, 3)
    V[1, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InvalidInputError, match="NaN"):
            ObjectModel(V, [[0, 1, 2]])
        with pytest.raises(InvalidInputError, match="no triangle faces"):
            ObjectModel(np.random.rand(4, 3), np.zeros((0, 3), int))
        with pytest.raises(InvalidInputError, match="degenerate"):
            ObjectModel(np.ones((3, 3)), [[0, 1, 2]])


def test_unit_mistake_warning(box, camera):
    T = np.eye(4)
    T[2, 3] = 500_000.0  # mm object, pose in um-like units / mesh in m
    with pytest.warns(UserWarning, match="units"):
        box.check_units(T, camera)
    T[2, 3] = 10.0
    with pytest.warns(UserWarning, match="units"):
        box.check_units(T, camera)


def test_pose_checks_in_model_and_camera_terms(box, camera):
    """``check_pose`` refuses a malformed pose or an object behind the camera by name;
    ``in_view`` is True while the bounding sphere overlaps the image, whatever the side."""
    from gotrack_cv.core.geometry import pose_from_rvec_tvec

    T = pose_from_rvec_tvec([0.2, 0.1, 0.0], [0, 0, 600.0])
    np.testing.assert_array_equal(box.check_pose(T), T)
    assert box.check_pose(T[:3]).shape == (4, 4)
    with pytest.raises(InvalidInputError, match="pose0: the object is behind the camera"):
        box.check_pose(pose_from_rvec_tvec([0, 0, 0], [0, 0, -600.0]), "pose0")
    with pytest.raises(InvalidInputError, match="init_pose"):
        box.check_pose(np.full((4, 4), np.nan), "init_pose")
    assert box.in_view(T, camera)
    f, w = camera.K[0, 0], camera.width
    r_px = box.radius * f / 600.0
    for x_px, seen in ((w + 0.9 * r_px, True), (w + 1.1 * r_px, False), (-0.9 * r_px, True), (-1.1 * r_px, False)):
        P = T.copy()
        P[0, 3] = (x_px - camera.K[0, 2]) * 600.0 / f   # the centre projects to column x_px
        assert box.in_view(P, camera) is seen, x_px
    near = pose_from_rvec_tvec([0, 0, 0], [0, 0, 0.5 * box.radius])   # the camera inside the sphere
    assert box.in_view(near, camera)
    assert not box.in_view(pose_from_rvec_tvec([0, 0, 0], [0, 0, -0.5 * box.radius]), camera)


def test_textured_means_colour_that_varies(box):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grey = ObjectModel(box.vertices, box.faces)
        flat = ObjectModel(box.vertices, box.faces, vertex_colors=np.full((len(box.vertices), 3), 0.3))
        spotty = ObjectModel(box.vertices, box.faces, vertex_colors=np.random.default_rng(0).random((len(box.vertices), 3)))
    assert box.textured and spotty.textured
    assert not grey.textured and not flat.textured
