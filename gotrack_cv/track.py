"""TrackerGoTrack: frame-to-frame correspondence propagation with model-to-frame fallback
(METHOD.md section 3, which the official GoTrack code does not ship).

Per frame ``j`` (previous frame ``i``):
1. one virtual crop camera looks at the model in the current estimate; frames ``i`` and ``j``
   are warped into it and a flow backend (DIS by default) gives the motion between them;
2. the 2D side of the previous inliers ``C'_i`` moves along the flow -> ``C'_{i->j}``; the pose is
   re-fitted (robust LM from the previous pose, or EPnP + RANSAC);
3. inlier ratio >= ``tau_i``: accept.  Otherwise the refiner's model-to-frame registration gives
   fresh correspondences ``C_j`` and the pose is fitted on ``C'_{i->j}`` plus up to ``r`` times
   as many random ones of ``C_j``; the accepted inliers propagate to the next frame.
Tracking failure is a state: ``update`` returns ``(False, last_good_pose)`` and keeps trying to
re-acquire from the last good pose (with rotated hypotheses) without user action.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import Camera, as_bgr, as_gray
from .crop import make_crop
from .errors import GoTrackError, InvalidInputError
from .flow import create_flow
from .geometry import as_pose, transform_points
from .imgops import local_ncc, sample_bilinear
from .model import ObjectModel
from .pnp import PnPParams, refine_lm, solve_pnp
from .refine import Correspondences, Refiner


@dataclass
class TrackerStats:
    """Counters and mean timings (ms) since ``init``."""

    frames: int = 0
    f2f_accepted: int = 0
    registrations: int = 0  # model-to-frame registrations (incl. re-acquisition attempts)
    reacquisitions: int = 0
    lost_frames: int = 0
    total_ms: float = 0.0
    stage_ms: dict = field(default_factory=dict)

    @property
    def mean_ms(self) -> float:
        return self.total_ms / max(self.frames, 1)

    @property
    def registration_share(self) -> float:
        """Share of frames that needed a model-to-frame registration."""
        return self.registrations / max(self.frames, 1)

    def as_dict(self) -> dict:
        return dict(frames=self.frames, f2f_accepted=self.f2f_accepted, registrations=self.registrations,
                    reacquisitions=self.reacquisitions, lost_frames=self.lost_frames,
                    mean_ms=round(self.mean_ms, 3), registration_share=round(self.registration_share, 4),
                    stage_ms={k: round(v / max(self.frames, 1), 3) for k, v in self.stage_ms.items()})


class TrackerGoTrack:
    """6DoF object tracker in the style of OpenCV's trackers.

    >>> tracker = TrackerGoTrack.create(model, camera)
    >>> tracker.init(frame, pose)          # 4x4 model->camera
    >>> ok, pose = tracker.update(frame)   # every frame; tracker.score, tracker.stats
    """

    @dataclass
    class Params:
        """``tau_i``: inlier ratio to accept a frame-to-frame fit; ``r``: fresh correspondences
        per propagated one when registering; ``max_correspondences`` propagated per frame;
        ``flow`` backend name/object for frame-to-frame flow (``flow_kwargs``); ``crop_size`` of the
        frame-to-frame crop (px); ``f2f_solver``: ``"lm"`` (robust LM from the previous pose) or
        ``"ransac"``; ``threshold`` reprojection threshold (crop px); ``min_correspondences``:
        fewer propagated inliers than this share of the last registration's triggers a
        registration (replenishes points as new surface turns into view); ``min_score``: q of a
        registration for ``ok``; ``mode``: ``"f2f"`` (GoTrack tracking) or ``"refine"`` (refine
        every frame from the last pose, no flow); ``refiner``: Refiner.Params used for
        registrations and (re-)initialisation; ``registration_iterations`` per fallback;
        ``reacquire_every``: attempt re-acquisition every N frames while lost;
        ``max_f2f_frames``: a registration is forced after this many frame-to-frame frames in a
        row (classical flow drifts by ~0.1-0.25 deg per frame where the paper's RAFT does not:
        see docs/BENCHMARKS.md); ``min_ncc``: a propagated point counts as an inlier only if the
        7x7 patches around it in both frames correlate at least this much."""

        tau_i: float = 0.8
        r: float = 2.0
        max_correspondences: int = 10000
        f2f_points: int = 1000
        flow: object = "dis"
        flow_kwargs: dict = field(default_factory=dict)
        crop_size: int = 160
        margin: float = 1.15
        f2f_solver: str = "lm"
        threshold: float = 3.0
        min_correspondences: float = 0.5
        min_score: float = 0.4
        mode: str = "f2f"
        refiner: Refiner.Params = field(default_factory=Refiner.Params)
        registration_iterations: int = 2
        init_iterations: int = 5
        reacquire_every: int = 1
        max_f2f_frames: int = 10
        min_ncc: float = 0.5
        seed: int = 0

    def __init__(self, model: ObjectModel, camera: Camera, params: "TrackerGoTrack.Params | None" = None,
                 refiner: Refiner | None = None):
        self.params = p = params or TrackerGoTrack.Params()
        if p.mode not in ("f2f", "refine"):
            raise InvalidInputError(f"mode: expected 'f2f' or 'refine', got {p.mode!r}")
        if p.f2f_solver not in ("lm", "ransac"):
            raise InvalidInputError(f"f2f_solver: expected 'lm' or 'ransac', got {p.f2f_solver!r}")
        if not 0.0 < p.tau_i <= 1.0:
            raise InvalidInputError(f"tau_i: expected a ratio in (0, 1], got {p.tau_i}")
        self.refiner = refiner or Refiner(model, camera, p.refiner)
        self.model, self.camera = self.refiner.model, self.refiner.camera
        self.flow = create_flow(p.flow, **p.flow_kwargs)
        self.rng = np.random.default_rng(p.seed)
        self.pnp = PnPParams(threshold=p.threshold * 2)
        self._initialized = False
        self.reset_stats()
        self.last_event = ""  # "f2f", "registration", "lost", "reacquired": what the last update did

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params: "TrackerGoTrack.Params | None" = None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    def reset_stats(self):
        self.stats = TrackerStats()

    # -- public API --------------------------------------------------------------------------------
    def init(self, image, pose) -> bool:
        """Start tracking at ``pose`` (4x4 model->camera, model units); refines once.

        Returns whether that refinement is trustworthy.  Raises for malformed input (image of the
        wrong size, NaN pose, object behind the camera).
        """
        img, T = self.refiner.validate(image, pose, "pose")
        self.model.check_units(T, self.camera)
        self.pose = T
        self.last_good = T
        self.score = 0.0
        self.ok = False
        self.corr = Correspondences.empty()
        self._f2f_run = 0
        self._initialized = True
        res = self.refiner.refine(img, T, self.params.init_iterations)
        if res.ok:
            self._accept_registration(res.pose, res.score, res.correspondences)
        self._prev_gray = as_gray(img)
        return self.ok

    def update(self, image) -> tuple[bool, np.ndarray]:
        """Track into ``image``; returns ``(ok, pose)``.  Never raises for tracking failure."""
        if not self._initialized:
            raise GoTrackError("update() called before init(): call tracker.init(frame, pose) first")
        img = as_bgr(image, "image", self.camera)
        t0 = time.perf_counter()
        gray = as_gray(img)
        tm = self.stats.stage_ms
        self._registered_now = False
        was_ok = self.ok
        if not self.ok:
            self._reacquire(img)
        elif self.params.mode == "refine":
            self._refine_step(img)
        else:
            self._track_step(img, gray, tm)
        self._prev_gray = gray
        self.last_event = ("lost" if not self.ok else "reacquired" if not was_ok
                           else "registration" if self._registered_now else "f2f")
        self.stats.frames += 1
        self.stats.lost_frames += int(not self.ok)
        self.stats.total_ms += (time.perf_counter() - t0) * 1e3
        return self.ok, self.pose.copy()

    # -- steps -------------------------------------------------------------------------------------
    def _accept_registration(self, pose, score, corr: Correspondences):
        inl = corr.inliers
        X = corr.points3d[inl]
        # anchor the 2D side at the accepted pose: the inliers agree with it to within the
        # threshold, and their projections carry none of the matcher's per-point noise
        self._set_corr(X, self.camera.project(transform_points(pose, X)), corr.weights[inl])
        self._registered_now = True
        self._registered_count = max(min(len(self.corr), self.params.f2f_points), 1)
        self.pose, self.score = pose, float(score)
        self.ok = bool(score >= self.params.min_score and self.refiner.in_view(pose))
        if self.ok:
            self.last_good = pose

    def _set_corr(self, X, x, w):
        n = len(X)
        if n > self.params.max_correspondences:
            idx = self.rng.choice(n, self.params.max_correspondences, replace=False)
            X, x, w = X[idx], x[idx], w[idx]
        self.corr = Correspondences(X, x, w, np.ones(len(X), bool))

    @staticmethod
    def _subset(c: Correspondences, idx) -> Correspondences:
        return Correspondences(c.points3d[idx], c.points2d[idx], c.weights[idx], c.inliers[idx])

    def _lose(self, score: float):
        self.ok, self.score = False, float(score)
        self.pose = self.last_good
        self.corr = Correspondences.empty()

    def _reacquire(self, img):
        if self.stats.lost_frames % max(self.params.reacquire_every, 1):
            return
        res = self._full_refine(img, self.last_good, self.params.init_iterations, "reacquire")
        if res.ok:
            self.stats.reacquisitions += 1
            self._accept_registration(res.pose, res.score, res.correspondences)
        else:
            self.score = res.score

    def _full_refine(self, img, pose, iterations, stage):
        """A complete refinement (counted as a registration, timed as ``stage``)."""
        self.stats.registrations += 1
        res = self.refiner.refine(img, pose, iterations)
        self.stats.stage_ms[stage] = self.stats.stage_ms.get(stage, 0.0) + res.timings.get("total", 0.0)
        return res

    def _refine_step(self, img):
        res = self._full_refine(img, self.pose, self.params.registration_iterations, "refine")
        if res.ok:
            self._accept_registration(res.pose, res.score, res.correspondences)
        else:
            self._lose(res.score)

    def _track_step(self, img, gray, tm):
        p = self.params
        t0 = time.perf_counter()
        f2f_pose, moved, X = None, None, None
        ratio = 0.0
        try:
            V = make_crop(self.model, self.pose, self.camera, p.crop_size, p.margin)
        except InvalidInputError:
            return self._lose(0.0)
        due = self._f2f_run >= p.max_f2f_frames
        if len(self.corr) >= self.pnp.min_points and not due:
            prev = V.warp(self._prev_gray)
            cur = V.warp(gray)
            t1 = time.perf_counter()
            flow = self.flow.calc(prev, cur)
            t2 = time.perf_counter()
            if len(self.corr) > p.f2f_points:  # a random subset keeps the fit fast
                self.corr = self._subset(self.corr, self.rng.choice(len(self.corr), p.f2f_points, replace=False))
            uv = V.image_to_crop(self.corr.points2d).astype(np.float32)
            moved = uv + sample_bilinear(flow, uv[:, 0], uv[:, 1])
            X = self.corr.points3d
            T_c = V.pose_to_crop(self.pose)
            if p.f2f_solver == "lm":
                fit = refine_lm(X, moved, V.camera.K, T_c, p.threshold)
            else:
                fit = solve_pnp(X, moved, V.camera.K, PnPParams(threshold=p.threshold), self.rng)
            t3 = time.perf_counter()
            for k, dt in (("f2f_crop", t1 - t0), ("f2f_flow", t2 - t1), ("f2f_pnp", t3 - t2)):
                tm[k] = tm.get(k, 0.0) + dt * 1e3
            if fit.ok:
                # the moved points must also look the same in both frames (rejects flow over a
                # blank, covered or unrelated frame, which PnP alone would happily fit)
                fit.inliers &= _appearance_consistent(prev, cur, flow, uv, p.min_ncc)
                ratio = float(fit.inliers.mean())
                f2f_pose = V.pose_from_crop(fit.pose)
                enough = fit.inliers.sum() >= p.min_correspondences * self._registered_count
                if ratio >= p.tau_i and enough and self.refiner.in_view(f2f_pose):
                    self.stats.f2f_accepted += 1
                    self._f2f_run += 1
                    inl = fit.inliers  # the inliers move on to this frame
                    self.corr = Correspondences(X[inl], V.crop_to_image(moved[inl]), self.corr.weights[inl],
                                                np.ones(int(inl.sum()), bool))
                    self.pose, self.score, self.last_good = f2f_pose, ratio, f2f_pose
                    return
        # model-to-frame registration, fused with the propagated correspondences
        t4 = time.perf_counter()
        self._f2f_run = 0
        self.stats.registrations += 1
        start = f2f_pose if f2f_pose is not None else self.pose
        try:
            reg_pose, q, fresh, dbg = self.refiner.register(img, start)
            if reg_pose is not None and p.registration_iterations > 1 and q >= p.min_score:
                for _ in range(p.registration_iterations - 1):
                    nxt, q2, fresh2, dbg2 = self.refiner.register(img, reg_pose)
                    if nxt is None or q2 < q:
                        break
                    reg_pose, q, fresh, dbg = nxt, q2, fresh2, dbg2
        except InvalidInputError:
            reg_pose, q = None, 0.0
        tm["m2f"] = tm.get("m2f", 0.0) + (time.perf_counter() - t4) * 1e3
        if reg_pose is None or q < p.min_score:
            return self._lose(q)
        crop = dbg["crop"]
        Xs, xs, ws = [fresh.points3d], [crop.image_to_crop(fresh.points2d)], [fresh.weights]
        if moved is not None and len(X):
            k = min(len(fresh), int(p.r * len(X)))
            pick = self.rng.choice(len(fresh), k, replace=False)
            Xs = [X, fresh.points3d[pick]]
            xs = [crop.image_to_crop(V.crop_to_image(moved)), crop.image_to_crop(fresh.points2d[pick])]
            ws = [self.corr.weights, fresh.weights[pick]]
        Xa, xa, wa = np.concatenate(Xs), np.concatenate(xs), np.concatenate(ws)
        fit = solve_pnp(Xa, xa, crop.camera.K, self.pnp, self.rng)
        if not fit.ok:
            return self._accept_registration(reg_pose, q, fresh)
        pose = crop.pose_from_crop(fit.pose)
        inl = fit.inliers
        self._accept_registration(pose, q, Correspondences(Xa, crop.crop_to_image(xa), wa, inl))


def _appearance_consistent(prev, cur, flow, uv, min_ncc: float) -> np.ndarray:
    """(N,) bool: local NCC between ``prev`` and ``cur`` pulled back along ``flow`` at ``uv``."""
    H, W = prev.shape[:2]
    gy, gx = np.mgrid[0:H, 0:W].astype(np.float32)
    back = cv2.remap(cur, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    ncc, _ = local_ncc(prev.astype(np.float32), back.astype(np.float32), 7)
    return sample_bilinear(ncc, uv[:, 0], uv[:, 1])[:, 0] >= min_ncc
