"""``matcher="gotrack"``: the project's GoTrack network (DINOv2 encoder + trained decoder,
:mod:`gotrack_cv.learned.gotrack`) as a template -> crop matcher.

Template pixels inside the mask with visibility > ``tau_v`` become matches u_t -> u_t + flow(u_t)
with weight w = visibility (the paper's; ``weight="visibility*certainty"`` multiplies in the
decoder's certainty).  The refiner lifts them with the template depth and runs the paper's
RANSAC-PnP; its quality q = inlier weight / total weight is then exactly the paper's q
(``n_candidates`` is left 0: no rejected pixels count as outliers).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from ..core.errors import InvalidInputError
from ..learned.gotrack import GoTrackNet
from .base import Matcher, Matches, Template, checked_arrays, make_params

WEIGHTS = ("visibility", "visibility*certainty")


class GoTrackMatcher(Matcher):
    """The GoTrack network's correspondences (module docstring).  A crop the network cannot read
    (non-finite outputs) gives no matches, so the registration fails with ok=False."""

    name = "gotrack"

    @dataclass
    class Params:
        model: object = None  # decoder ONNX (None: the shipped models/gotrack_decoder.onnx)
        encoder: object = None  # DINOv2 ONNX path or Encoder (None: the one `gotrack-cv models fetch dinov2` fetched)
        tau_v: float = 0.3  # template pixels with visibility <= tau_v are dropped (the paper's value)
        weight: str = "visibility"  # match weight: "visibility" (the paper's) or "visibility*certainty"
        max_matches: int = 10000  # random subset above this many matches
        seed: int = 0  # random generator seed of the subset
        providers: object = "cpu"  # onnxruntime providers: "cpu", "cuda", "tensorrt", "auto" or a list
        threads: int | None = None  # onnxruntime intra-op threads (None: its default)

    def __init__(self, params: "GoTrackMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "gotrack")
        if p.weight not in WEIGHTS:
            raise InvalidInputError(f"gotrack: weight must be one of {WEIGHTS}, got {p.weight!r}")
        self.net = GoTrackNet(p.model, p.encoder, p.providers, p.threads)
        self.rng = np.random.default_rng(p.seed)
        self._last: tuple = (None, None)  # (key of the inputs, prediction): the refiner asks twice at its start

    def predict(self, template: Template, crop_bgr: np.ndarray):
        """The network's dense :class:`~gotrack_cv.learned.gotrack.Prediction` for this pair."""
        tpl, mask, crop = checked_arrays(template, crop_bgr)
        if crop.shape != tpl.shape:
            raise InvalidInputError(f"crop_bgr: shape {crop.shape} differs from template.bgr {tpl.shape}")
        key = hashlib.blake2b(tpl.tobytes() + np.packbits(mask).tobytes() + crop.tobytes(), digest_size=16).digest()
        if self._last[0] != key:
            self._last = (key, self.net.predict(tpl, mask, crop))
        return self._last[1], mask

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        pred, mask = self.predict(template, crop_bgr)
        p = self.params
        w = pred.visibility * pred.certainty if p.weight == "visibility*certainty" else pred.visibility
        good = np.isfinite(pred.flow).all(-1) & np.isfinite(w)
        ys, xs = np.nonzero(mask & good & (pred.visibility > p.tau_v))
        if len(ys) > p.max_matches:
            sel = np.sort(self.rng.choice(len(ys), p.max_matches, replace=False))
            ys, xs = ys[sel], xs[sel]
        txy = np.stack([xs, ys], 1).astype(np.float32)
        out = Matches(txy, txy + pred.flow[ys, xs], w[ys, xs].astype(np.float32))
        out.flow, out.visibility = pred.flow, np.where(mask, pred.visibility, 0.0).astype(np.float32)
        return out
