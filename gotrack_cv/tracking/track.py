"""TrackerGoTrack: frame-to-frame point tracking started from the user's pose, with model-to-frame
registration as an occasional correction and a bounded re-acquisition (docs/METHOD.md, section
Tracking).

Per frame:
1. the tracked points (model points seeded from the model at the user's pose: frame corners inside
   the silhouette, lifted to 3D with the model's depth; :mod:`gotrack_cv.tracking.f2f`) move to the new frame
   by sparse pyramidal Lucas-Kanade with a forward-backward check (``flow="lk"``, default) or by a
   dense flow backend on a virtual crop;
2. the pose is fitted from the motion prediction (constant velocity): to the points first, then
   by one robust fit of the points, the silhouette edges and the region cue, coarse to fine
   (:mod:`gotrack_cv.tracking.step`); with the region cue the fit goes on when too few points
   survive (noise, no texture);
3. the loss detector (:mod:`gotrack_cv.tracking.health`) turns what the fit saw (region
   separation, edge agreement, point survival) into ``score`` and ``ok``; ``lose_after`` frames not
   ok in a row: lost (without the region cue: fewer than ``min_points`` / ``tau_i`` inliers); the
   inliers move on, new points are seeded at ok poses when fewer than ``replenish`` remain;
4. every ``register_every`` frames one model-to-frame registration step runs; it replaces the
   pose only when trustworthy (q >= ``trust_score``) and consistent with the tracked points
   (median reprojection <= ``consistency_px``).  A failed registration never declares loss.
Tracking failure is a state: ``update`` returns ``(False, last_good_pose)``; each lost update tries
Lucas-Kanade from the last good frame, then registration steps on rotated hypotheses while the
update stays within ``budget_ms``, so a lost tracker never stalls the caller's loop.

This module holds the tracker's settings, state and public API; one tracked frame's fit lives in
:mod:`gotrack_cv.tracking.step`, registration and re-acquisition in :mod:`gotrack_cv.tracking.reacquire`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.boxes import box_from_pose
from ..core.camera import Camera, as_bgr
from ..core.errors import GoTrackError, InvalidInputError
from .health import Health, LossDetector, LossParams
from .reacquire import Recovery
from .search import GlobalSearch, SearchParams
from .step import FrameStep
from .f2f import Frame, PointTracks, object_roi, seed_tracks
from ..core.flow import available_flows, create_flow
from ..core.geometry import rotation_error_deg, transform_points
from ..core.model import ObjectModel
from ..fit.optimize import FitParams
from ..pose.register import RegistrationRefiner
from ..core.render import RaycastRenderer
from ..cues.edges import EdgeModality, EdgeParams
from ..cues.region import RegionModality, RegionParams
from .from_box import box_estimator, is_box, validate_box


def tracker_flows() -> list[str]:
    """Names ``TrackerGoTrack.Params.flow`` accepts: those of :func:`gotrack_cv.available_flows`; ``"lk"``
    (the default) runs pyramidal Lucas-Kanade sparsely at the tracked points, the others on a crop."""
    return available_flows()


@dataclass
class TrackerStats:
    """Counters and timings (ms) since ``init``."""

    frames: int = 0
    f2f_accepted: int = 0
    registrations: int = 0   # model-to-frame registration steps (corrections and re-acquisition)
    corrections: int = 0     # registrations that replaced the frame-to-frame pose
    reacquisitions: int = 0
    lost_frames: int = 0
    total_ms: float = 0.0
    max_ms: float = 0.0      # slowest update
    reacquire_ms: float = 0.0  # time spent re-acquiring while lost (also in stage_ms["reacquire"])
    stage_ms: dict = field(default_factory=dict)

    @property
    def mean_ms(self) -> float:
        return self.total_ms / max(self.frames, 1)

    @property
    def registration_share(self) -> float:
        """Registration steps per update."""
        return self.registrations / max(self.frames, 1)

    def add(self, stage: str, ms: float) -> None:
        self.stage_ms[stage] = self.stage_ms.get(stage, 0.0) + ms

    def as_dict(self) -> dict:
        return dict(frames=self.frames, f2f_accepted=self.f2f_accepted, registrations=self.registrations,
                    corrections=self.corrections, reacquisitions=self.reacquisitions, lost_frames=self.lost_frames,
                    mean_ms=round(self.mean_ms, 3), max_ms=round(self.max_ms, 3),
                    reacquire_ms=round(self.reacquire_ms, 3), registration_share=round(self.registration_share, 4),
                    stage_ms={k: round(v / max(self.frames, 1), 3) for k, v in self.stage_ms.items()})


def _default_refiner() -> RegistrationRefiner.Params:
    # GoTrack's registration (render -> match -> PnP): measured on the demo's init (5 deg off, textured
    # box), "pnp" refines to 0.3 deg where the joint region + edge fit leaves 7.6; no rotated
    # hypotheses inside a refinement: the tracker spreads its own over lost frames
    return RegistrationRefiner.Params(hypotheses_deg=0.0)


class TrackerGoTrack(FrameStep, Recovery):
    """6DoF object tracker in the style of OpenCV's trackers.

    >>> tracker = TrackerGoTrack.create(model, camera)
    >>> tracker.init(frame, pose)          # 4x4 model->camera; tracking starts from this pose
    >>> ok, pose = tracker.update(frame)   # every frame; tracker.score, tracker.stats
    """

    @dataclass
    class Params:
        """Tracker settings (one line per field)."""

        n_points: int = 200          # tracked points per object (well spread frame corners on the object)
        tau_i: float = 0.5           # share of the tracked points that must be fit inliers to accept a frame
        min_points: int = 12         # fewer fit inliers than this: lost
        replenish: float = 0.7       # seed new points when fewer than this share of the last seeding remain
        probation: int = 5           # a new point's fit weight grows to 1 over this many frames
        flow: object = "lk"          # "lk" (sparse pyramidal Lucas-Kanade) or a dense flow backend name/object
        flow_kwargs: dict = field(default_factory=dict)  # keyword arguments of a dense flow backend
        lk_window: int = 11          # Lucas-Kanade window (px)
        lk_levels: int = 3           # Lucas-Kanade pyramid levels above the frame
        fb_px: float = 1.0           # forward-backward round-trip error (px) above which a point is dropped (0: no check)
        threshold: float = 3.0       # reprojection error (px) of a fit inlier
        fit: FitParams = field(default_factory=lambda: FitParams(iterations=3, final_cost=False))  # the points-only fit from the previous pose (only its pose is used)
        edge_iterations: int = 1     # Gauss-Newton steps on the points and the silhouette edges that follow it
        crop_size: int = 160         # virtual crop (px) of the dense flow backends
        margin: float = 1.15         # padding of that crop around the bounding sphere
        register_every: int = 15     # a registration step every N tracked frames as a correction (0: never)
        register_size: int = 160     # crop (px) of the tracker's registration steps
        trust_score: float = 0.6     # registration q needed to replace the tracked pose
        consistency_px: float = 8.0  # ... and the tracked points' median reprojection (px) at its pose
        edges: bool = True           # silhouette-to-edge cue in the fit and as the per-frame check (score)
        edge_params: EdgeParams = field(default_factory=lambda: EdgeParams(
            contour="views", search=6, min_contrast=12.0, normalize=False))  # that cue: no renders, grey frames
        edge_every: int = 1          # the edge cue joins the fit (and re-scores) every N tracked frames
        reanchor_every: int = 3      # lift the tracked pixels onto the model again every N edge steps ...
        reanchor: bool = True        # ... when the edges agree with the pose there
        edge_weight: float = 3.0     # weight of the edge cue against the points in the joint fit
        min_score: float = 0.4       # score (edge cue: share of the contour on image edges) for ok
        region: bool = True          # the region cue (colour statistics along the contour's normals) in the fit
        region_params: RegionParams = field(default_factory=lambda: RegionParams(view_distance=10.0, reuse_crop=True))  # its settings (views from 10 radii as the edge cue's; one crop per frame)
        region_scales: tuple = (4, 2, 1)  # its segment lengths (crop px), coarse to fine, one joint step each
        region_weight: float = 1.0   # weight of the region cue against the points
        region_boost: float = 5.0    # ... times up to this when the points' texture is weak (1: off; tracking/step.py _region_boost)
        point_texture: float = 2e-3  # corner strength (cv2.cornerMinEigenVal over lk_window) at which a point counts as textured
        region_rate: float = 0.2     # learning rate of its colour statistics on each ok frame (ICG's)
        predict: float = 1.0         # constant-velocity motion prediction: share of the last frame's motion (0: off)
        extra_iterations: int = 2    # at most this many extra fine joint steps, while a step still moves ...
        extra_step_deg: float = 0.3  # ... more than this rotation (deg) or this share of the diameter:
        extra_step: float = 0.003    # ... the residual still pulls
        loss: LossParams = field(default_factory=LossParams)  # the loss detector (score, ok, loss) with the region cue
        reacquire_scales: tuple = (6, 4, 2, 1)  # region-cue fit (2 steps per scale) that re-acquires from the last poses ...
        reacquire_min_region: float = 0.05  # ... where the region separation at its start reaches this
        mode: str = "f2f"            # "f2f" (point tracking) or "refine" (full refinement every frame)
        refiner: RegistrationRefiner.Params = field(default_factory=_default_refiner)  # registration settings (a joint Refiner.Params lends its matcher, crop, PnP)
        init_iterations: int = 5     # registration iterations of init's own refinement
        registration_iterations: int = 2  # refinement iterations per frame in mode "refine"
        budget_ms: float = 30.0      # time budget of an update while lost (re-acquisition is spread over frames)
        hypotheses_deg: float = 20.0  # re-acquisition also tries the last pose rotated by this about each axis
        search: SearchParams = field(default_factory=SearchParams)  # whole-image search for a lost object (with the region cue)
        seed: int = 0                # random seed (RANSAC)

    def __init__(self, model: ObjectModel, camera: Camera, params: "TrackerGoTrack.Params | None" = None,
                 refiner: RegistrationRefiner | None = None, estimator=None):
        self.params = p = params or TrackerGoTrack.Params()
        if p.mode not in ("f2f", "refine"):
            raise InvalidInputError(f"mode: expected 'f2f' or 'refine', got {p.mode!r}")
        if not 0.0 < p.tau_i <= 1.0:
            raise InvalidInputError(f"tau_i: expected a ratio in (0, 1], got {p.tau_i}")
        if p.n_points < p.min_points or p.min_points < 6:
            raise InvalidInputError(f"n_points/min_points: need n_points >= min_points >= 6, got "
                                    f"{p.n_points}/{p.min_points}")
        if p.budget_ms <= 0:
            raise InvalidInputError(f"budget_ms: expected a positive time budget, got {p.budget_ms}")
        rp = p.refiner if isinstance(p.refiner, RegistrationRefiner.Params) else replace(
            _default_refiner(), **p.refiner.registration_settings())  # the method stays GoTrack's registration
        self.refiner = refiner or RegistrationRefiner(model, camera, rp)
        self.model, self.camera = self.refiner.model, self.refiner.camera
        rr = self.refiner.renderer
        self.caster = rr if isinstance(rr, RaycastRenderer) else RaycastRenderer(self.model)
        self.flow = None if p.flow == "lk" else create_flow(p.flow, **p.flow_kwargs)
        self.edges = EdgeModality(self.model, self.camera, p.edge_params) if p.edges else None
        if self.edges is not None:
            self.edges.weight = p.edge_weight
        self.region = RegionModality(self.model, self.camera, p.region_params) if p.region else None
        if self.region is not None:
            self.region.weight = p.region_weight
        self.loss = LossDetector(p.loss)
        self.search = GlobalSearch(p.search)
        self.health = Health()  # what the fit saw at the last tracked pose
        self.rng = np.random.default_rng(p.seed)
        # what init(frame, box) hands the box to: an object with estimate(image, box) -> result with
        # .pose, or a factory (model, camera) -> one, called on first use (default: box_estimator)
        self.estimator = estimator
        self._initialized = False
        self.reset_stats()
        self.last_event = ""  # "f2f", "registration", "lost", "reacquired": what the last update did

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params: "TrackerGoTrack.Params | None" = None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    def reset_stats(self):
        self.stats = TrackerStats()

    @property
    def box(self) -> tuple[int, int, int, int] | None:
        """The object's 2D box (x, y, w, h) at :attr:`pose` (the last good pose while lost), cut to the
        image, as a cv2 2D tracker returns it (:func:`gotrack_cv.box_from_pose`); None before ``init``
        or while the object is outside the image."""
        return box_from_pose(self.model, self.camera, self.pose) if self._initialized else None

    @property
    def tracking(self) -> bool:
        """Whether the object is followed frame to frame (False before ``init`` and while lost,
        when updates re-acquire)."""
        return self._initialized and self._tracking

    @property
    def last_grey(self) -> np.ndarray | None:
        """The grey frame the tracked points were last seen in (None before ``init``)."""
        return self._grey if self._initialized else None

    @property
    def tracked_pixels(self) -> np.ndarray:
        """(N, 2) pixels of the tracked points in :attr:`last_grey`."""
        return self.tracks.x if self._initialized else np.zeros((0, 2), np.float32)

    def expected_pixels(self) -> np.ndarray | None:
        """(N, 2) where the tracked points are expected in the next frame (the motion prediction),
        or None when there is no prediction (the points' last pixels are the best guess)."""
        pred = self.predicted() if self.tracking else self.pose
        if pred is self.pose or not len(self.tracks):
            return None
        P = transform_points(pred, self.tracks.X)
        return self.camera.project(P) if (P[:, 2] > 0).all() else None

    def occluder(self) -> tuple:
        """(ray-casting scene, pose) of this object, for the occlusion tests of other objects."""
        return self.caster.scene, self.pose

    # -- public API --------------------------------------------------------------------------------
    def init(self, image, pose, occluders=()) -> bool:
        """Start tracking at ``pose`` (4x4 model->camera, model units), or from a 2D box
        ``(x, y, w, h)`` in pixels as cv2 trackers take it: the box goes to :attr:`estimator` (by
        default :func:`gotrack_cv.tracking.from_box.box_estimator`'s, created on first use) and
        tracking starts at its best pose.

        The pose is trusted: points are seeded from the model rendered at it, so tracking runs
        whether or not a registration can succeed on this object.  Up to ``init_iterations``
        registration steps run first; when one is trustworthy (q >= ``trust_score``) tracking starts
        from the best one's pose instead.  Returns whether the tracker's own checks agree with the
        start: a trusted registration, or the silhouette-edge score >= ``min_score`` there (also
        ``ok`` until the first update).  Raises for malformed input (image of the wrong size, NaN
        pose, object behind the camera).  ``image`` may be a prepared
        :class:`~gotrack_cv.tracking.f2f.Frame` (shared by several trackers); ``occluders``: (scene,
        pose) of objects in front of which no point is seeded (:meth:`occluder` of other trackers).
        """
        prepared = image if isinstance(image, Frame) else None
        if prepared is not None:
            image = prepared.bgr
        from_box = is_box(pose)
        if from_box:
            validate_box(pose, self.camera)  # a malformed box or image fails before any onboarding
            if self.estimator is None or not hasattr(self.estimator, "estimate"):
                self.estimator = (self.estimator or box_estimator)(self.model, self.camera)
            image = as_bgr(image.bgr if isinstance(image, Frame) else image, "image", self.camera)
            pose = self.estimator.estimate(image, pose).pose
        img, T = as_bgr(image, "image", self.camera), self.model.check_pose(pose)
        if not from_box:  # the estimator's pose is in the mesh's units: no m-vs-mm question about a box
            self.model.check_units(T, self.camera)
        self._initialized = True
        self._queue = []
        self._step_ms = self._search_ms = 0.0
        frame = prepared or self._frame(img)
        best, best_q = self._init_registration(frame, T)
        registered = best is not None
        self._sees = registered  # whether the registration sees this object (the search's check)
        self._restart(frame, best if registered else T, occluders=occluders)
        self.score = best_q
        if self.region is not None:
            self.score = self.loss.score(self.health)
            self.ok = self.score >= self.params.loss.threshold
        elif self.edges is not None:
            roi = object_roi(self.model, self.pose, self.camera, 2 * self.params.edge_params.search)
            if roi is not None:
                self.score = self.edges.score(Frame(frame.grey, self.camera, roi=roi), self.pose)
            self.ok = self.score >= self.params.min_score
        return bool(registered or self.ok)

    def _init_registration(self, frame: Frame, T):
        """Up to ``init_iterations`` registration steps from ``T`` (GoTrack's render -> match -> PnP,
        the tracker's :class:`~gotrack_cv.pose.register.RegistrationRefiner`): (best trusted pose or None, its q)."""
        best, best_q, cur = None, 0.0, T
        for _ in range(self.params.init_iterations):
            try:
                reg = self.refiner.register(frame.bgr, cur)
            except InvalidInputError:  # the estimate went behind the camera
                break
            if reg.pose is None or not self.model.in_view(reg.pose, self.camera):
                break
            if reg.q > best_q and self._trusted(reg.q, int(reg.correspondences.inliers.sum())):
                best, best_q = reg.pose, float(reg.q)
            converged = (rotation_error_deg(reg.pose, cur) < 0.1
                         and np.linalg.norm(reg.pose[:3, 3] - cur[:3, 3]) < 1e-3 * self.model.diameter)
            cur = reg.pose
            if converged:
                break
        return best, best_q

    def update(self, image) -> tuple[bool, np.ndarray]:
        """Track into ``image``; returns ``(ok, pose)``.  Never raises for tracking failure."""
        if not self._initialized:
            raise GoTrackError("update() called before init(): call tracker.init(frame, pose) first")
        return self.step(self._frame(image))

    def step(self, frame: Frame, occluders=(), moves=None) -> tuple[bool, np.ndarray]:
        """``update`` on a prepared :class:`~gotrack_cv.tracking.f2f.Frame`; ``occluders``: (scene, pose) of
        other objects in front of which this one's points are hidden; ``moves``: this object's
        point moves already computed (by :class:`~gotrack_cv.tracking.multi.MultiTracker`)."""
        t0 = time.perf_counter()
        was_tracking = self._tracking
        self._registered_now = False
        if not self._tracking:
            self._reacquire(frame, t0)
        elif self.params.mode == "refine":
            self._refine_step(frame)
        else:
            self._track_step(frame, occluders, moves)
        self.last_event = ("lost" if not self._tracking else "reacquired" if not was_tracking
                           else "registration" if self._registered_now else "f2f")
        ms = (time.perf_counter() - t0) * 1e3
        st = self.stats
        st.frames += 1
        st.lost_frames += int(not self._tracking)
        st.total_ms += ms
        st.max_ms = max(st.max_ms, ms)
        if not was_tracking:
            st.reacquire_ms += ms
            st.add("reacquire", ms)
        return self.ok, self.pose.copy()

    # -- state -------------------------------------------------------------------------------------
    def _frame(self, bgr) -> Frame:
        return Frame(bgr, self.camera)

    def _restart(self, frame: Frame, pose, tracks: PointTracks | None = None, learn: bool = True, occluders=()):
        """Track from ``pose`` in ``frame``: ``tracks`` (or freshly seeded ones, none behind
        ``occluders``) at its pixels; the region cue learns its colour statistics there when ``learn``."""
        self.pose = self.last_good = self._estimate = pose
        self.tracks = tracks if tracks is not None else self._seed(frame, pose, PointTracks.empty(), occluders)
        self._grey = frame.grey
        self._since_reg = self._frames_tracked = 0
        self._edge_steps = -1  # the first edge step may re-anchor
        self._reg_interval = self.params.register_every
        self._queue = []
        self._velocity = None  # last frame's motion (4x4, camera frame), for the prediction
        self._mono = frame.image.ndim == 2  # grey frames: the colour statistics are grey ones
        self._lost_updates = 0
        self.search.reset()
        if self.region is not None and learn:
            self.region.start(frame, pose)
        self.health = self._health_at(frame, pose) if self.region is not None else Health()
        self.loss.reset(self.health if self.region is not None else None)
        self.ok = self._tracking = True

    def _seed(self, frame: Frame, pose, tracks: PointTracks, occluders) -> PointTracks:
        t0 = time.perf_counter()
        new = seed_tracks(self.caster.scene, self.model, pose, self.camera, frame.grey,
                          self.params.n_points - len(tracks), tracks.x, occluders)
        self.stats.add("seed", (time.perf_counter() - t0) * 1e3)
        out = tracks.concat(new) if len(tracks) else new
        self._seeded = max(len(out), 1)  # replenish relative to what the object offers, not n_points
        return out

    def _lose(self, score: float):
        self._estimate = self.pose
        self.ok = self._tracking = False
        self.score = float(score)
        self.pose = self.last_good
        self._queue = []
