"""Registration as a correction while tracking, and re-acquisition while lost, for
:class:`~gotrack_cv.tracking.track.TrackerGoTrack` (docs/METHOD.md, section Tracking).

While tracking, every ``register_every`` frames one model-to-frame registration step runs; it
replaces the tracked pose only when trustworthy and consistent with the tracked points.  While
lost, each update first fits the region cue (wide basin, coarse to fine) from the last estimate
and the last good pose and restarts where the loss detector calls the fit ok, then tries
Lucas-Kanade from the last good frame + RANSAC-PnP, then registration steps on a queue of
hypotheses while the update stays within ``budget_ms``.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..core.errors import InvalidInputError
from ..core.geometry import rotated_about_center, rotation_error_deg
from ..core.pnp import PnPParams, solve_pnp
from ..cues.points import PointModality
from ..fit.optimize import fit
from .f2f import Frame, pinhole_pixels

# the tracker's states (TrackerGoTrack.state): following the object frame to frame; lost, re-acquiring
# near the last poses; lost for more than SearchParams.after updates, searching the whole image too
TRACKING, LOST, SEARCHING = "tracking", "lost", "searching"


class Recovery:
    """The registration and re-acquisition steps of the tracker (a mixin: they work on its state)."""

    def _register(self, frame: Frame, pose):
        """One registration step at ``pose``: (new pose or None, q, inlier count)."""
        t0 = time.perf_counter()
        self.stats.registrations += 1
        try:
            reg = self.refiner.register(frame.bgr, pose, size=self.params.recovery.register_size)
        except InvalidInputError:  # the pose went behind the camera
            reg = None
        self.stats.add("m2f", (time.perf_counter() - t0) * 1e3)
        if reg is None or reg.pose is None:
            return None, 0.0, 0
        return reg.pose, float(reg.q), int(reg.correspondences.inliers.sum())

    def _trusted(self, q, n_inliers) -> bool:
        return q >= self.params.recovery.trust_score and n_inliers >= self.refiner.params.min_inliers

    def _correct(self, frame: Frame):
        """A registration replaces the tracked pose only when trustworthy and consistent with the
        tracked points; the points are then re-anchored on the model at the corrected pose."""
        p = self.params
        self._since_reg = 0
        self._registered_now = True
        new, q, n_in = self._register(frame, self.pose)
        tr = self.points.tracks
        err = PointModality(self.camera.K, tr.X, pinhole_pixels(self.camera, tr.x)).errors(new) \
            if new is not None and len(tr) else np.zeros(0)
        if (new is None or not self._trusted(q, n_in) or not self.model.in_view(new, self.camera) or not len(err)
                or np.median(err) > p.recovery.consistency_px):
            # an object the registration cannot see (e.g. a grey model of a textured object) is
            # asked less and less often: the interval doubles, up to 8 x register_every
            self._reg_interval = min(2 * self._reg_interval, 8 * p.recovery.register_every)
            self._sees = False
            return
        self._reg_interval = p.recovery.register_every
        self._sees = True
        self.points.reanchor(new)
        self.pose = new
        self.stats.corrections += 1

    def _judge_restart(self, fallback: float) -> None:
        """``score`` and ``ok`` right after a re-acquisition: the loss detector's at the new pose
        (with the region cue; a restart is no proof of alignment), else ``fallback``."""
        if self.region is None:
            self.score = fallback
            return
        self.score = self.loss.score(self.health)
        self.ok = self.loss.is_ok(self.score)

    def _region_fit(self, frame: Frame, T):
        """The region cue's wide-basin fit (coarse to fine, ICG's step damping) from ``T`` with the
        statistics learned while tracking: (pose, loss-detector score, :class:`Health`) there, or
        None where the object's colours are absent around ``T`` (a covered camera: the time goes
        to the other searches) or the fit leaves the view."""
        p = self.params
        if self.region.score(frame, T) < p.recovery.reacquire_min_region:
            return None
        fp = replace(p.joint.points_fit, iterations=2, final_cost=False, step_rot=p.joint.region_params.step_rot,
                     step_trans=p.joint.region_params.step_trans)
        for s in p.recovery.reacquire_scales:
            if not self.region.prepare(frame, T, s):
                return None
            T = fit([self.region], T, self.model.center, self.model.diameter, fp).pose
        if not self.model.in_view(T, self.camera):
            return None
        return (T, *self._verdict(frame, T, p.recovery.reacquire_points))

    def _verdict(self, frame: Frame, T, points: float):
        """(loss-detector score, :class:`Health`) at a re-acquisition's ``T``, against the separation
        level kept from tracking (a fall below it counts)."""
        h = self.cues.health_at(frame, T, points)
        h.drop = 0.0 if self.loss.level is None else max(self.loss.level - h.region, 0.0)
        return self.loss.score(h), h

    def _accept(self, frame: Frame, T, score: float, h, tracks=None) -> None:
        """Restart tracking at a re-acquired ``T`` (``tracks``: the points found there, else new
        ones; colour statistics and the separation level kept)."""
        level = self.loss.level
        self.stats.reacquisitions += 1
        self._restart(frame, T, tracks, learn=False)
        if level is not None:  # the restart's own level would forget the separation seen while tracking
            self.loss.level = level
        self.score, self.health = score, h

    def _region_reacquire(self, frame: Frame) -> bool:
        """A region-cue fit (:meth:`_region_fit`) from the last estimate and the last good pose in
        turn (one per lost update); restarts there when the loss detector calls the result ok."""
        p = self.params
        self._lost_updates += 1
        if self._lost_updates > p.recovery.search.after:
            self.state = SEARCHING  # the whole image is searched too (_search_image)
        T = self.last_good if self._lost_updates % 2 == 0 else self._estimate
        got = self._region_fit(frame, T)
        if got is None:
            return False
        T, score, h = got
        if not self.loss.is_ok(score):
            if self._lost_updates % 2:
                self._estimate = T  # the next try from here goes on where this one stopped
            return False
        self._accept(frame, T, score, h)
        return True

    def _search_image(self, frame: Frame, t0: float) -> bool:
        """From the ``search.after``-th lost update on: region-cue fits from the whole-image
        search's hypotheses (:class:`~gotrack_cv.tracking.search.GlobalSearch`) while the update
        stays within ``budget_ms``, then (opt-in, ``search.network_every``) from the GoTrack
        network's registration; restarts at the first the loss detector calls ok."""
        p = self.params
        if self.state != SEARCHING:
            return False
        now = time.perf_counter()
        turn = self.motion.turn(self._lost_updates)  # the rotation the object had per frame, kept up while lost
        found = self.search.locate(frame.bgr, self.region, self.last_good, self.model.center, self.model.radius,
                                   self.camera)  # where it can be in this frame: once per update
        while (now - t0) * 1e3 + 1.25 * self._search_ms <= p.recovery.budget_ms:
            H = self.search.next(found, self.last_good, self.model.center, self.camera, turn)
            if H is None:
                break
            hit = self._search_fit(frame, H)
            end = time.perf_counter()
            ms, now = (end - now) * 1e3, end
            self._search_ms = ms if not self._search_ms else 0.5 * (self._search_ms + ms)
            if hit is not None:
                self._accept(*hit)
                return True
        else:
            self._search_ms *= 0.9  # as the registration steps' estimate (_reacquire)
        # opt-in (search.network_every): the GoTrack network's registration from the last good pose, outside the budget
        H = self.search.network(frame.bgr, self.last_good, self.refiner, self._lost_updates - p.recovery.search.after)
        hit = self._search_fit(frame, H) if H is not None else None
        if hit is not None:
            self._accept(*hit)
        return hit is not None

    def _search_fit(self, frame: Frame, H):
        """A region-cue fit from the search's hypothesis ``H``: (its frame, the pose to restart at,
        loss-detector score, :class:`Health`) when the loss detector calls it ok and
        :meth:`_confirmed` keeps it, else None."""
        own = Frame(frame.image, self.camera)  # the region cue's crop is made at this hypothesis
        got = self._region_fit(own, H)
        pose = self._confirmed(own, got[0]) if got is not None and self.loss.is_ok(got[1]) else None
        return (own, pose, *got[1:]) if pose is not None else None

    def _confirmed(self, frame: Frame, T):
        """The pose to restart at from a whole-image hypothesis the region cue fitted to ``T`` and
        its loss detector called ok, or None when it is not the object: where the registration has
        seen this object in this video (its last try at init or as a correction was trusted), one
        registration step at ``T`` must be trusted (its pose is the restart); elsewhere (a grey
        model of a textured object) ``T`` stands."""
        if not self._sees:
            return T
        new, q, n_in = self._register(frame, T)
        return new if new is not None and self._trusted(q, n_in) else None

    def _reacquire(self, frame: Frame, t0: float):
        """The region cue's fit from the last poses, Lucas-Kanade from the last good frame, then
        registration steps on the hypothesis queue while the update stays within ``budget_ms``."""
        p, tr = self.params, self.points.tracks
        if self.region is not None and (self._region_reacquire(frame) or self._search_image(frame, t0)):
            return
        need = max(p.points.min_points, int(0.3 * len(tr)))
        if len(tr) >= need:
            moved, good = self.points.moves_anywhere(frame)
            if good.sum() >= need:
                fit_ = solve_pnp(tr.X[good], pinhole_pixels(self.camera, moved[good]), self.camera.K,
                                 PnPParams(threshold=p.points.threshold), self.rng)
                if fit_.ok and fit_.inliers.sum() >= need and self.model.in_view(fit_.pose, self.camera):
                    keep = np.flatnonzero(good)[fit_.inliers]
                    if self.region is None:
                        self.stats.reacquisitions += 1
                        self._restart(frame, fit_.pose, tr.moved(keep, moved))
                        self.score = float(fit_.inliers.mean())
                    else:
                        # points that moved together may lie on whatever covered the object: the
                        # loss detector must call the pose ok (once it has recognised the object in
                        # this video: a model whose outline the photo does not show never gets its
                        # ok), and the colour statistics stay
                        score, h = self._verdict(frame, fit_.pose, float(fit_.inliers.mean()))
                        ok = self.loss.is_ok(score)
                        if not ok and self._ok_seen:
                            return self._register_queue(frame, t0)
                        self._accept(frame, fit_.pose, score, h, tr.moved(keep, moved))
                        self.ok = ok
                    self.points.tracks = self._seed(frame, self.pose, self.points.tracks, ())
                    return
        self._register_queue(frame, t0)

    def _register_queue(self, frame: Frame, t0: float):
        """Registration steps on the hypothesis queue while the update stays within ``budget_ms``."""
        p = self.params
        # a step runs only when 1.25 x its estimated time still fits (step times vary with the load)
        if (time.perf_counter() - t0) * 1e3 + 1.25 * self._step_ms > p.recovery.budget_ms:
            # no room this time: the estimate decays, so a step is tried again once the machine is
            # less busy (a single slow step must not stop re-acquisition for good)
            self._step_ms *= 0.9
        while (time.perf_counter() - t0) * 1e3 + 1.25 * self._step_ms <= p.recovery.budget_ms:
            if not self._queue:
                self._queue = [(self.last_good, 0)] + [
                    (H, 0) for H in rotated_about_center(self.last_good, self.model.center, p.recovery.hypotheses_deg)]
            hyp, depth = self._queue.pop(0)
            ts = time.perf_counter()
            new, q, n_in = self._register(frame, hyp)
            ms = (time.perf_counter() - ts) * 1e3
            self._step_ms = ms if not self._step_ms else 0.5 * (self._step_ms + ms)
            self.score = max(self.score, q) if new is not None else self.score
            if new is None or not self.model.in_view(new, self.camera):
                continue
            if self._trusted(q, n_in) and rotation_error_deg(new, hyp) < 2.0:
                self.stats.reacquisitions += 1
                self._restart(frame, new)
                self._judge_restart(q)
                return
            if q >= 0.5 * p.recovery.trust_score and depth < 3:
                self._queue.insert(0, (new, depth + 1))  # promising: refine it on the next step
