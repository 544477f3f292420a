"""The tracker's joint fit over the cues (docs/METHOD.md, section Tracking): the silhouette-edge
cue and the region cue of one tracked object, one robust fit of them with the tracked points
(coarse to fine, extra fine steps while the residual still pulls), and what they see at a pose
(:class:`~gotrack_cv.tracking.health.Health`) for the loss detector."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.geometry import rotation_error_deg
from ..core.model import ObjectModel
from ..cues.edges import EdgeModality
from ..cues.region import RegionModality
from ..fit.optimize import fit
from .f2f import Frame, object_roi
from .health import Health
from .params import JointParams


class CueFit:
    """The cues of one tracked object (``edges``, ``region``: None when off) and their joint fit
    with the tracked points; ``window``: the Lucas-Kanade window (px), the pad of the edge cue's
    image box and the window of the points' texture."""

    Params = JointParams

    def __init__(self, model: ObjectModel, camera: Camera, params: JointParams | None = None, window: int = 11):
        self.model, self.camera, self.window = model, camera, window
        self.params = p = params or JointParams()
        self.edges = EdgeModality(model, camera, p.edge_params) if p.edges else None
        if self.edges is not None:
            self.edges.weight = p.edge_weight
        self.region = RegionModality(model, camera, p.region_params) if p.region else None
        if self.region is not None:
            self.region.weight = p.region_weight
        self.reset()

    def reset(self) -> None:
        """A restart: count tracked frames and edge steps from here."""
        self.frames = 0
        self.edge_steps = -1  # the first edge step may re-anchor

    def reanchor_due(self, edges: list, edge_ok: bool) -> bool:
        """Whether the tracked pixels are lifted onto the model again after this frame's fit
        (``edges``: the edge cue as it joined it; ``edge_ok``: the edges agree with the pose)."""
        p = self.params
        return bool(edges) and p.reanchor and self.edge_steps % max(p.reanchor_every, 1) == 0 and edge_ok

    def edges_at(self, frame: Frame, pose) -> list:
        """[the silhouette-edge cue on ``frame``, prepared at ``pose``] on every
        ``edge_every``-th tracked frame, else [] (also without the cue or out of view)."""
        e, p = self.edges, self.params
        self.frames += 1
        if e is None or self.frames % max(p.edge_every, 1):
            return []
        roi = object_roi(self.model, pose, self.camera, 2 * (p.edge_params.search + self.window))
        if roi is None:
            return []
        self.edge_steps += 1
        return [e] if e.prepare(Frame(frame.grey, self.camera, roi=roi), pose) else []

    def region_boost(self, frame: Frame, x: np.ndarray) -> float:
        """Factor (1 .. ``region_boost``) on the region cue's weight in this frame's joint fit, from
        the texture under the tracked points at pixels ``x``: the image's corner strength there, the
        smallest eigenvalue of the gradients' structure tensor over the Lucas-Kanade window
        (Shi-Tomasi; Lucas-Kanade's position variance grows as its inverse).  Each point counts
        ``sqrt(lambda / point_texture)`` capped at 1; the factor is one over their mean.  Points on
        weak texture (smooth vertex colours, blur) slide, so the contour's colour statistics must
        hold the pose; on a well textured object the points lead as before.  No points: the
        full factor."""
        p = self.params
        if p.point_texture <= 0 or p.region_boost <= 1:
            return 1.0
        if not len(x):
            return float(p.region_boost)
        tex = float(self.texture(frame, x).mean())
        return float(np.clip(1.0 / max(tex, 1e-9), 1.0, p.region_boost))

    def texture(self, frame: Frame, x: np.ndarray) -> np.ndarray:
        """(N,) ``min(sqrt(lambda / point_texture), 1)`` at pixels ``x`` (:meth:`region_boost`)."""
        ref = self.params.point_texture
        g, b = frame.grey, self.window
        h, w = g.shape[:2]
        x0, y0 = np.maximum(np.floor(x.min(0)).astype(int) - b, 0)
        x1, y1 = np.minimum(np.ceil(x.max(0)).astype(int) + b + 1, [w, h])
        if x1 <= x0 or y1 <= y0:
            return np.ones(len(x))
        lam = cv2.cornerMinEigenVal(g[y0:y1, x0:x1], b, ksize=3)
        u = np.clip(np.rint(x).astype(int) - [x0, y0], 0, [x1 - x0 - 1, y1 - y0 - 1])
        return np.minimum(np.sqrt(np.maximum(lam[u[:, 1], u[:, 0]], 0.0) / ref), 1.0)

    def fit(self, frame: Frame, mods: list, pose, boost: float = 1.0) -> np.ndarray:
        """The joint fit from the points' ``pose``: one step per region scale, coarse to fine, on
        ``mods`` (the points and edges) plus the region cue (its weight times ``boost``), then up
        to ``extra_iterations`` fine steps while a step still moves more than ``extra_step_deg`` /
        ``extra_step``; without the region cue ``edge_iterations`` steps on ``mods`` when the edges
        are among them."""
        p, c, d = self.params, self.model.center, self.model.diameter
        one = replace(p.points_fit, iterations=1, final_cost=False)
        if self.region is None:
            if len(mods) > 1 and p.edge_iterations > 0:  # no closing cost: one edge search less per frame
                pose = fit(mods, pose, c, d, replace(one, iterations=p.edge_iterations)).pose
            return pose
        scales = list(p.region_scales) + [p.region_scales[-1]] * p.extra_iterations
        self.region.weight = p.region_weight * boost
        try:
            for k, s in enumerate(scales):
                cues = mods + ([self.region] if self.region.prepare(frame, pose, s) else [])
                new = fit(cues, pose, c, d, one).pose
                moved = (rotation_error_deg(new, pose) > p.extra_step_deg
                         or np.linalg.norm(new[:3, 3] - pose[:3, 3]) > p.extra_step * d)
                pose = new
                if k >= len(p.region_scales) - 1 and not moved:
                    break
        finally:
            self.region.weight = p.region_weight  # re-acquisition fits the region cue alone at its own weight
        return pose

    def health_at(self, frame: Frame, pose, points: float = 1.0, prepared: bool = False) -> Health:
        """:class:`Health` at ``pose`` in ``frame`` (``prepared``: the edge cue already has this frame)."""
        e, edge = self.edges, 0.0
        if e is not None:
            roi = object_roi(self.model, pose, self.camera, 2 * self.params.edge_params.search)
            ef = e.frame if prepared else Frame(frame.grey, self.camera, roi=roi) if roi is not None else None
            edge = e.score(ef, pose) if ef is not None else 0.0
        region = self.region.score(frame, pose) if self.region is not None else 0.0
        return Health(edge=edge, region=region, points=points)
