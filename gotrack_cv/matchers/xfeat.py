"""XFeat sparse keypoints + mutual nearest neighbours, run by onnxruntime (gotrack_cv/learned/onnx.py
describes the model contract)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..learned.onnx import OnnxSession, shipped_model
from .base import Matcher, Matches, Template, checked_arrays, make_params


def _bilinear(fmap, x, y, H, W):
    """Samples (C, h, w) ``fmap`` at image pixels (x, y) of an H x W image as XFeat does -> (C, N)."""
    _, h, w = fmap.shape
    fx = np.clip(x * (w / (W - 1)) - 0.5, 0, w - 1)
    fy = np.clip(y * (h / (H - 1)) - 0.5, 0, h - 1)
    x0, y0 = np.minimum(fx.astype(int), w - 2), np.minimum(fy.astype(int), h - 2)
    ax, ay = fx - x0, fy - y0
    return (fmap[:, y0, x0] * ((1 - ax) * (1 - ay)) + fmap[:, y0, x0 + 1] * (ax * (1 - ay))
            + fmap[:, y0 + 1, x0] * ((1 - ax) * ay) + fmap[:, y0 + 1, x0 + 1] * (ax * ay))


XFEAT_CONTRACT = ("XFeat backbone: input 'image' (N,1,H,W) float32 gray in [0,1], H,W multiples of 32; outputs "
                  "'feats' (N,64,H/8,W/8), 'keypoints' (N,65,H/8,W/8), 'heatmap' (N,1,H/8,W/8) "
                  "(tools/export_xfeat.py)")


class XFeatMatcher(Matcher):
    """XFeat sparse keypoints (Potje et al., CVPR 2024) + mutual nearest neighbours.

    ``top_k`` keypoints per image (template keypoints only inside ``template.mask``) after 5x5
    NMS on the keypoint heatmap above ``detection_threshold``, ranked by heatmap x reliability;
    matches are mutual nearest neighbours with cosine similarity > ``min_cossim``; weight =
    cosine similarity; ``n_candidates`` = template keypoints (unmatched ones count against the
    quality score).  Keypoints are heatmap peaks refined to sub-pixel by a 3-point parabola.
    """

    name = "xfeat"

    @dataclass
    class Params:
        model: object = None  # path of the XFeat ONNX model (None: the shipped models/xfeat.onnx)
        top_k: int = 1024  # keypoints kept per image, best heatmap x reliability first
        detection_threshold: float = 0.05  # keypoint heatmap peaks below this are ignored
        min_cossim: float = 0.82  # mutual nearest neighbours with a lower cosine similarity are dropped
        nms_size: int = 5  # px: non-maximum suppression window on the keypoint heatmap
        providers: object = "cpu"  # onnxruntime providers: "cpu", "cuda", "tensorrt", "auto" or a list
        threads: int | None = None  # onnxruntime intra-op threads (None: its default)

    def __init__(self, params: "XFeatMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "xfeat")
        model = shipped_model("xfeat.onnx") if p.model is None else p.model
        self.net = OnnxSession(model, {"image": (None, 1, None, None)},
                               {"feats": (None, 64, None, None), "keypoints": (None, 65, None, None),
                                "heatmap": (None, 1, None, None)}, XFEAT_CONTRACT,
                               providers=p.providers, threads=p.threads)
        self.kernel = np.ones((p.nms_size, p.nms_size), np.uint8)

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
            peak = (heat == cv2.dilate(heat, self.kernel)) & (heat > self.params.detection_threshold)
            peak = peak[:im.shape[0], :im.shape[1]]
            if mask is not None:
                peak &= mask
            ys, xs = np.nonzero(peak)
            score = heat[ys, xs] * _bilinear(out["heatmap"][b], xs, ys, Hp, Wp)[0]
            keep = np.argsort(-score, kind="stable")[:self.params.top_k]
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
        tpl, mask, crop = checked_arrays(template, crop_bgr)
        (k0, d0, _), (k1, d1, _) = self.detect([tpl, crop], [mask, None])
        if not len(k0) or not len(k1):
            return Matches.empty()
        sim = cv2.gemm(d0, d1, 1.0, None, 0.0, flags=cv2.GEMM_2_T)  # not numpy @: OpenBLAS spin slows ORT
        j, i0 = sim.argmax(axis=1), np.arange(len(k0))
        s = sim[i0, j]
        ok = (sim.argmax(axis=0)[j] == i0) & (s > self.params.min_cossim)
        return Matches(k0[ok], k1[j[ok]], np.clip(s[ok], 1e-6, 1.0).astype(np.float32), n_candidates=len(k0))
