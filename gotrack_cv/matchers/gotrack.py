"""``matcher="gotrack"``: the project's GoTrack network (DINOv2 encoder + trained decoder,
:mod:`gotrack_cv.learned.gotrack`) proposes, classical flow makes precise (issue 32).

The network's dense flow (one 14 px patch coarse, but not bound to the small motions of a
coarse-to-fine flow) starts OpenCV's DIS both ways: template -> crop from the network's flow
(:func:`fill_flow` extends it off the mask), crop -> template from its inverse
(:func:`invert_flow`).  DIS from zero (the classical matcher's flow) runs too, and each template
pixel keeps whichever of the two flows weighs more.  The rest is
:class:`~gotrack_cv.matchers.flow.FlowMatcher`'s: textured template pixels on a grid, weight =
forward-backward consistency x appearance NCC, here times the network's visibility, and the
network-started flow counts only where DIS moved it at most ``max_correction`` px away from the
network's proposal (else the two disagree and that candidate is dropped).
Pixels the matcher considered but rejected count as outliers in q (``n_candidates``), so the
refiner's q is an agreement score of three independent checks, not the decoder's confidence.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from ..core.flow import DISFlow
from ..learned.gotrack import GoTrackNet
from .base import Template, checked_arrays, make_params
from .flow import FlowMatcher

FILL_SIGMA = 8.0  # px: Gaussian of the normalised convolution that extends a flow off its mask


def fill_flow(flow: np.ndarray, mask: np.ndarray, sigma: float = FILL_SIGMA) -> np.ndarray:
    """``flow`` (H, W, 2) kept on ``mask`` and extended smoothly elsewhere (normalised
    convolution; the median flow of the mask where nothing is near; zeros for an empty mask)."""
    out = np.where(np.isfinite(flow), flow, 0.0).astype(np.float32)
    m = (mask & np.isfinite(flow).all(-1)).astype(np.float32)
    if not m.any():
        return np.zeros_like(out)
    num = cv2.GaussianBlur(out * m[..., None], (0, 0), sigma)
    den = cv2.GaussianBlur(m, (0, 0), sigma)[..., None]
    smooth = np.where(den > 1e-3, num / np.maximum(den, 1e-6), np.median(out[m > 0], 0))
    return np.where(m[..., None] > 0, out, smooth).astype(np.float32)


def invert_flow(flow: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The backward flow (crop -> template) of a forward ``flow`` given on ``mask``: each masked
    pixel u casts -flow(u) at round(u + flow(u)) (averaged where several land), then
    :func:`fill_flow` fills the rest."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask & np.isfinite(flow).all(-1))
    f = flow[ys, xs]
    xc, yc = np.round(xs + f[:, 0]).astype(int), np.round(ys + f[:, 1]).astype(int)
    inside = (xc >= 0) & (yc >= 0) & (xc < W) & (yc < H)
    idx = yc[inside] * W + xc[inside]
    acc = np.zeros((H * W, 2), np.float64)
    np.add.at(acc, idx, -f[inside])
    cnt = np.bincount(idx, minlength=H * W).astype(np.float64)
    hit = cnt > 0
    acc[hit] /= cnt[hit, None]
    return fill_flow(acc.reshape(H, W, 2).astype(np.float32), hit.reshape(H, W))


class GoTrackMatcher(FlowMatcher):
    """Network proposals refined by DIS, weighted by three checks (module docstring).  Its
    ``Params`` are :class:`FlowMatcher`'s (``flow`` must be a DIS backend: it is started from the
    network's flow) plus the network's.  Where the network's outputs are not finite, its
    visibility counts 0, so no match survives at those pixels."""

    name = "gotrack"

    @dataclass
    class Params(FlowMatcher.Params):
        model: object = None  # decoder ONNX (None: the shipped models/gotrack_decoder.onnx)
        encoder: object = None  # DINOv2 ONNX path or Encoder (None: what `gotrack-cv models fetch dinov2` fetched and cut)
        max_correction: float = 14.0  # px: refined flow further than this from the network's is rejected
        visibility_prior: bool = True  # weights times the network's visibility (False: agreement gate only)
        providers: object = "cpu"  # onnxruntime providers: "cpu", "cuda", "tensorrt", "auto" or a list
        threads: int | None = None  # onnxruntime intra-op threads (None: its default)

    def __init__(self, params: "GoTrackMatcher.Params | None" = None, **overrides):
        p = make_params(self.Params, params, overrides, "gotrack")
        if not p.max_correction > 0:
            raise InvalidInputError(f"gotrack: max_correction must be > 0 px, got {p.max_correction}")
        super().__init__(p)
        if not isinstance(self.flow, DISFlow):
            raise InvalidInputError(f"gotrack: flow must be a DIS backend (dis, dis_fast, dis_medium, ...) that "
                                    f"can start from the network's flow, got {p.flow!r}")
        self.net = GoTrackNet(p.model, p.encoder, p.providers, p.threads)
        self._last: tuple = (None, None)  # (key of the inputs, prediction)

    def predict(self, template: Template, crop_bgr: np.ndarray):
        """The network's dense :class:`~gotrack_cv.learned.gotrack.Prediction` for this pair and
        the template mask (the last pair's is reused)."""
        tpl, mask, crop = checked_arrays(template, crop_bgr)
        if crop.shape != tpl.shape:
            raise InvalidInputError(f"crop_bgr: shape {crop.shape} differs from template.bgr {tpl.shape}")
        key = hashlib.blake2b(tpl.tobytes() + np.packbits(mask).tobytes() + crop.tobytes(), digest_size=16).digest()
        if self._last[0] != key:
            self._last = (key, self.net.predict(tpl, mask, crop))
        return self._last[1], mask

    def dense_flow(self, template, crop_bgr, a, b):
        """Per pixel the better-weighted of two DIS flows: started from zero (the classical
        matcher's) and from the network's flow, the latter gated by agreement with the network;
        both weights times the network's visibility (``visibility_prior``)."""
        pred, mask = self.predict(template, crop_bgr)
        p = self.params
        readable = np.isfinite(pred.flow).all(-1) & np.isfinite(pred.visibility)
        net = np.where(readable[..., None], pred.flow, 0.0).astype(np.float32)
        f0, w0 = super().dense_flow(template, crop_bgr, a, b)
        f1 = self.flow.dis.calc(a, b, fill_flow(net, mask & readable))
        w1 = self.consistency(template, crop_bgr, f1, self.flow.dis.calc(b, a, invert_flow(net, mask & readable)))
        w1 = w1 * (readable & (np.linalg.norm(f1 - net, axis=2) <= p.max_correction))
        if p.visibility_prior:
            vis = np.where(readable, pred.visibility, 0.0)
            w0, w1 = w0 * vis, w1 * vis
        pick = w1 > w0
        return np.where(pick[..., None], f1, f0), np.where(pick, w1, w0).astype(np.float32)
