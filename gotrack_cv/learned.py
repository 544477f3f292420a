"""Learned models run by onnxruntime (no torch at run time): XFeat, ONNX optical flow, GoTrack net.

Contracts (float32, NCHW; the toolkit feeds N = 1 or 2; H, W dynamic unless the model fixes them):

XFeat, ``matcher="xfeat"`` (``models/xfeat.onnx``, written by ``models/export_xfeat.py``)
  in  ``image`` (N, 1, H, W) gray (mean of R, G, B) in [0, 1], H and W multiples of 32
  out ``feats`` (N, 64, H/8, W/8) descriptors, ``keypoints`` (N, 65, H/8, W/8) logits
      (64 positions of each 8x8 cell + dustbin), ``heatmap`` (N, 1, H/8, W/8) reliability in [0, 1]

Optical flow, ``flow="onnx", model=path`` (``models/export_raft.py`` writes RAFT in this form)
  in  ``image0``, ``image1`` (N, 3, H, W) RGB in [0, 1] (the model rescales itself, e.g. RAFT's
      [-1, 1]); H, W multiples of 8: images are edge-replicated on the right/bottom and the flow
      cropped back (a model with a fixed H, W instead gets resized images, flow resized back)
  out ``flow`` (N, 2, H, W) pixels (dx, dy): pixel (x, y) of image0 is at (x + dx, y + dy) in image1

GoTrack flow + visibility network, ``matcher="onnx", model=path`` (METHOD.md section 1 step 3)
  in  ``template`` (N, 3, H, W) rendered RGB and ``crop`` (N, 3, H, W) image crop, both
      (rgb / 255 - mean) / std with ImageNet mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)
      as DINOv2; optional ``template_mask`` (N, 1, H, W) 1 on the object, 0 elsewhere.  A model with
      a fixed H, W (paper: 280 x 280) gets resized inputs; otherwise H, W are padded to multiples
      of ``multiple`` (default 14, the ViT patch; images edge-replicated, mask zero-padded)
  out ``flow`` (N, 2, H, W) template -> crop in pixels, ``visibility_logits`` (N, 1, H, W);
      template pixels in the mask with sigmoid(logit) > tau_v are kept, weight = sigmoid(logit)
"""
from __future__ import annotations

import os

import cv2
import numpy as np
import onnxruntime as ort

from .camera import as_bgr
from .errors import InvalidInputError, ModelFileError
from .flow import FlowBackend, register_flow
from .match import CombinedMatcher, Matcher, Matches, Template, create_matcher, register_matcher  # noqa: F401

DEFAULT_XFEAT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models", "xfeat.onnx")
IMAGENET_MEAN = np.float32([0.485, 0.456, 0.406])
IMAGENET_STD = np.float32([0.229, 0.224, 0.225])
_PROVIDERS = {"cpu": ["CPUExecutionProvider"],
              "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"],
              "tensorrt": ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]}


def select_providers(providers="cpu") -> list[str]:
    """``"cpu"``, ``"cuda"``, ``"tensorrt"``, ``"auto"`` (best available) or a list of ORT provider names."""
    avail = ort.get_available_providers()
    if isinstance(providers, str) and providers.lower() == "auto":
        return [p for p in _PROVIDERS["tensorrt"] if p in avail]
    want = _PROVIDERS.get(providers.lower()) if isinstance(providers, str) else list(providers)
    if not want or want[0] not in avail:
        raise InvalidInputError(f"providers: {providers!r} is not available; onnxruntime has {avail}")
    return [p for p in want if p in avail]


class OnnxSession:
    """An onnxruntime session whose I/O is checked against a contract when it is created.

    ``inputs`` / ``outputs`` map names to shapes (int = fixed dim, None = any); inputs named in
    ``optional`` may be absent.  ``contract`` (text) goes into every :class:`ModelFileError`.
    ``threads``: intra-op threads (None = onnxruntime's default).
    """

    def __init__(self, path, inputs: dict, outputs: dict, contract: str, optional=(),
                 providers="cpu", threads: int | None = None):
        self.path = "<none>" if path is None else os.fspath(path)

        def fail(why):
            raise ModelFileError(f"{self.path}: {why}; expected {contract}")

        if path is None or not os.path.isfile(self.path):
            fail("model file not found" if path is not None else "no model file given (model=path)")
        so = ort.SessionOptions()
        so.log_severity_level = 3  # errors only (no "unused initializer" chatter)
        if threads:
            so.intra_op_num_threads = int(threads)
        prov = select_providers(providers)
        try:
            self.session = ort.InferenceSession(self.path, so, providers=prov)
        except Exception as exc:  # onnxruntime raises its own Fail / InvalidGraph / InvalidProtobuf
            fail(f"onnxruntime cannot load it ({type(exc).__name__}: {str(exc)[:300]})")
        got_in = {a.name: a.shape for a in self.session.get_inputs()}
        got_out = {a.name: a.shape for a in self.session.get_outputs()}
        if ([n for n in inputs if n not in got_in and n not in optional] + [n for n in outputs if n not in got_out]
                or [n for n in got_in if n not in inputs]):
            fail(f"the model has inputs {list(got_in)} and outputs {list(got_out)}")
        for name, want in (*inputs.items(), *outputs.items()):
            have = got_in.get(name, got_out.get(name))
            if have is not None and (len(have) != len(want) or any(
                    isinstance(w, int) and isinstance(h, int) and h != w for h, w in zip(have, want))):
                fail(f"{name!r} has shape {have}, the contract says {want}")
        self.input_shapes, self.outputs = got_in, list(outputs)

    def fixed_hw(self, name: str):
        """(H, W) when input ``name`` has a fixed spatial size, else None."""
        hw = self.input_shapes[name][2:]
        return tuple(hw) if all(isinstance(d, int) and d > 0 for d in hw) else None

    def run(self, feeds: dict) -> dict:
        """Feeds the model's inputs from ``feeds`` (extra keys ignored) -> {output name: array}."""
        out = self.session.run(self.outputs, {k: v for k, v in feeds.items() if k in self.input_shapes})
        return dict(zip(self.outputs, out))


class _Fit:
    """Brings (H, W[, C]) images to a model's fixed (H', W') by resizing, or pads them to multiples."""

    def __init__(self, hw, fixed, multiple: int):
        self.h, self.w = hw
        self.fixed, self.mult = fixed, multiple

    def __call__(self, img, nearest=False, zero=False):
        if self.fixed:
            return cv2.resize(img, self.fixed[::-1], interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)
        return cv2.copyMakeBorder(img, 0, -self.h % self.mult, 0, -self.w % self.mult,
                                  cv2.BORDER_CONSTANT if zero else cv2.BORDER_REPLICATE)

    def back(self, x, is_flow=False):
        """(C, H', W') model output -> (H, W, C) on the input grid (flow rescaled to input pixels)."""
        x = x.transpose(1, 2, 0)
        if not self.fixed:
            return np.ascontiguousarray(x[:self.h, :self.w], dtype=np.float32)
        x = cv2.resize(x, (self.w, self.h), interpolation=cv2.INTER_LINEAR).reshape(self.h, self.w, -1)
        return x * np.float32([self.w / self.fixed[1], self.h / self.fixed[0]]) if is_flow else x


def _bilinear(fmap, x, y, H, W):
    """Samples (C, h, w) ``fmap`` at image pixels (x, y) of an H x W image as XFeat does -> (C, N)."""
    _, h, w = fmap.shape
    fx = np.clip(x * (w / (W - 1)) - 0.5, 0, w - 1)
    fy = np.clip(y * (h / (H - 1)) - 0.5, 0, h - 1)
    x0, y0 = np.minimum(fx.astype(int), w - 2), np.minimum(fy.astype(int), h - 2)
    ax, ay = fx - x0, fy - y0
    return (fmap[:, y0, x0] * ((1 - ax) * (1 - ay)) + fmap[:, y0, x0 + 1] * (ax * (1 - ay))
            + fmap[:, y0 + 1, x0] * ((1 - ax) * ay) + fmap[:, y0 + 1, x0 + 1] * (ax * ay))


def _template_arrays(template: Template, crop_bgr):
    tpl, crop = as_bgr(template.bgr, "template.bgr"), as_bgr(crop_bgr, "crop_bgr")
    mask = np.asarray(template.mask).astype(bool)
    if mask.shape != tpl.shape[:2]:
        raise InvalidInputError(f"template.mask: shape {mask.shape} differs from template.bgr {tpl.shape[:2]}")
    return tpl, mask, crop


XFEAT_CONTRACT = ("XFeat backbone: input 'image' (N,1,H,W) float32 gray in [0,1], H,W multiples of 32; outputs "
                  "'feats' (N,64,H/8,W/8), 'keypoints' (N,65,H/8,W/8), 'heatmap' (N,1,H/8,W/8) "
                  "(models/export_xfeat.py)")


class XFeatMatcher(Matcher):
    """XFeat sparse keypoints (Potje et al., CVPR 2024) + mutual nearest neighbours.

    ``top_k`` keypoints per image (template keypoints only inside ``template.mask``) after 5x5
    NMS on the keypoint heatmap above ``detection_threshold``, ranked by heatmap x reliability;
    matches are mutual nearest neighbours with cosine similarity > ``min_cossim``; weight =
    cosine similarity; ``n_candidates`` = template keypoints (unmatched ones count against the
    quality score).  Keypoints are heatmap peaks refined to sub-pixel by a 3-point parabola.
    """

    name = "xfeat"

    def __init__(self, model=DEFAULT_XFEAT, top_k: int = 1024, detection_threshold: float = 0.05,
                 min_cossim: float = 0.82, nms_size: int = 5, providers="cpu", threads: int | None = None):
        self.net = OnnxSession(model, {"image": (None, 1, None, None)},
                               {"feats": (None, 64, None, None), "keypoints": (None, 65, None, None),
                                "heatmap": (None, 1, None, None)}, XFEAT_CONTRACT,
                               providers=providers, threads=threads)
        self.top_k, self.threshold, self.min_cossim = int(top_k), float(detection_threshold), float(min_cossim)
        self.kernel = np.ones((nms_size, nms_size), np.uint8)

    def detect(self, images, masks):
        """BGR uint8 images (H_i, W_i, 3) + bool masks (H_i, W_i) or None -> per image (xy (K, 2)
        float32 px, unit descriptors (K, 64) float32, scores (K,) float32); one batched network run."""
        Hp, Wp = (-(-max(im.shape[i] for im in images) // 32) * 32 for i in (0, 1))
        gray = np.full((1, 3), 1 / 765, np.float32)  # mean of the channels, in [0, 1]
        batch = np.stack([cv2.copyMakeBorder(cv2.transform(im.astype(np.float32), gray), 0, Hp - im.shape[0],
                                             0, Wp - im.shape[1], cv2.BORDER_REPLICATE) for im in images])
        out = self.net.run({"image": batch[:, None]})
        res = []
        for b, (im, mask) in enumerate(zip(images, masks)):
            logits = out["keypoints"][b]
            e = np.exp(logits - logits.max(axis=0))
            p = e[:64] / e.sum(axis=0)
            h8, w8 = p.shape[1:]
            heat = np.ascontiguousarray(p.reshape(8, 8, h8, w8).transpose(2, 0, 3, 1).reshape(h8 * 8, w8 * 8))
            peak = (heat == cv2.dilate(heat, self.kernel)) & (heat > self.threshold)
            peak = peak[:im.shape[0], :im.shape[1]]
            if mask is not None:
                peak &= mask
            ys, xs = np.nonzero(peak)
            score = heat[ys, xs] * _bilinear(out["heatmap"][b], xs, ys, Hp, Wp)[0]
            keep = np.argsort(-score, kind="stable")[:self.top_k]
            xs, ys, score = xs[keep], ys[keep], score[keep]
            f = out["feats"][b]
            d = _bilinear(f / np.maximum(np.linalg.norm(f, axis=0), 1e-12), xs, ys, Hp, Wp).T
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
            hp, x1, y1 = np.pad(heat, 1, mode="edge"), xs + 1, ys + 1  # sub-pixel: parabola through 3 samples
            c = 2 * hp[y1, x1]
            dx = (hp[y1, x1 + 1] - hp[y1, x1 - 1]) / (2 * np.maximum(c - hp[y1, x1 - 1] - hp[y1, x1 + 1], 1e-9))
            dy = (hp[y1 + 1, x1] - hp[y1 - 1, x1]) / (2 * np.maximum(c - hp[y1 - 1, x1] - hp[y1 + 1, x1], 1e-9))
            xy = np.stack([xs + np.clip(dx, -0.5, 0.5), ys + np.clip(dy, -0.5, 0.5)], 1)
            res.append((xy.astype(np.float32), d.astype(np.float32), score.astype(np.float32)))
        return res

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        tpl, mask, crop = _template_arrays(template, crop_bgr)
        (k0, d0, _), (k1, d1, _) = self.detect([tpl, crop], [mask, None])
        if not len(k0) or not len(k1):
            return Matches.empty()
        sim = cv2.gemm(d0, d1, 1.0, None, 0.0, flags=cv2.GEMM_2_T)  # not numpy @: OpenBLAS spin slows ORT
        j, i0 = sim.argmax(axis=1), np.arange(len(k0))
        s = sim[i0, j]
        ok = (sim.argmax(axis=0)[j] == i0) & (s > self.min_cossim)
        return Matches(k0[ok], k1[j[ok]], np.clip(s[ok], 1e-6, 1.0).astype(np.float32), n_candidates=len(k0))


FLOW_CONTRACT = ("optical flow: inputs 'image0', 'image1' (N,3,H,W) float32 RGB in [0,1], H,W multiples of 8; "
                 "output 'flow' (N,2,H,W) float32 pixels image0->image1 (gotrack_cv/learned.py, models/README.md)")


class OnnxFlow(FlowBackend):
    """Dense flow from an ONNX model following the optical-flow contract (module docstring)."""

    name = "onnx"

    def __init__(self, model=None, providers="cpu", threads: int | None = None):
        self.net = OnnxSession(model, {"image0": (None, 3, None, None), "image1": (None, 3, None, None)},
                               {"flow": (None, 2, None, None)}, FLOW_CONTRACT, providers=providers, threads=threads)
        self.fixed = self.net.fixed_hw("image0")

    def calc(self, img0, img1):
        a, b = as_bgr(img0, "img0"), as_bgr(img1, "img1")
        if a.shape != b.shape:
            raise InvalidInputError(f"flow: image sizes differ: {a.shape[:2]} vs {b.shape[:2]}")
        fit = _Fit(a.shape[:2], self.fixed, 8)
        feeds = {k: (fit(cv2.cvtColor(im, cv2.COLOR_BGR2RGB)).astype(np.float32) / 255).transpose(2, 0, 1)[None]
                 for k, im in (("image0", a), ("image1", b))}
        return fit.back(self.net.run(feeds)["flow"][0], is_flow=True)


GOTRACK_CONTRACT = ("GoTrack flow+visibility: inputs 'template', 'crop' (N,3,H,W) float32 RGB ImageNet-normalised "
                    "(DINOv2), optional 'template_mask' (N,1,H,W) in {0,1}; outputs 'flow' (N,2,H,W) template->crop "
                    "pixels, 'visibility_logits' (N,1,H,W) (gotrack_cv/learned.py, models/README.md)")


class OnnxFlowVisibilityMatcher(Matcher):
    """The paper's correspondence step with a user-supplied ONNX network (GoTrack contract, module docstring).

    Keeps template pixels inside the mask with sigmoid(visibility) > ``tau_v``, weight =
    sigmoid(visibility), a random subset of at most ``max_matches`` (generator seeded by ``seed``).
    """

    name = "onnx"

    def __init__(self, model=None, tau_v: float = 0.3, max_matches: int = 10000, multiple: int = 14,
                 seed: int = 0, providers="cpu", threads: int | None = None):
        img = (None, 3, None, None)
        self.net = OnnxSession(model, {"template": img, "crop": img, "template_mask": (None, 1, None, None)},
                               {"flow": (None, 2, None, None), "visibility_logits": (None, 1, None, None)},
                               GOTRACK_CONTRACT, optional=("template_mask",), providers=providers, threads=threads)
        self.fixed = self.net.fixed_hw("template")
        self.tau_v, self.max_matches, self.multiple = float(tau_v), int(max_matches), int(multiple)
        self.rng = np.random.default_rng(seed)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        tpl, mask, crop = _template_arrays(template, crop_bgr)
        if crop.shape != tpl.shape:
            raise InvalidInputError(f"crop_bgr: shape {crop.shape} differs from template.bgr {tpl.shape}")
        fit = _Fit(tpl.shape[:2], self.fixed, self.multiple)

        def norm(bgr):
            rgb = fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)).astype(np.float32) / 255
            return ((rgb - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]

        out = self.net.run({"template": norm(tpl), "crop": norm(crop),
                            "template_mask": fit(mask.astype(np.float32), nearest=True, zero=True)[None, None]})
        flow = fit.back(out["flow"][0], is_flow=True)
        vis = 1.0 / (1.0 + np.exp(-fit.back(out["visibility_logits"][0])[..., 0]))
        ys, xs = np.nonzero(mask & (vis > self.tau_v))
        if len(ys) > self.max_matches:
            sel = np.sort(self.rng.choice(len(ys), self.max_matches, replace=False))
            ys, xs = ys[sel], xs[sel]
        txy = np.stack([xs, ys], 1).astype(np.float32)
        return Matches(txy, txy + flow[ys, xs], vis[ys, xs].astype(np.float32))


register_matcher("xfeat", XFeatMatcher)
register_matcher("onnx", OnnxFlowVisibilityMatcher)
register_matcher("xfeat+flow", lambda **kw: CombinedMatcher(("xfeat", "flow"), **kw))
register_flow("onnx", OnnxFlow)
