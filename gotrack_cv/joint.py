"""The refiner's joint fit for real photographs (docs/METHOD.md, section Refinement on real
photographs): ONE robust Gauss-Newton optimisation (:func:`gotrack_cv.optimize.fit`) over

- the region cue (:class:`gotrack_cv.region.RegionModality`: foreground/background colour
  statistics along lines normal to the projected contour, learned at the start pose),
- the edge cue (:class:`gotrack_cv.edges.EdgeModality`: the projected silhouette against image
  edges of the predicted orientation),
- optionally the matcher's 2D-3D correspondences of one model-to-frame registration as a
  :class:`gotrack_cv.optimize.PointModality` with a low weight and a Huber loss,

coarse to fine over ``scales`` (wide basin first, precision last), with ICG-style per-step
Tikhonov damping so that weakly observed directions (depth, rotation of round objects) move little.
None of the cues compares the rendered appearance with the photo's, so a grey CAD model of a
textured object and a render-to-photo gap cost little.

:meth:`JointFit.score` is the number the refiner thresholds for ``ok`` and compares at the start
and final poses (do no harm); see :class:`JointParams` for its definition.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .edges import EdgeModality, EdgeParams
from .model import ObjectModel
from .optimize import FitParams, PointModality, fit
from .region import RegionModality, RegionParams
from .render import RaycastRenderer


@dataclass
class JointParams:
    """Settings of :class:`JointFit` (the ``joint`` method of :class:`gotrack_cv.Refiner`)."""

    scales: tuple = (8, 4, 2, 1)          # search-line spacing (px) per pass, coarse to fine
    iterations_per_scale: int = 2         # Gauss-Newton steps per scale
    region_weight: float = 1.0            # weight of the region cue (0: off)
    edge_weight: float = 1.0              # weight of the edge cue (0: off)
    registrations: int = 2                # render -> match -> PnP registrations from the fitted pose (0: none)
    point_weight: float = 1.0             # weight of their PnP inliers in a fine refit (0: no refit)
    refit_scales: tuple = (2, 1)          # scales of that refit ...
    refit_iterations: int = 3             # ... and its Gauss-Newton steps per scale
    keep_registration: bool = False       # also offer the registration's own PnP pose as a candidate
    point_huber_px: float = 2.0           # Huber threshold of those correspondences (px)
    step_rot: float = 1000.0              # per-step Tikhonov damping of rotation (1 / rad^2) ...
    step_trans: float = 2e4               # ... and of translation (1 / diameter^2), as ICG's
    score_weights: tuple = (1.0, 1.0)     # score = weighted mean of (region score, interior edge score)
    region: RegionParams = field(default_factory=RegionParams)   # region cue settings
    edges: EdgeParams = field(default_factory=EdgeParams)        # edge cue settings


class JointFit:
    """Region + edge (+ point) joint refinement of one object's pose in one image."""

    def __init__(self, model: ObjectModel, camera: Camera, params: JointParams | None = None,
                 renderer: RaycastRenderer | None = None):
        self.model, self.camera = model, camera
        self.params = p = params or JointParams()
        renderer = renderer or RaycastRenderer(model)
        self.region = RegionModality(model, camera, p.region)
        self.region.weight = p.region_weight
        self.edges = EdgeModality(model, camera, p.edges, renderer=renderer)
        self.edges.weight = p.edge_weight

    def start(self, image: np.ndarray, pose: np.ndarray) -> None:
        """Take ``image`` (validated BGR) and learn the region cue's colour statistics at ``pose``."""
        self.edges.set_image(image, self.edges.roi_around(pose, self.params.edges.search * max(self.params.scales) + 4))
        self.region.start(image, pose)

    def score(self, image: np.ndarray, pose: np.ndarray) -> float:
        """In [0, 1]: weighted mean of the region score (how distinct the colours inside and
        outside the silhouette at ``pose`` are) and the interior edge score (share of the model's
        texture edges the image repeats; left out for models without texture edges there).
        ``start`` must have run on ``image``."""
        wr, wi = self.params.score_weights
        s, w = 0.0, 0.0
        if wr:
            s, w = wr * self.region.score(image, pose), wr
        interior = self.edges.interior_score(pose) if wi else None
        if interior is not None:
            s, w = s + wi * interior, w + wi
        return float(s / w) if w > 0 else 0.0

    def run(self, image: np.ndarray, pose: np.ndarray, points: tuple | None = None,
            scales: tuple | None = None, iterations: int | None = None) -> np.ndarray:
        """Coarse-to-fine fit from ``pose`` over ``scales`` (default ``Params.scales``) with
        ``iterations`` Gauss-Newton steps per scale (default ``Params.iterations_per_scale``);
        ``points`` = (points3d, points2d, weights) adds the point cue.  Returns the fitted pose
        (``start`` must have run on ``image``)."""
        p = self.params
        fp = FitParams(iterations=iterations or p.iterations_per_scale, step_rot=p.step_rot, step_trans=p.step_trans)
        extra = []
        if points is not None and p.point_weight > 0 and len(points[0]):
            extra.append(PointModality(self.camera.K, points[0], points[1], points[2], huber_px=p.point_huber_px,
                                       weight=p.point_weight / max(len(points[0]), 1) * 100.0))
        for s in scales or p.scales:
            mods = list(extra)
            if p.region_weight > 0 and self.region.prepare(image, pose, max(1, int(round(s)))):
                mods.append(self.region)
            if p.edge_weight > 0 and self.edges.prepare(pose, s):
                mods.append(self.edges)
            if not mods:
                break
            pose = fit(mods, pose, self.model.center, self.model.diameter, fp).pose
        return pose
