"""gotrack_cv.learned.onnx: ONNX contracts (tiny models built here), XFeat on a synthetic pair."""

import cv2
import numpy as np
import pytest

from gotrack_cv import learned
from gotrack_cv.core.errors import ModelFileError
from gotrack_cv.core.flow import create_flow
from gotrack_cv.matchers import OnnxFlowVisibilityMatcher, Template, XFeatMatcher, create_matcher

IMG = ["N", 3, "H", "W"]


def save_model(path, nodes, inputs, outputs, inits=()):
    """Writes an opset-18 ONNX graph; ``inputs``/``outputs`` are (name, shape) of float32 tensors."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper
    vi = lambda n, s: helper.make_tensor_value_info(n, TensorProto.FLOAT, s)  # noqa: E731
    graph = helper.make_graph(nodes, "tiny", [vi(*i) for i in inputs], [vi(*o) for o in outputs],
                              [numpy_helper.from_array(np.asarray(v), k) for k, v in inits])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], ir_version=9)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def node(op, ins, outs, **attrs):
    return pytest.importorskip("onnx").helper.make_node(op, ins, [outs], **attrs)


def blocks(x, out, b):
    """SpaceToDepth -> DepthToSpace: identity that fails unless H, W are multiples of ``b``."""
    return [node("SpaceToDepth", [x], out + "_s", blocksize=b),
            node("DepthToSpace", [out + "_s"], out, blocksize=b, mode="DCR")]


SLICE = [("c0", np.int64([0])), ("c1", np.int64([1])), ("c2", np.int64([2])), ("ax1", np.int64([1])),
         ("zero", np.float32(0)), ("ten", np.float32(10)), ("cst", np.float32([3, -2]).reshape(1, 2, 1, 1))]


def flow_model(path, shape=IMG):
    """flow = (3, -2) + 10 * (R, G) of image0, in pixels; needs H, W multiples of 8."""
    nodes = [node("Slice", ["image0", "c0", "c2", "ax1"], "rg"), *blocks("rg", "rg8", 8),
             node("Mul", ["rg8", "ten"], "rg10"), node("Mul", ["image1", "zero"], "z1"),
             node("Slice", ["z1", "c0", "c2", "ax1"], "z2"), node("Add", ["rg10", "z2"], "a"),
             node("Add", ["a", "cst"], "flow")]
    out = ["N", 2] + list(shape[2:])
    return save_model(path, nodes, [("image0", shape), ("image1", shape)], [("flow", out)], SLICE)


def gotrack_model(path, with_mask=True):
    """flow = (3 + mask, -2); visibility_logits = normalised R of the template; needs multiples of 14."""
    nodes = [*blocks("template", "t14", 14), node("Slice", ["t14", "c0", "c1", "ax1"], "visibility_logits"),
             node("Slice", ["crop", "c0", "c1", "ax1"], "c1ch"), node("Mul", ["c1ch", "zero"], "cz")]
    nodes += ([node("Add", ["template_mask", "cz"], "fx"), node("Mul", ["template_mask", "zero"], "mz")] if with_mask
              else [node("Identity", ["cz"], "fx"), node("Identity", ["cz"], "mz")])
    nodes += [node("Concat", ["fx", "mz"], "f", axis=1), node("Add", ["f", "cst"], "flow")]
    inputs = [("template", IMG), ("crop", IMG)] + ([("template_mask", ["N", 1, "H", "W"])] if with_mask else [])
    outputs = [("flow", ["N", 2, "H", "W"]), ("visibility_logits", ["N", 1, "H", "W"])]
    return save_model(path, nodes, inputs, outputs, SLICE)


def test_onnx_flow_pads_and_crops_back(tmp_path):
    flow = create_flow("onnx", model=flow_model(tmp_path / "flow.onnx"))
    img = np.random.default_rng(0).integers(0, 256, (37, 50, 3), np.uint8)
    f = flow.calc(img, img)
    assert f.shape == (37, 50, 2) and f.dtype == np.float32
    rgb = img[..., ::-1].astype(np.float32) / 255
    np.testing.assert_allclose(f, np.float32([3, -2]) + 10 * rgb[..., :2], atol=1e-4)
    np.testing.assert_allclose(flow.calc(np.zeros((37, 50), np.uint8), np.zeros((37, 50), np.uint8)),
                               np.broadcast_to(np.float32([3, -2]), (37, 50, 2)), atol=1e-6)


def test_onnx_flow_fixed_size_model_is_resized(tmp_path):
    flow = learned.OnnxFlow(flow_model(tmp_path / "fixed.onnx", shape=[1, 3, 32, 32]))
    f = flow.calc(np.zeros((37, 50, 3), np.uint8), np.zeros((37, 50, 3), np.uint8))
    np.testing.assert_allclose(f[5, 7], [3 * 50 / 32, -2 * 37 / 32], rtol=1e-5)


@pytest.mark.parametrize("with_mask", [True, False])
def test_flow_visibility_matcher(tmp_path, with_mask):
    m = create_matcher("onnx", model=gotrack_model(tmp_path / "gotrack.onnx", with_mask))
    H, W = 37, 50
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[:, :25, 2], bgr[:, 25:, 2] = 50, 200          # R: sigmoid(norm(50)) < 0.3 < sigmoid(norm(200))
    mask = np.zeros((H, W), bool)
    mask[5:30, 10:40] = True
    res = m.match(Template(bgr, np.ones((H, W), np.float32), mask, None, np.eye(4)), bgr)
    x, y = res.template_xy[:, 0].astype(int), res.template_xy[:, 1].astype(int)
    assert len(res) == 25 * 15 and mask[y, x].all() and (x >= 25).all()
    expected = np.broadcast_to([4 if with_mask else 3, -2], (len(res), 2))
    np.testing.assert_allclose(res.crop_xy - res.template_xy, expected, atol=1e-5)
    v = 1 / (1 + np.exp(-(200 / 255 - 0.485) / 0.229))
    np.testing.assert_allclose(res.weights, v, rtol=1e-5)
    m.params.max_matches = 10
    sub = m.match(Template(bgr, None, mask, None, np.eye(4)), bgr)
    assert len(sub) == 10 and (sub.template_xy[:, 0] >= 25).all()


def test_corrupt_or_missing_files(tmp_path):
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"this is not an onnx model")
    for make in (lambda p: learned.OnnxFlow(p), lambda p: XFeatMatcher(model=p),
                 lambda p: OnnxFlowVisibilityMatcher(model=p)):
        for p in (bad, tmp_path / "missing.onnx"):
            with pytest.raises(ModelFileError, match=p.name):
                make(p)
    with pytest.raises(ModelFileError, match="model=path"):
        create_flow("onnx")


def test_wrong_contract(tmp_path):
    flow = flow_model(tmp_path / "flowmodel.onnx")
    with pytest.raises(ModelFileError, match="flowmodel.onnx.*'template'"):
        OnnxFlowVisibilityMatcher(model=flow)
    with pytest.raises(ModelFileError, match="flowmodel.onnx.*'image'"):
        XFeatMatcher(model=flow)
    rank3 = save_model(tmp_path / "rank3.onnx", [node("ReduceMax", ["image0", "ax1"], "flow", keepdims=0)],
                       [("image0", IMG), ("image1", IMG)], [("flow", ["N", "H", "W"])], [("ax1", np.int64([1]))])
    with pytest.raises(ModelFileError, match="rank3.onnx.*'flow' has shape"):
        learned.OnnxFlow(rank3)


def textured_pair():
    """224 x 224 polygon texture, its warp by a known homography, and an object mask."""
    rng = np.random.default_rng(1)
    tex = np.full((256, 256, 3), 128, np.uint8)
    for _ in range(120):
        pts = (rng.integers(0, 256, 2) + rng.integers(-25, 25, (4, 2))).astype(np.int32)
        cv2.fillPoly(tex, [pts], tuple(int(v) for v in rng.integers(0, 256, 3)))
    tpl = cv2.GaussianBlur(tex, (0, 0), 0.8)[16:240, 16:240].copy()
    Hm = np.array([[1.02, 0.03, 4.0], [-0.02, 0.99, -3.0], [1e-5, 2e-5, 1.0]])
    crop = cv2.warpPerspective(tpl, Hm, (224, 224), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    mask = np.zeros((224, 224), bool)
    mask[20:200, 30:190] = True
    return Template(tpl, np.ones((224, 224), np.float32), mask, None, np.eye(4)), crop, Hm


def test_xfeat_matches_known_homography():
    template, crop, Hm = textured_pair()
    res = create_matcher("xfeat").match(template, crop)
    assert len(res) > 50
    x, y = np.round(res.template_xy).astype(int).T
    assert template.mask[y, x].all()
    assert ((res.weights > 0) & (res.weights <= 1)).all()
    pred = cv2.perspectiveTransform(res.template_xy[None].astype(np.float64), Hm)[0]
    err = np.linalg.norm(res.crop_xy - pred, axis=1)
    assert np.median(err) < 1.5, np.median(err)
    # its speed is measured by benchmarks/flow_match.py (median ms per 224 px match), not here


def test_xfeat_pads_odd_sizes_and_combined(tmp_path):
    template, crop, _ = textured_pair()
    t = Template(template.bgr[:150, :131], None, template.mask[:150, :131], None, np.eye(4))
    a = XFeatMatcher().match(t, crop[:150, :131])
    assert len(a) > 10 and (a.crop_xy < [131, 150]).all() and a.n_candidates >= len(a)
    g = gotrack_model(tmp_path / "g.onnx")
    m = create_matcher("combined", matchers=["xfeat", "onnx"], onnx={"model": g})
    b = OnnxFlowVisibilityMatcher(model=g).match(t, crop[:150, :131])
    c = m.match(t, crop[:150, :131])
    assert m.name == "xfeat+onnx" and len(c) == len(a) + len(b) and c.n_candidates == a.n_candidates + len(b)


def test_xfeat_plus_flow():
    from gotrack_cv.matchers import available_matchers
    if "flow" not in available_matchers():
        pytest.skip("no 'flow' matcher registered")
    template, crop, _ = textured_pair()
    m = create_matcher("xfeat+flow", xfeat={"top_k": 512})
    res = m.match(template, crop)
    assert m.name == "xfeat+flow" and len(res) > 100 and res.n_candidates >= len(res)
