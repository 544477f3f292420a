import cv2
import numpy as np
import open3d as o3d
import pytest

from gotrack_cv.core.camera import Camera
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import look_at_pose, transform_points
from gotrack_cv.matchers import Matches
from gotrack_cv.core.model import ObjectModel
from gotrack_cv.core.render import RaycastRenderer
from gotrack_cv import viz
import gotrack_cv as g

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


@pytest.fixture(scope="module")
def scene():
    box = o3d.geometry.TriangleMesh.create_box(80, 60, 40).translate((-40, -30, -20))
    V = np.asarray(box.vertices)
    model = ObjectModel(V, np.asarray(box.triangles), vertex_colors=(V - V.min(0)) / np.ptp(V, 0), name="box")
    cam = Camera(K, 640, 480)
    pose = look_at_pose((250.0, -300.0, 200.0))
    img = np.random.default_rng(0).integers(60, 120, (480, 640, 3)).astype(np.uint8)
    return model, RaycastRenderer(model), cam, pose, img


def _boundary(mask):
    m = mask.astype(np.uint8)
    return (m - cv2.erode(m, np.ones((3, 3), np.uint8))).astype(bool)


def test_draw_pose_draws_on_true_contour(scene):
    model, rend, cam, pose, img = scene
    before = img.copy()
    out = viz.draw_pose(img, rend, cam, pose, axes=False)
    assert np.array_equal(img, before) and out is not img and out.shape == img.shape
    changed = (out != img).any(2)
    boundary = _boundary(rend.render(pose, cam).mask)
    dist = cv2.distanceTransform((~boundary).astype(np.uint8), cv2.DIST_L2, 3)
    assert changed.sum() > 500
    assert (dist[changed] <= 3).mean() > 0.9
    near = cv2.dilate(changed.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert near[boundary].mean() > 0.95
    filled = viz.draw_pose(img, rend, cam, pose, fill_alpha=0.5)
    assert (filled != img).any(2).sum() > changed.sum() * 3


@pytest.mark.parametrize("dist", [None, [-0.2, 0.05, 0.001, -0.001, 0.0]])
def test_render_mask_matches_full_frame(scene, dist):
    model, rend, _, pose, _ = scene
    cam = Camera(K, 640, 480, dist)
    full = rend.render(pose, cam).mask
    assert np.count_nonzero(viz.render_mask(rend, cam, pose) != full) <= 5


def test_draw_pose_no_pose(scene):
    model, rend, cam, pose, img = scene
    behind = pose.copy()
    behind[2, 3] = -behind[2, 3]
    for p in (None, behind, np.full((4, 4), np.nan)):
        out = viz.draw_pose(img, rend, cam, p)
        changed = (out != img).any(2)
        assert changed.any() and not changed[: 400].any()  # only the small note at the bottom
    with pytest.raises(InvalidInputError, match="pose"):
        viz.draw_pose(img, rend, cam, np.eye(3))
    with pytest.raises(InvalidInputError, match="image"):
        viz.draw_pose(img[:100], rend, cam, pose)


@pytest.mark.parametrize("dist", [None, [-0.3, 0.1, 0.0, 0.0, 0.0]])
def test_draw_axes_x_end_where_projected(scene, dist):
    model, _, _, pose, img = scene
    cam = Camera(K, 640, 480, dist)
    out = viz.draw_axes(img, cam, pose, length=50.0)
    u, v = np.round(cam.project(transform_points(pose, [[50.0, 0, 0]]))[0]).astype(int)
    win = out[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(int)
    assert ((win[:, 2] > 200) & (win[:, 1] < 80) & (win[:, 0] < 80)).any()
    behind = pose.copy()
    behind[2, 3] = -1000.0
    assert np.array_equal(viz.draw_axes(img, cam, behind, 50.0), img)
    with pytest.raises(InvalidInputError, match="length"):
        viz.draw_axes(img, cam, pose, 0.0)


def test_draw_contour_validates_mask():
    img = np.zeros((40, 50, 3), np.uint8)
    with pytest.raises(InvalidInputError, match="mask"):
        viz.draw_contour(img, np.zeros((40, 40), bool))
    m = np.zeros((40, 50), bool)
    m[10:30, 10:40] = True
    out = viz.draw_contour(img, m, color=(0, 0, 255), thickness=1)
    assert np.array_equal(out[..., 2] > 127, _boundary(m)) and not img.any()


def test_flow_to_color():
    zero = viz.flow_to_color(np.zeros((20, 30, 2)))
    assert zero.shape == (20, 30, 3) and zero.dtype == np.uint8 and (zero == zero[0, 0]).all()
    f = np.zeros((2, 2, 2), np.float32)
    f[0, 0], f[0, 1], f[1, 0] = (3, 1), (-3, -1), (np.nan, 1)
    col = viz.flow_to_color(f)
    hue = cv2.cvtColor(col, cv2.COLOR_BGR2HSV)[..., 0].astype(int)
    assert abs(hue[0, 0] - hue[0, 1]) > 60
    assert (col[1, 0] == 0).all() and (col[1, 1] == 255).all()
    with pytest.raises(InvalidInputError, match="flow"):
        viz.flow_to_color(np.zeros((4, 4)))


def test_template_panel_shape(scene):
    model, rend, cam, pose, img = scene
    t = rend.render(pose, cam)
    H, W = 480, 640
    base = viz.template_panel(t.bgr, img)
    assert base.shape == (H + 22, 2 * W + 4, 3)
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 400, (300, 2)).astype(np.float32)
    m = Matches(xy, xy + 5, np.ones(300, np.float32))
    full = viz.template_panel(t.bgr, img, visibility=t.mask, flow=rng.normal(size=(H, W, 2)), matches=m)
    assert full.shape == (H + 22, 4 * W + 12, 3) and full.dtype == np.uint8
    with pytest.raises(InvalidInputError, match="visibility"):
        viz.template_panel(t.bgr, img, visibility=np.ones((5, 5)))


def test_draw_status(scene):
    img = scene[4]
    ok = viz.draw_status(img, ["score 0.93", "12.3 ms"])
    bad = viz.draw_status(img, "lost", ok=False)
    assert ok.shape == img.shape and (ok != img).any() and not (ok[300:] != img[300:]).any()
    assert (bad[..., 2] > 200).sum() > (bad[..., 1] > 200).sum()


def test_contact_sheet_shape():
    imgs = [np.zeros((480, 640, 3), np.uint8)] * 5 + [np.zeros((100, 100), np.uint8)]
    sheet = viz.contact_sheet(imgs, cols=4, width=160, labels=[str(i) for i in range(6)])
    assert sheet.shape == (120 + 160, 4 * 160, 3)
    assert viz.contact_sheet(imgs[:2], cols=4, width=160).shape == (120, 320, 3)
    with pytest.raises(InvalidInputError, match="labels"):
        viz.contact_sheet(imgs, labels=["a"])


def test_plot_errors_png(tmp_path):
    x = np.arange(100)
    series = {"rot [deg]": 2 + np.sin(x / 8.0), "trans [mm]": np.where(x % 37 == 5, np.nan, x / 20.0)}
    path = tmp_path / "errors.png"
    img = viz.plot_errors(series, path, ylabel="error", title="per-frame error")
    assert img.shape == (400, 800, 3) and img.dtype == np.uint8
    back = cv2.imread(str(path))
    assert back is not None and np.array_equal(back, img)
    assert (img != 255).any(2).mean() > 0.02
    with pytest.raises(InvalidInputError, match="series"):
        viz.plot_errors({})


def test_write_video_roundtrip(tmp_path):
    frames = [np.full((48, 64, 3), 30 * i, np.uint8) for i in range(7)]
    path = tmp_path / "v.mp4"
    assert viz.write_video(path, iter(frames), fps=10) == 7
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 7
    with pytest.raises(InvalidInputError, match="path"):
        viz.write_video(tmp_path / "missing" / "v.mp4", frames, fps=10)
    with pytest.raises(InvalidInputError, match="frames"):
        viz.write_video(path, [frames[0], frames[0][:10]], fps=10)


def test_draw_pose_takes_the_model_itself(box, camera):
    """draw_pose(frame, model, camera, pose), the natural call, draws what a renderer draws."""
    from gotrack_cv.data.synthetic import random_pose

    T = random_pose(box, camera, np.random.default_rng(0))
    img = np.full((camera.height, camera.width, 3), 90, np.uint8)
    by_model = viz.draw_pose(img, box, camera, T)
    assert np.array_equal(by_model, viz.draw_pose(img, g.RaycastRenderer(box), camera, T))
    assert np.count_nonzero((by_model != img).any(2)) > 500
    assert viz.as_renderer(box) is viz.as_renderer(box)  # built once per model
    with pytest.raises(g.InvalidTypeError, match="ObjectModel or a renderer"):
        viz.draw_pose(img, "box.obj", camera, T)
