"""A learned pose score: agreement of DINOv2 patch features between the model rendered at a pose
and the photo, inside the rendered silhouette (docs/METHOD.md, section "The DINOv2 stage").

No training: the mean cosine similarity of block-8 tokens of the render and of the photo, over the
patches that the rendered silhouette covers; a right pose puts the same object parts under the same
patches.  Measured as a re-ranker of the estimator's refined hypotheses (benchmarks/estimate_real.py)
and as a success detector for the refiner (benchmarks/refine_real.py --learned-score); neither won
consistently (docs/BENCHMARKS.md), so no default and no setting uses it: it is a tool to score poses with.
"""
from __future__ import annotations

import numpy as np

from ..core.camera import Camera, as_bgr
from ..core.crop import VirtualCrop, make_crop
from ..core.model import ObjectModel
from ..core.render import Light, RaycastRenderer
from ..learned.dinov2 import PATCH, Encoder


class FeatureAgreement:
    """``score(image, poses)`` -> (P,) mean cosine in [-1, 1] of render and photo tokens inside the
    silhouette (-1 where the silhouette covers fewer than ``min_patches`` patches).

    ``encoder``: a :class:`~gotrack_cv.learned.dinov2.Encoder` (default: the fetched model, block 8);
    ``crop_px``: the crop side (multiple of 14); ``min_coverage``: share of a patch's pixels on the
    rendered object for it to count.
    """

    def __init__(self, model: ObjectModel, camera: Camera, encoder: Encoder | None = None, crop_px: int = 224,
                 min_coverage: float = 0.5, min_patches: int = 4, light: Light | None = None):
        self.model, self.camera = model, camera
        self.encoder = encoder or Encoder(block=8)
        self.crop_px, self.min_coverage, self.min_patches = crop_px, min_coverage, min_patches
        self.renderer = RaycastRenderer(model, light=light or Light(), background=(0, 0, 0))

    def score(self, image, poses, crop: VirtualCrop | None = None, crop_img: np.ndarray | None = None) -> np.ndarray:
        """Scores of ``poses`` (4x4 model->camera each) in ``image``; all share one crop: ``crop``
        (with its warped image ``crop_img``), else the object crop at the first pose."""
        if crop is None:
            img = as_bgr(image, "image", self.camera)
            crop = make_crop(self.model, poses[0], self.camera, size=self.crop_px)
            crop_img = crop.warp(img)
        S = crop.camera.width
        rows, cols = S // PATCH, S // PATCH
        renders = [self.renderer.render(crop.pose_to_crop(T), crop.camera) for T in poses]
        tok = self.encoder.encode(np.stack([crop_img[:rows * PATCH, :cols * PATCH]] +
                                           [r.bgr[:rows * PATCH, :cols * PATCH] for r in renders])).tokens
        tok = tok / np.maximum(np.linalg.norm(tok, axis=-1, keepdims=True), 1e-6)
        out = np.full(len(poses), -1.0)
        for i, r in enumerate(renders):
            cov = r.mask[:rows * PATCH, :cols * PATCH].reshape(rows, PATCH, cols, PATCH).mean((1, 3)).ravel()
            on = cov >= self.min_coverage
            if on.sum() >= self.min_patches:
                out[i] = float((tok[0][on] * tok[i + 1][on]).sum(1).mean())
        return out
