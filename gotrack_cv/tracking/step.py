"""The tracked frame of :class:`~gotrack_cv.tracking.track.TrackerGoTrack` (its ``tracking`` state;
docs/METHOD.md, section Tracking): the motion prediction, the tracked points' moves, their fit and
the joint fit over the cues, the loss detector's verdict on what the fit saw, the point tracks'
upkeep and the registration correction when due.
"""
from __future__ import annotations

import time

import numpy as np

from ..core.geometry import transform_points
from ..cues.points import PointModality
from ..fit.optimize import fit
from .f2f import Frame, facing_camera, occluded, pinhole_pixels


class FrameStep:
    """The frame-to-frame steps of the tracker (a mixin: they work on its state)."""

    def predicted(self) -> np.ndarray:
        """The pose expected in the next frame (the motion predictor's, :class:`~gotrack_cv.tracking.predict.MotionPredictor`)."""
        return self.motion.predict(self.pose, self.model.center)

    def moves(self, frame: Frame, pred=None):
        """(moved (N, 2), good (N,)) of this object's tracked points from its last frame to ``frame``;
        ``pred``: the pose predicted there (Lucas-Kanade starts from the points' projections)."""
        guess = self.expected_pixels() if pred is not None and self.points.flow is None else None
        return self.points.moves(frame, self.pose, pred, guess)

    def _track_step(self, frame: Frame, occluders, moves):
        p, st, tr = self.params, self.stats, self.points.tracks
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
        edges = self.cues.edges_at(frame, self.pose)
        t2 = time.perf_counter()
        # points first (they carry the motion), then the edges join from there: an edge search
        # started at the previous pose would latch on to whatever edge lies nearest
        pose = fit(points, pred, self.model.center, self.model.diameter, p.joint.points_fit).pose if with_points else pred
        boost = self.cues.region_boost(frame, moved[use] if with_points else moved[:0])
        pose = self.cues.fit(frame, points + edges, pose, boost)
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
            self.health = self.cues.health_at(frame, pose, ratio, prepared=bool(edges))
            self.score, _, lost = self.loss.update(self.health)
            edge_ok = self.health.edge >= p.joint.min_score
        elif edges:
            self.score = self.edges.score(self.edges.frame, pose)  # this frame's, from edges_at
            edge_ok = self.score >= p.joint.min_score
        else:
            self.score, edge_ok = ratio, False
        self.ok = self.score >= (p.loss.threshold if self.region is not None else p.joint.min_score)
        self._ok_seen = self._ok_seen or self.ok
        if lost or (points_failed and not self.ok):  # the points and the detector both give up: at once
            self.pose = pose  # the estimate re-acquisition may start from; the tracks and their
            return self._lose(self.score)  # frame stay those of the last tracked frame
        keep = np.flatnonzero(use)[inl]
        self.points.tracks = tr.moved(keep, moved)
        self.motion.observe(self.pose, pose)
        self.pose = pose
        if self.cues.reanchor_due(edges, edge_ok):
            self.points.reanchor(pose, p.points.min_points)
        self.points.grey = frame.grey
        st.f2f_accepted += 1
        self._since_reg += 1
        if self._reg_interval and self._since_reg >= self._reg_interval:
            self._correct(frame)
        if self.points.needs_seeding() and (self.ok or self.region is None):
            self.points.tracks = self._seed(frame, self.pose, self.points.tracks, occluders)  # not at a pose in doubt
        if self.ok:
            self.last_good = self.pose
            if self.region is not None:
                self.region.learn(frame, self.pose, p.joint.region_rate)
