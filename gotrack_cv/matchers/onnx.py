"""The paper's correspondence network (flow + visibility) from a user-supplied ONNX model
(gotrack_cv/learned/onnx.py describes the contract)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from ..learned.onnx import FitToModel, OnnxSession
from .base import Matcher, Matches, Template, checked_arrays, make_params

IMAGENET_MEAN = np.float32([0.485, 0.456, 0.406])  # DINOv2's input normalisation
IMAGENET_STD = np.float32([0.229, 0.224, 0.225])

GOTRACK_CONTRACT = ("GoTrack flow+visibility: inputs 'template', 'crop' (N,3,H,W) float32 RGB ImageNet-normalised "
                    "(DINOv2), optional 'template_mask' (N,1,H,W) in {0,1}; outputs 'flow' (N,2,H,W) template->crop "
                    "pixels, 'visibility_logits' (N,1,H,W) (gotrack_cv/learned/onnx.py, models/README.md)")


class OnnxFlowVisibilityMatcher(Matcher):
    """The paper's correspondence step with a user-supplied ONNX network (GoTrack contract, module docstring).

    Keeps template pixels inside the mask with sigmoid(visibility) > ``tau_v``, weight =
    sigmoid(visibility), a random subset of at most ``max_matches`` (generator seeded by ``seed``).
    """

    name = "onnx"

    @dataclass
    class Params:
        model: object = None  # path of the ONNX network (required)
        tau_v: float = 0.3  # template pixels with sigmoid(visibility) <= tau_v are dropped (the paper's value)
        max_matches: int = 10000  # random subset above this many matches
        multiple: int = 14  # inputs of a dynamic-size model are padded to multiples of this (the ViT patch)
        seed: int = 0  # random generator seed of the subset
        providers: object = "cpu"  # onnxruntime providers: "cpu", "cuda", "tensorrt", "auto" or a list
        threads: int | None = None  # onnxruntime intra-op threads (None: its default)

    def __init__(self, params: "OnnxFlowVisibilityMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "onnx")
        img = (None, 3, None, None)
        self.net = OnnxSession(p.model, {"template": img, "crop": img, "template_mask": (None, 1, None, None)},
                               {"flow": (None, 2, None, None), "visibility_logits": (None, 1, None, None)},
                               GOTRACK_CONTRACT, optional=("template_mask",), providers=p.providers,
                               threads=p.threads)
        self.fixed = self.net.fixed_hw("template")
        self.rng = np.random.default_rng(p.seed)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        tpl, mask, crop = checked_arrays(template, crop_bgr)
        if crop.shape != tpl.shape:
            raise InvalidInputError(f"crop_bgr: shape {crop.shape} differs from template.bgr {tpl.shape}")
        fit = FitToModel(tpl.shape[:2], self.fixed, self.params.multiple)

        def norm(bgr):
            rgb = fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)).astype(np.float32) / 255
            return ((rgb - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]

        out = self.net.run({"template": norm(tpl), "crop": norm(crop),
                            "template_mask": fit(mask.astype(np.float32), nearest=True, zero=True)[None, None]})
        flow = fit.back(out["flow"][0], is_flow=True)
        vis = 1.0 / (1.0 + np.exp(-fit.back(out["visibility_logits"][0])[..., 0]))
        ys, xs = np.nonzero(mask & (vis > self.params.tau_v))
        if len(ys) > self.params.max_matches:
            sel = np.sort(self.rng.choice(len(ys), self.params.max_matches, replace=False))
            ys, xs = ys[sel], xs[sel]
        txy = np.stack([xs, ys], 1).astype(np.float32)
        return Matches(txy, txy + flow[ys, xs], vis[ys, xs].astype(np.float32))
