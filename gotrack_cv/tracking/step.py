"""The tracked frame of :class:`~gotrack_cv.tracking.track.TrackerGoTrack` (docs/METHOD.md, section
Tracking): the motion prediction, the tracked points' moves, one robust fit of the points, the
silhouette edges and the region cue (coarse to fine, extra fine steps while the residual still
pulls), and what the fit saw there (:class:`~gotrack_cv.tracking.health.Health`) for the loss
detector.
"""
from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from ..core.geometry import invert, rotation_error_deg, transform_points
from ..cues.points import PointModality
from ..fit.optimize import apply_update, fit
from .f2f import (Frame, PointTracks, cast, dense_moves, facing_camera, lk_moves, object_roi, occluded,
                  pinhole_pixels, union_roi)
from .health import Health


class FrameStep:
    """The frame-to-frame steps of the tracker (a mixin: they work on its state)."""

    def predicted(self) -> np.ndarray:
        """The pose expected in the next frame: the last frame's motion repeated (``predict`` of it)."""
        v, k = self._velocity, self.params.motion.predict
        if v is None or k <= 0:
            return self.pose
        out = v @ self.pose
        if k != 1.0:
            c = self.pose[:3, :3] @ self.model.center + self.pose[:3, 3]
            theta = np.r_[cv2.Rodrigues(v[:3, :3])[0].ravel(), (out[:3, :3] @ self.model.center + out[:3, 3]) - c]
            out = apply_update(self.pose, k * theta, self.model.center)
        u, _, vt = np.linalg.svd(out[:3, :3])  # rounding in the chain of fits must not build up
        out[:3, :3] = u @ vt
        return out

    def moves(self, frame: Frame, pred=None):
        """(moved (N, 2), good (N,)) of this object's tracked points from its last frame to ``frame``;
        ``pred``: the pose predicted there (Lucas-Kanade starts from the points' projections)."""
        p, tr = self.params, self.tracks
        if self.flow is None:
            roi = object_roi(self.model, self.pose, self.camera, 2 * p.points.lk_window)
            guess = self.expected_pixels() if pred is not None else None
            if guess is not None:
                roi = union_roi(roi, object_roi(self.model, pred, self.camera, 2 * p.points.lk_window))
            return lk_moves(self._grey, frame.grey, tr.x, roi, p.points.lk_window, p.points.lk_levels, p.points.fb_px, guess)
        return dense_moves(self.flow, self.model, self.pose, self.camera, self._grey, frame.grey, tr.x,
                           p.points.crop_size, p.points.margin)

    def _track_step(self, frame: Frame, occluders, moves):
        p, st, tr = self.params, self.stats, self.tracks
        t0 = time.perf_counter()
        pred = self.predicted()
        if self.region is not None and (frame.image.ndim == 2) != self._mono:
            # grey and colour frames share no colour statistics: learn them again at the last pose
            self._mono = frame.image.ndim == 2
            self.region.start(frame, self.pose)
            self.loss.reset()
        moved, good = moves if moves is not None else self.moves(frame, pred)
        t1 = time.perf_counter()
        visible = facing_camera(tr, self.pose)
        if occluders and len(tr):
            dist = np.linalg.norm(transform_points(self.pose, tr.X), axis=1)
            visible &= ~occluded(moved, dist, occluders, self.camera)
        use = good & visible
        n_vis = int(visible.sum())
        # with the region cue the fit goes on without the points (noise, no texture): the loss
        # detector, which sees their survival, decides; without it too few points are a loss
        with_points = use.sum() >= p.points.min_points
        if not with_points and self.region is None:
            return self._lose(use.sum() / max(n_vis, 1))
        mod = PointModality(self.camera.K, tr.X[use], pinhole_pixels(self.camera, moved[use]),
                            tr.weights(p.points.probation)[use], huber_px=p.points.threshold / 2) if use.any() else None
        points = [mod] if with_points else []
        edges = self._edges_at(frame)
        t2 = time.perf_counter()
        # points first (they carry the motion), then the edges join from there: an edge search
        # started at the previous pose would latch on to whatever edge lies nearest
        pose = fit(points, pred, self.model.center, self.model.diameter, p.joint.points_fit).pose if with_points else pred
        boost = self._region_boost(frame, moved[use] if with_points else moved[:0])
        pose = self._joint(frame, points + edges, pose, boost)
        inl = mod.errors(pose) < p.points.threshold if mod is not None else np.zeros(0, bool)
        t3 = time.perf_counter()
        st.add("f2f_flow", (t1 - t0) * 1e3)
        st.add("edges", (t2 - t1) * 1e3)
        st.add("f2f_fit", (t3 - t2) * 1e3)
        ratio = float(inl.sum() / max(n_vis, 1))
        points_failed = inl.sum() < p.points.min_points or ratio < p.points.tau_i
        if not self.model.in_view(pose, self.camera) or (self.region is None and points_failed):
            return self._lose(ratio)
        lost = False
        if self.region is not None:
            self.health = self._health_at(frame, pose, ratio, prepared=bool(edges))
            self.score, _, lost = self.loss.update(self.health)
            edge_ok = self.health.edge >= p.joint.min_score
        elif edges:
            self.score = self.edges.score(self.edges.frame, pose)  # this frame's, from _edges_at
            edge_ok = self.score >= p.joint.min_score
        else:
            self.score, edge_ok = ratio, False
        self.ok = self.score >= (p.loss.threshold if self.region is not None else p.joint.min_score)
        if lost or (points_failed and not self.ok):  # the points and the detector both give up: at once
            self.pose = pose  # the estimate re-acquisition may start from; the tracks and their
            return self._lose(self.score)  # frame stay those of the last tracked frame
        keep = np.flatnonzero(use)[inl]
        self.tracks = tr.moved(keep, moved)
        self._velocity = pose @ invert(self.pose)
        self.pose = pose
        if edges and p.joint.reanchor and self._edge_steps % max(p.joint.reanchor_every, 1) == 0 and edge_ok:
            self._reanchor(pose)
        self._grey = frame.grey
        st.f2f_accepted += 1
        self._since_reg += 1
        if self._reg_interval and self._since_reg >= self._reg_interval:
            self._correct(frame)
        if len(self.tracks) < p.points.replenish * self._seeded and (self.ok or self.region is None):
            self.tracks = self._seed(frame, self.pose, self.tracks, occluders)  # not at a pose in doubt
        if self.ok:
            self.last_good = self.pose
            if self.region is not None:
                self.region.learn(frame, self.pose, p.joint.region_rate)

    def _region_boost(self, frame: Frame, x: np.ndarray) -> float:
        """Factor (1 .. ``region_boost``) on the region cue's weight in this frame's joint fit, from
        the texture under the tracked points at pixels ``x``: the image's corner strength there, the
        smallest eigenvalue of the gradients' structure tensor over the Lucas-Kanade window
        (Shi-Tomasi; Lucas-Kanade's position variance grows as its inverse).  Each point counts
        ``sqrt(lambda / point_texture)`` capped at 1; the factor is one over their mean.  Points on
        weak texture (smooth vertex colours, blur) slide, so the contour's colour statistics must
        hold the pose; on a well textured object the points lead as before.  No points: the
        full factor."""
        p = self.params
        if p.points.point_texture <= 0 or p.joint.region_boost <= 1:
            return 1.0
        if not len(x):
            return float(p.joint.region_boost)
        tex = float(self._texture(frame, x).mean())
        return float(np.clip(1.0 / max(tex, 1e-9), 1.0, p.joint.region_boost))

    def _texture(self, frame: Frame, x: np.ndarray) -> np.ndarray:
        """(N,) ``min(sqrt(lambda / point_texture), 1)`` at pixels ``x`` (:meth:`_region_boost`)."""
        ref = self.params.points.point_texture
        g, b = frame.grey, self.params.points.lk_window
        h, w = g.shape[:2]
        x0, y0 = np.maximum(np.floor(x.min(0)).astype(int) - b, 0)
        x1, y1 = np.minimum(np.ceil(x.max(0)).astype(int) + b + 1, [w, h])
        if x1 <= x0 or y1 <= y0:
            return np.ones(len(x))
        lam = cv2.cornerMinEigenVal(g[y0:y1, x0:x1], b, ksize=3)
        u = np.clip(np.rint(x).astype(int) - [x0, y0], 0, [x1 - x0 - 1, y1 - y0 - 1])
        return np.minimum(np.sqrt(np.maximum(lam[u[:, 1], u[:, 0]], 0.0) / ref), 1.0)

    def _joint(self, frame: Frame, mods: list, pose, boost: float = 1.0) -> np.ndarray:
        """The joint fit from the points' ``pose``: one step per region scale, coarse to fine, on
        ``mods`` (the points and edges) plus the region cue (its weight times ``boost``), then up
        to ``extra_iterations`` fine steps while a step still moves more than ``extra_step_deg`` /
        ``extra_step``; without the region cue ``edge_iterations`` steps on ``mods`` when the edges
        are among them."""
        p, c, d = self.params, self.model.center, self.model.diameter
        one = replace(p.joint.points_fit, iterations=1, final_cost=False)
        if self.region is None:
            if len(mods) > 1 and p.joint.edge_iterations > 0:  # no closing cost: one edge search less per frame
                pose = fit(mods, pose, c, d, replace(one, iterations=p.joint.edge_iterations)).pose
            return pose
        scales = list(p.joint.region_scales) + [p.joint.region_scales[-1]] * p.joint.extra_iterations
        self.region.weight = p.joint.region_weight * boost
        try:
            for k, s in enumerate(scales):
                cues = mods + ([self.region] if self.region.prepare(frame, pose, s) else [])
                new = fit(cues, pose, c, d, one).pose
                moved = (rotation_error_deg(new, pose) > p.joint.extra_step_deg
                         or np.linalg.norm(new[:3, 3] - pose[:3, 3]) > p.joint.extra_step * d)
                pose = new
                if k >= len(p.joint.region_scales) - 1 and not moved:
                    break
        finally:
            self.region.weight = p.joint.region_weight  # re-acquisition fits the region cue alone at its own weight
        return pose

    def _reanchor(self, pose):
        """Lift the tracked pixels onto the model at ``pose`` again: points seeded at a pose the edges
        have since corrected would otherwise keep pulling back towards it."""
        tr = self.tracks
        hit, _, X, n = cast(self.caster.scene, pose, self.camera, tr.x)
        if hit.sum() >= self.params.points.min_points:
            self.tracks = PointTracks(X[hit], tr.x[hit], n[hit], tr.age[hit])

    def _edges_at(self, frame: Frame) -> list:
        """[the silhouette-edge cue on ``frame``, prepared at the current pose] on every
        ``edge_every``-th tracked frame, else [] (also without the cue or out of view)."""
        e, p = self.edges, self.params
        self._frames_tracked += 1
        if e is None or self._frames_tracked % max(p.joint.edge_every, 1):
            return []
        roi = object_roi(self.model, self.pose, self.camera, 2 * (p.joint.edge_params.search + p.points.lk_window))
        if roi is None:
            return []
        self._edge_steps += 1
        return [e] if e.prepare(Frame(frame.grey, self.camera, roi=roi), self.pose) else []

    def _health_at(self, frame: Frame, pose, points: float = 1.0, prepared: bool = False) -> Health:
        """:class:`Health` at ``pose`` in ``frame`` (``prepared``: the edge cue already has this frame)."""
        e, edge = self.edges, 0.0
        if e is not None:
            roi = object_roi(self.model, pose, self.camera, 2 * self.params.joint.edge_params.search)
            ef = e.frame if prepared else Frame(frame.grey, self.camera, roi=roi) if roi is not None else None
            edge = e.score(ef, pose) if ef is not None else 0.0
        region = self.region.score(frame, pose) if self.region is not None else 0.0
        return Health(edge=edge, region=region, points=points)
