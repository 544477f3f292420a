"""Pose hypotheses around a pose and the score that ranks them: one home for the joint refiner's
multi-hypothesis refinement (:class:`gotrack_cv.pose.refine.JointRefiner`), the tracker's recovery
search (:class:`gotrack_cv.tracking.search.GlobalSearch`) and the pose-from-a-box estimator
(docs/METHOD.md, section Refinement on real photographs).

- :func:`around`: a pose, optionally the same pose kept turning by a rotation, and the first of
  them turned by +-``deg`` about the camera x, y, z axes through the object's centre.
- :class:`RankScore`: how likely a pose is right in one image, in [0, 1], comparable across the
  hypotheses of one image *and* across images: a logistic model over :data:`FEATURES`, each
  measured from one silhouette render,

  - ``contour``: the contour orientation agreement (:meth:`gotrack_cv.fit.joint.JointFit.contour_agreement`),
  - ``chamfer``: mean exp(-d^2 / 2 sigma^2) over the silhouette's boundary pixels, d the distance to
    the nearest Canny edge of the photo (continuous: it does not saturate as the agreement does),
  - ``separation``: how well the silhouette separates two colour populations, with the statistics
    learned *away from any hypothesis's contour*: the foreground from the core of the start's
    silhouette, the background from a ring of the image around the object's projected bounding
    sphere (statistics learned at a wrong start pose are what limits the fit from far: issue 28),
  - ``region``: the region cue's own score (statistics learned at the start pose),
  - ``consensus``: the share of the other candidates (:meth:`RankScore.among`) that ended within
    ``agree_deg`` and ``agree_d`` object diameters of the pose: fits from different starts that
    meet are more likely at the truth than one that stays alone (no image term: it does not depend
    on how distinct the object looks, which the other terms do).

  The coefficients (:class:`ScoreParams` defaults) were fitted on LM-O development photos only by
  ``python benchmarks/fit_score.py --frames 24 --fit-frames 12 --step 2 --features contour``
  (docs/BENCHMARKS.md, section "The ranking score's features on real photographs", has every
  feature's held-out AUROC).
  Only the contour agreement weighs: no other feature, nor a logistic model over several, ranked
  better on held-out photos, and each cost the do-no-harm comparison with the start: the region
  score and the consensus favour the start and the poses near it (statistics learned there, fits
  that did not move), the chamfer tips saturated ties towards fits that are wrong in depth (5 deg
  starts: 100 -> 91 % ADD(-S) on 10 dev photos), the separation alone ranks below chance (a fit the
  region cue pulled onto some other colour boundary separates well too).  All five stay measured.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.geometry import rotated_about_center, rotation_error_deg, turned_about_center

FEATURES = ("contour", "chamfer", "separation", "region", "consensus")


def around(T: np.ndarray, center_model, deg: float, turn: np.ndarray | None = None) -> list:
    """Pose hypotheses around ``T``: ``T`` turned by ``turn`` (3x3, camera axes, about the centre:
    a motion kept up) when given, then ``T``, then the first of those turned by +-``deg`` about
    the camera x, y, z axes through the centre (none for ``deg`` <= 0): 1 (+1) (+6) poses."""
    out = [np.array(T, np.float64, copy=True)]
    if turn is not None:
        out.insert(0, turned_about_center(out[0], center_model, turn))
    return out + rotated_about_center(out[0], center_model, deg)


@dataclass
class ScoreParams:
    """Settings of :class:`RankScore` (the logistic model's coefficients: ``benchmarks/fit_score.py``)."""

    weights: tuple = (4.32, 0.0, 0.0, 0.0, 0.0)  # logistic weights of FEATURES (contour, chamfer, separation, region, consensus)
    bias: float = -2.69                    # logistic bias
    chamfer_sigma_px: float = 2.0          # chamfer: the edge distance's Gaussian sigma (px)
    band_px: int = 6                       # separation: px inside / outside the silhouette compared
    core: float = 0.5                      # separation: foreground from where the start's silhouette is this deep (share of its max depth)
    ring: tuple = (1.3, 1.8)               # separation: background from this ring (projected bounding radii about the centre)
    agree_deg: float = 5.0                 # consensus: candidates within this rotation ...
    agree_d: float = 0.05                  # ... and this centre distance (object diameters) agree


class RankScore:
    """The ranking score of poses of one object in one image (see the module docstring).

    ``RankScore(joint, pose0)`` binds the image of ``joint`` (a started
    :class:`~gotrack_cv.fit.joint.JointFit`) and learns the away-from-contour colour statistics
    around ``pose0``; :meth:`features` measures :data:`FEATURES` at a pose, :meth:`score` combines them.

    >>> rank = RankScore(joint, pose0)
    >>> best = max(hypotheses, key=rank)       # rank(pose) = rank.score(pose)
    """

    def __init__(self, joint, pose0: np.ndarray, params: ScoreParams | None = None):
        self.joint, self.params = joint, params or ScoreParams()
        p, cam, model = self.params, joint.camera, joint.model
        c = pose0[:3, :3] @ model.center + pose0[:3, 3]
        uv = cam.project(c[None])[0]
        r = model.radius * cam.K[0, 0] / max(c[2], 1e-9)
        e = r * p.ring[1] + 2
        H, W = cam.height, cam.width
        self.x0, self.y0 = int(max(0, uv[0] - e)), int(max(0, uv[1] - e))
        x1, y1 = int(min(W, uv[0] + e + 1)), int(min(H, uv[1] + e + 1))
        bgr = joint.frame.bgr[self.y0:y1, self.x0:x1]
        edges = cv2.Canny(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), 50, 150) if bgr.size else np.zeros((1, 1), np.uint8)
        self.dist = cv2.distanceTransform(np.where(edges > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, 3)
        self.bins = joint.region._bins(bgr) if bgr.size else np.zeros((1, 1), np.int32)  # the region cue's colour bins
        self.pf = self._foreground(pose0, uv - (self.x0, self.y0), r)
        self._memo: dict = {}  # pose bytes -> features (a pose is often asked twice: ranked, then reported)
        self._others: list = []  # the candidates the consensus counts (among())

    def among(self, poses) -> None:
        """The candidates the ``consensus`` feature counts agreement with (from now on)."""
        self._others = [np.asarray(P, np.float64) for P in poses if np.isfinite(P).all()]
        self._memo = {}

    def _consensus(self, pose) -> float:
        """Share of the other candidates within ``agree_deg`` and ``agree_d`` of ``pose``."""
        p, m = self.params, self.joint.model
        others = [Q for Q in self._others if not np.array_equal(Q, pose)]
        if not others:
            return 0.0
        c = pose[:3, :3] @ m.center + pose[:3, 3]
        n = sum(np.linalg.norm(Q[:3, :3] @ m.center + Q[:3, 3] - c) < p.agree_d * m.diameter
                and rotation_error_deg(Q, pose) <= p.agree_deg for Q in others)
        return n / len(others)

    def _mask(self, pose):
        """(the silhouette at ``pose`` in this score's window (bool), the full-image mask)."""
        full = self.joint.edges.renderer.render(pose, self.joint.camera, roi=True).mask
        h, w = self.bins.shape
        return np.asarray(full[self.y0:self.y0 + h, self.x0:self.x0 + w], bool), full

    def _foreground(self, pose0, uv, r) -> np.ndarray | None:
        """Foreground probability per colour bin: the foreground from the deep core of the
        silhouette at ``pose0``, the background from the ring about the projected centre ``uv``
        (window px) of ``ring`` x the projected radius ``r``; None when either is empty."""
        p = self.params
        m = self._mask(pose0)[0].astype(np.uint8)
        if m.sum() < 20:
            return None
        depth = cv2.distanceTransform(m, cv2.DIST_L2, 3)
        core = depth >= p.core * depth.max()
        yy, xx = np.mgrid[:m.shape[0], :m.shape[1]]
        d = np.hypot(xx - uv[0], yy - uv[1])
        ring = (d >= p.ring[0] * r) & (d <= p.ring[1] * r)
        if not core.any() or not ring.any():
            return None
        n = int(self.bins.max()) + 1
        hf = np.bincount(self.bins[core], minlength=n) / core.sum()
        hb = np.bincount(self.bins[ring], minlength=n) / ring.sum()
        return (hf + 1e-4) / (hf + hb + 2e-4)

    def features(self, pose: np.ndarray) -> dict:
        """:data:`FEATURES` at ``pose`` (0 where not measurable, e.g. the object not in view there)."""
        key = np.asarray(pose, np.float64).tobytes()
        if key not in self._memo:
            self._memo[key] = self._features(pose)
        return self._memo[key]

    def _features(self, pose: np.ndarray) -> dict:
        m, full = self._mask(pose)
        if m.sum() < 20:
            return dict.fromkeys(FEATURES, 0.0)
        p, m8 = self.params, m.astype(np.uint8)
        k = np.ones((3, 3), np.uint8)
        border = (m8 - cv2.erode(m8, k)) > 0
        chamfer = float(np.exp(-0.5 * (self.dist[border] / p.chamfer_sigma_px) ** 2).mean())
        sep = 0.0
        if self.pf is not None:
            kb = np.ones((2 * p.band_px + 1,) * 2, np.uint8)
            inner = m & ~(cv2.erode(m8, kb) > 0)
            outer = (cv2.dilate(m8, kb) > 0) & ~m
            if inner.any() and outer.any():
                sep = float(self.pf[self.bins[inner]].mean() - self.pf[self.bins[outer]].mean())
        j = self.joint
        f = dict(contour=j.contour_agreement(pose, full), chamfer=chamfer, separation=sep,
                 region=j.region.score(j.frame, pose), consensus=self._consensus(pose))
        return {k: float(v) if np.isfinite(v) else 0.0 for k, v in f.items()}  # unmeasurable (a pose in metres): 0

    def combine(self, f: dict) -> float:
        """The logistic model over the features ``f`` (:meth:`features`), in (0, 1)."""
        z = self.params.bias + sum(w * f[k] for w, k in zip(self.params.weights, FEATURES))
        return float(1.0 / (1.0 + np.exp(-z)))

    def score(self, pose: np.ndarray) -> float:
        """The ranking score at ``pose`` in (0, 1) (0 for a pose that is not finite)."""
        if not np.isfinite(pose).all():
            return 0.0
        return self.combine(self.features(pose))

    __call__ = score
