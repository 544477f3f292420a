"""The ViSP loaders of benchmarks/real_data.py: every surface of a .cao model is read or refused (a
loader that skipped geometry made the castel benchmark score the wrong outline), the tube mesh is a
closed outward cylinder, and the real-video score leaves out the image border."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import real_data  # noqa: E402

CUBE = """V1
# points
5
0 0 0
1 0 0
1 1 0
0 1 0
0.5 0.5 1
# lines
0
# faces from lines
{face_lines}
# faces from points
2
4 0 1 2 3 name=base
3 0 1 4
# cylinders
{cylinders}
# circles
{circles}
"""


def _cao(tmp_path, face_lines="0", cylinders="0", circles="0"):
    p = tmp_path / "m.cao"
    p.write_text(CUBE.format(face_lines=face_lines, cylinders=cylinders, circles=circles))
    return p


def test_cao_polygons_and_cylinders_are_read(tmp_path):
    V, polys, cyl = real_data._cao_polygons(_cao(tmp_path, cylinders="1\n0 4 0.25"))
    assert V.shape == (5, 3) and polys == [[0, 1, 2, 3], [0, 1, 4]]
    assert cyl == [(0, 4, 0.25)]
    V, F = real_data._read_cao(_cao(tmp_path))
    assert F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]  # a fan per polygon, names dropped


@pytest.mark.parametrize("kind", ["face_lines", "circles", "load", "cylinder_in_polygon_reader"])
def test_cao_geometry_is_never_dropped_silently(tmp_path, kind):
    if kind == "face_lines":
        path, reader = _cao(tmp_path, face_lines="1\n3 0 1 2"), real_data._cao_polygons
    elif kind == "circles":
        path, reader = _cao(tmp_path, circles="1\n0.1 0 1 2"), real_data._cao_polygons
    elif kind == "load":
        path, reader = tmp_path / "m.cao", real_data._cao_polygons
        path.write_text('V1\nload("part.cao")\n0\n0\n0\n0\n0\n0\n')
    else:
        path, reader = _cao(tmp_path, cylinders="1\n0 4 0.25"), real_data._read_cao
    with pytest.raises(ValueError, match=str(path.name)):
        reader(path)


def test_cylinder_is_closed_with_outward_normals():
    a, b, r = np.array([10.0, -5.0, 0.0]), np.array([10.0, -5.0, 80.0]), 4.0
    V, F = real_data._cylinder(a, b, r, n=32)
    assert np.allclose(np.linalg.norm((V[:64] - a)[:, :2], axis=1), r)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # every edge shared by two triangles: closed
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (np.einsum("ij,ij->i", n, V[F].mean(1) - (a + b) / 2) > 0).all()
    # divergence theorem: the outward mesh encloses the cylinder's volume
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert vol == pytest.approx(np.pi * r * r * 80.0, rel=0.02)


def test_contour_edge_distance_leaves_out_the_image_border():
    img = np.zeros((60, 80), np.uint8)
    img[:, 40:] = 255                                   # one vertical image edge at x = 40
    mask = np.zeros((60, 80), bool)
    mask[:, 40:] = True                                 # the object: right of it, cut by the border
    assert real_data.contour_edge_distance(img, mask) <= 1.0
    mask[:, 30:] = True                                 # 10 px off the edge
    assert real_data.contour_edge_distance(img, mask) == pytest.approx(10, abs=1.5)
    assert real_data.contour_edge_distance(img, np.zeros_like(mask)) == float("inf")
