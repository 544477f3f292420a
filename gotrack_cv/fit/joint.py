"""The refiner's joint fit for real photographs (docs/METHOD.md, section Refinement on real
photographs): ONE robust Gauss-Newton optimisation (:func:`gotrack_cv.fit.optimize.fit`) over

- the region cue (:class:`gotrack_cv.cues.region.RegionModality`: foreground/background colour
  statistics along lines normal to the projected contour, learned at the start pose),
- the edge cue (:class:`gotrack_cv.cues.edges.EdgeModality`: the projected silhouette against image
  edges of the predicted orientation),
- optionally the matcher's 2D-3D correspondences of one model-to-frame registration as a
  :class:`gotrack_cv.cues.points.PointModality` with a low weight and a Huber loss,

coarse to fine over ``scales`` (wide basin first, precision last), with ICG-style per-step
Tikhonov damping so that weakly observed directions (depth, rotation of round objects) move little.
None of the cues compares the rendered appearance with the photo's, so a grey CAD model of a
textured object and a render-to-photo gap cost little.

:meth:`JointFit.start` binds the image (one :class:`~gotrack_cv.cues.base.Frame`, converted once and
shared by the cues); :meth:`JointFit.score` is the number the refiner thresholds for ``ok`` and compares at the start
and final poses (do no harm): by default the contour orientation agreement
(:meth:`JointFit.contour_agreement`, LINE-2D-like: the share of the rendered silhouette's boundary
pixels that have a photo edge of the same orientation within ``score_spread_px``), measured against
the region and interior-edge scores on LM-O (docs/METHOD.md, section Refinement on real photographs).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.camera import Camera
from ..cues.edges import EdgeModality, EdgeParams
from ..core.model import ObjectModel
from ..cues.base import Frame, as_frame
from ..cues.points import PointModality
from .optimize import FitParams, fit
from ..cues.region import RegionModality, RegionParams
from ..core.render import RaycastRenderer


@dataclass
class JointParams:
    """Settings of :class:`JointFit` (the ``joint`` method of :class:`gotrack_cv.JointRefiner`)."""

    scales: tuple = (8, 4, 2, 1)          # search-line spacing (px) per pass, coarse to fine
    iterations_per_scale: int = 2         # Gauss-Newton steps per scale
    region_weight: float = 1.0            # weight of the region cue (0: off)
    edge_weight: float = 1.0              # weight of the edge cue (0: off)
    registrations: int = 2                # render -> match -> PnP registrations from the fitted pose (0: none)
    point_weight: float = 1.0             # weight of their PnP inliers in a fine refit from the fitted pose (0: no refit) ...
    trusted_point_weight: float = 5.0     # ... and from the registration's pose after one with q >= trust_q (textured models)
    refit_scales: tuple = (2, 1)          # scales of that refit ...
    refit_iterations: int = 3             # ... and its Gauss-Newton steps per scale
    point_huber_px: float = 2.0           # Huber threshold of those correspondences (px)
    step_rot: float = 1000.0              # per-step Tikhonov damping of rotation (1 / rad^2) ...
    step_trans: float = 2e4               # ... and of translation (1 / diameter^2), as ICG's
    refit_min_q: float = 0.1              # refit only when the registrations' q reaches this (else: matches are noise)
    trust_q: float = 0.3                  # from this q on (textured models), the refit is kept unless it scores ...
    refit_tolerance: float = 0.15         # ... this much below the best candidate (the ranking score)
    score_weights: tuple = (1.0, 0.0, 0.0)  # score = weighted mean of (contour agreement, region, interior edge) scores
    score_spread_px: int = 2              # contour agreement: a photo edge within this many px counts
    score_bins: int = 8                   # ... orientation bins over 180 deg (the edge's bin or its nearest neighbour)
    region: RegionParams = field(default_factory=RegionParams)   # region cue settings
    edges: EdgeParams = field(default_factory=EdgeParams)        # edge cue settings


@dataclass
class ScoreTerms:
    """The score's terms at one pose, each in [0, 1] (None: not measured, or undefined there):
    ``contour`` the contour orientation agreement (:meth:`JointFit.contour_agreement`), ``region``
    the region cue's score (:meth:`gotrack_cv.cues.region.RegionModality.score`), ``interior`` the share
    of the model's texture edges the photo repeats (:meth:`gotrack_cv.cues.edges.EdgeModality.interior_score`;
    None for models without texture edges)."""

    contour: float | None = None
    region: float | None = None
    interior: float | None = None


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
        self.frame: Frame | None = None        # the image of the current fit (start)
        self._bins: np.ndarray | None = None   # contour agreement's spread orientation maps of that image

    def start(self, image, pose: np.ndarray) -> Frame:
        """Take ``image`` (BGR or grey uint8 of the camera's size, or a Frame of it) for every later
        call, with the edge cue's gradients around the object at ``pose``, and learn the region
        cue's colour statistics at ``pose``; returns the :class:`~gotrack_cv.cues.base.Frame`."""
        roi = self.edges.roi_around(pose, self.params.edges.search * max(self.params.scales) + 4)
        self.frame = Frame(image.image if isinstance(image, Frame) else image, self.camera, roi=roi)
        self.region.start(self.frame, pose)
        self._bins = None
        return self.frame

    def _orientation_maps(self) -> np.ndarray:
        """(bins, H, W) bool over the edge cue's region of interest: where a photo edge (colour
        gradient of at least ``EdgeParams.min_contrast``, no blur beyond the cue's scale 1) of each
        orientation bin lies within ``score_spread_px`` (LINE-2D's spread)."""
        if self._bins is None:
            p = self.params
            g = self.edges.gradients(self.frame, 1.0)
            ang = np.mod(np.arctan2(g[..., 1], g[..., 0]), np.pi)
            b = np.minimum((ang * (p.score_bins / np.pi)).astype(np.int32), p.score_bins - 1)
            strong = np.hypot(g[..., 0], g[..., 1]) >= p.edges.min_contrast
            k = np.ones((2 * p.score_spread_px + 1,) * 2, np.uint8)
            self._bins = np.stack([cv2.dilate(((b == i) & strong).astype(np.uint8), k) > 0
                                   for i in range(p.score_bins)])
        return self._bins

    def contour_agreement(self, pose: np.ndarray, mask: np.ndarray | None = None) -> float:
        """Share in [0, 1] of the boundary pixels of the silhouette rendered at ``pose`` that have a
        photo edge of the same orientation (the bin of the silhouette's normal or its nearest
        neighbour bin, either polarity) within ``score_spread_px`` (0 when the object is not in
        view).  Orientation, not colour, is compared, so a render-to-photo gap and a grey model
        matter little; the fit aligns the contour to edges only along the normals and with a
        robust loss, so a pose that cuts across the photo's edges keeps a low agreement.
        ``mask``: the (H, W) silhouette at ``pose`` when already rendered."""
        p = self.params
        mask = self.edges.renderer.render(pose, self.camera, roi=True).mask if mask is None else mask
        if mask.sum() < 20:
            return 0.0
        ys, xs = np.nonzero(mask)
        x0, y0 = max(xs.min() - 3, 0), max(ys.min() - 3, 0)
        m = mask[y0:ys.max() + 4, x0:xs.max() + 4].astype(np.uint8)
        border = (m - cv2.erode(m, np.ones((3, 3), np.uint8))) > 0
        blur = cv2.GaussianBlur(m.astype(np.float32), (0, 0), 1.0)
        yy, xx = np.nonzero(border)
        gx, gy = cv2.Sobel(blur, cv2.CV_32F, 1, 0)[yy, xx], cv2.Sobel(blur, cv2.CV_32F, 0, 1)[yy, xx]
        f = np.mod(np.arctan2(gy, gx), np.pi) * (p.score_bins / np.pi)
        b = np.minimum(f.astype(np.int32), p.score_bins - 1)
        nb = np.where(f - b >= 0.5, (b + 1) % p.score_bins, (b - 1) % p.score_bins)
        S = self._orientation_maps()
        o = self.edges.offset(self.frame)
        X, Y = xx + x0 - int(o[0]), yy + y0 - int(o[1])
        inside = (X >= 0) & (X < S.shape[2]) & (Y >= 0) & (Y < S.shape[1])
        X, Y = np.clip(X, 0, S.shape[2] - 1), np.clip(Y, 0, S.shape[1] - 1)
        return float(((S[b, Y, X] | S[nb, Y, X]) & inside).mean())

    def score_terms(self, pose: np.ndarray) -> ScoreTerms:
        """The terms with a non-zero weight in ``score_weights`` at ``pose`` (in the image of ``start``)."""
        wc, wr, wi = self.params.score_weights
        return ScoreTerms(self.contour_agreement(pose) if wc else None,
                          self.region.score(self.frame, pose) if wr else None,
                          self.edges.interior_score(self.frame, pose) if wi else None)

    def score(self, pose: np.ndarray, terms: ScoreTerms | None = None) -> float:
        """In [0, 1]: the ``score_weights``-weighted mean of the :class:`ScoreTerms` at ``pose``
        (``terms``: already measured there); terms that are None are left out.  In the image of
        ``start``."""
        t = terms or self.score_terms(pose)
        s = w = 0.0
        for wk, v in zip(self.params.score_weights, (t.contour, t.region, t.interior)):
            if wk and v is not None:
                s, w = s + wk * v, w + wk
        return float(s / w) if w > 0 else 0.0

    def run(self, pose: np.ndarray, points: tuple | None = None,
            scales: tuple | None = None, iterations: int | None = None, point_weight: float | None = None) -> np.ndarray:
        """Coarse-to-fine fit from ``pose`` over ``scales`` (default ``Params.scales``) with
        ``iterations`` Gauss-Newton steps per scale (default ``Params.iterations_per_scale``);
        ``points`` = (points3d, points2d, weights) adds the point cue with ``point_weight`` (default
        ``Params.point_weight``).  Returns the fitted pose (in the image of ``start``)."""
        p = self.params
        pw = p.point_weight if point_weight is None else point_weight
        fp = FitParams(iterations=iterations or p.iterations_per_scale, step_rot=p.step_rot, step_trans=p.step_trans)
        extra = []
        if points is not None and pw > 0 and len(points[0]):
            extra.append(PointModality(self.camera.K, points[0], points[1], points[2], huber_px=p.point_huber_px,
                                       weight=pw / max(len(points[0]), 1) * 100.0))
        for s in scales or p.scales:
            mods = list(extra)
            if p.region_weight > 0 and self.region.prepare(self.frame, pose, max(1, int(round(s)))):
                mods.append(self.region)
            if p.edge_weight > 0 and self.edges.prepare(self.frame, pose, s):
                mods.append(self.edges)
            if not mods:
                break
            pose = fit(mods, pose, self.model.center, self.model.diameter, fp).pose
        return pose


def fit_region(region: RegionModality, image, pose, scales=None, iterations_per_scale: int | None = None,
               fit_params: FitParams | None = None) -> np.ndarray:
    """Multi-scale region-only fit of ``region`` from ``pose`` in ``image`` (or a
    :class:`~gotrack_cv.cues.base.Frame`), its ``Params.scales`` and ``iterations_per_scale``
    unless given; returns the new 4x4 pose."""
    p, frame = region.params, as_frame(image, region.camera)
    fp = fit_params or FitParams(iterations=iterations_per_scale or p.iterations_per_scale,
                                 step_rot=p.step_rot, step_trans=p.step_trans)
    for s in scales or p.scales:
        if not region.prepare(frame, pose, s):
            break
        pose = fit([region], pose, region.model.center, region.model.diameter, fp).pose
    return pose
