"""TrackerGoTrack: frame-to-frame point tracking started from the user's pose, with model-to-frame
registration as an occasional correction and a bounded re-acquisition (docs/METHOD.md, section
Tracking).

Its components, each with its settings in ``TrackerGoTrack.Params`` (:mod:`gotrack_cv.tracking.params`):
1. the point tracks (``points``, :class:`~gotrack_cv.tracking.points.PointTracker`): model points
   seeded from the model at the user's pose (frame corners inside the silhouette, lifted to 3D with
   the model's depth) move to the new frame by sparse pyramidal Lucas-Kanade with a
   forward-backward check (``flow="lk"``, default) or by a dense flow backend on a virtual crop;
2. the motion predictor (``motion``, :class:`~gotrack_cv.tracking.predict.MotionPredictor`):
   constant velocity, where each frame's fit starts;
3. the joint fit over the cues (``joint``, :class:`~gotrack_cv.tracking.cue_fit.CueFit`): to the
   points first, then one robust fit of the points, the silhouette edges and the region cue, coarse
   to fine; with the region cue the fit goes on when too few points survive (noise, no texture);
4. the loss detector (``loss``, :class:`~gotrack_cv.tracking.health.LossDetector`) turns what the
   fit saw (region separation, edge agreement, point survival) into ``score`` and ``ok``;
   ``lose_after`` frames not ok in a row: lost (without the region cue: fewer than ``min_points`` /
   ``tau_i`` inliers); the inliers move on, new points are seeded at ok poses when fewer than
   ``replenish`` remain;
5. the recovery (``recovery``, :mod:`gotrack_cv.tracking.reacquire`): every ``register_every``
   frames one model-to-frame registration step replaces the pose only when trustworthy (q >=
   ``trust_score``) and consistent with the tracked points (median reprojection <=
   ``consistency_px``; a failed registration never declares loss); while lost, re-acquisition.

``update`` is a state machine (:attr:`TrackerGoTrack.state`): ``tracking`` (one tracked frame,
:mod:`gotrack_cv.tracking.step`) until the points or the loss detector give up; ``lost``: each update
fits the region cue from the last poses, tries Lucas-Kanade from the last good frame, then
registration steps on rotated hypotheses while it stays within ``budget_ms``; ``searching`` (lost
for more than ``search.after`` updates): the whole image is searched too
(:mod:`gotrack_cv.tracking.search`).  Tracking failure is a state, not an exception: ``update``
returns ``(False, last_good_pose)``, and a lost tracker never stalls the caller's loop.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.boxes import box_from_pose
from ..core.camera import Camera, as_bgr
from ..core.errors import GoTrackError, InvalidInputError
from .health import Health, LossDetector, LossParams
from .reacquire import LOST, TRACKING, Recovery
from .params import JointParams, PointParams, PredictParams, RecoveryParams, accept_flat
from .cue_fit import CueFit
from .points import PointTracker
from .predict import MotionPredictor
from .search import GlobalSearch
from .step import FrameStep
from .f2f import Frame, PointTracks, object_roi
from ..core.flow import available_flows
from ..core.geometry import rotation_error_deg, transform_points
from ..core.model import ObjectModel
from ..core.params import check_params
from ..pose.register import RegisterParams, RegistrationRefiner
from ..core.render import RaycastRenderer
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
    >>> ok, pose = tracker.update(frame)   # every frame; tracker.score, tracker.stats, tracker.state

    Components (settings: TrackerGoTrack.Params.<group>): points, motion, cues (the joint fit), loss, recovery.
    """

    PointParams, JointParams, PredictParams, RecoveryParams = PointParams, JointParams, PredictParams, RecoveryParams

    @dataclass
    class Params:
        """Tracker settings, one group per component (one line per field in each)."""

        points: PointParams = field(default_factory=PointParams)  # the tracked points (seeding, moves, acceptance)
        joint: JointParams = field(default_factory=JointParams)  # the joint fit over the points, edges and region cue
        motion: PredictParams = field(default_factory=PredictParams)  # the motion prediction the fit starts from
        loss: LossParams = field(default_factory=LossParams)  # the loss detector (score, ok, loss) with the region cue
        recovery: RecoveryParams = field(default_factory=RecoveryParams)  # registration corrections and re-acquisition
        refiner: RegisterParams | None = None  # registration settings (None: GoTrack's, no rotated hypotheses; a JointRefiner.Params lends its matcher, crop, PnP)
        seed: int = 0                # random seed (RANSAC)

        def __post_init__(self):
            if self.refiner is None:
                self.refiner = _default_refiner()
            check_params(self, kinds={"refiner": RegisterParams}, where="TrackerGoTrack.Params")

    accept_flat(Params, {"points": PointParams, "joint": JointParams, "motion": PredictParams,
                         "recovery": RecoveryParams}, "TrackerGoTrack.Params")

    def __init__(self, model: ObjectModel, camera: Camera, params: "TrackerGoTrack.Params | None" = None,
                 refiner: RegistrationRefiner | None = None, estimator=None):
        self.params = p = params or TrackerGoTrack.Params()
        rp = p.refiner if isinstance(p.refiner, RegistrationRefiner.Params) else replace(
            _default_refiner(), **p.refiner.registration_settings())  # the method stays GoTrack's registration
        self.refiner = refiner or RegistrationRefiner(model, camera, rp)
        self.model, self.camera = self.refiner.model, self.refiner.camera
        rr = self.refiner.renderer
        self.caster = rr if isinstance(rr, RaycastRenderer) else RaycastRenderer(self.model)
        self.points = PointTracker(self.model, self.camera, self.caster.scene, p.points)
        self.cues = CueFit(self.model, self.camera, p.joint, p.points.lk_window)
        self.edges, self.region = self.cues.edges, self.cues.region  # (None when off)
        self.motion = MotionPredictor(p.motion)
        self.loss = LossDetector(p.loss)
        self.search = GlobalSearch(p.recovery.search)
        self.health = Health()  # what the fit saw at the last tracked pose
        self.rng = np.random.default_rng(p.seed)
        # what init(frame, box) hands the box to: an object with estimate(image, box) -> result with
        # .pose, or a factory (model, camera) -> one, called on first use (default: box_estimator)
        self.estimator = estimator
        self._initialized = False
        self.state = LOST  # TRACKING, LOST or SEARCHING (init starts tracking)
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
        return self._initialized and self.state == TRACKING

    @property
    def last_grey(self) -> np.ndarray | None:
        """The grey frame the tracked points were last seen in (None before ``init``)."""
        return self.points.grey if self._initialized else None

    @property
    def tracked_pixels(self) -> np.ndarray:
        """(N, 2) pixels of the tracked points in :attr:`last_grey`."""
        return self.points.tracks.x if self._initialized else np.zeros((0, 2), np.float32)

    def expected_pixels(self) -> np.ndarray | None:
        """(N, 2) where the tracked points are expected in the next frame (the motion prediction),
        or None when there is no prediction (the points' last pixels are the best guess)."""
        pred = self.predicted() if self.tracking else self.pose
        if pred is self.pose or not len(self.points.tracks):
            return None
        P = transform_points(pred, self.points.tracks.X)
        return self.camera.project(P) if (P[:, 2] > 0).all() else None

    def coast(self, shift) -> np.ndarray:
        """Move :attr:`pose` by ``shift`` (3,) (camera frame, model units) without fitting, for an
        object hidden too much to fit (:class:`~gotrack_cv.tracking.multi.MultiTracker`); its points,
        colour statistics and loss detector wait.  Returns a copy of the new pose."""
        self.pose = self.pose.copy()
        self.pose[:3, 3] += shift
        return self.pose.copy()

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
            self.ok = self.loss.is_ok(self.score)
        elif self.edges is not None:
            roi = object_roi(self.model, self.pose, self.camera, 2 * self.params.joint.edge_params.search)
            if roi is not None:
                self.score = self.edges.score(Frame(frame.grey, self.camera, roi=roi), self.pose)
            self.ok = self.score >= self.params.joint.min_score
        self._ok_seen = self.ok  # whether this object has been called ok in this video (tracking/reacquire.py)
        return bool(registered or self.ok)

    def _init_registration(self, frame: Frame, T):
        """Up to ``init_iterations`` registration steps from ``T`` (GoTrack's render -> match -> PnP,
        the tracker's :class:`~gotrack_cv.pose.register.RegistrationRefiner`): (best trusted pose or None, its q)."""
        best, best_q, cur = None, 0.0, T
        for _ in range(self.params.recovery.init_iterations):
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
        was_tracking = self.state == TRACKING
        self._registered_now = False
        if was_tracking:  # -> LOST when the points or the loss detector give up (_lose)
            self._track_step(frame, occluders, moves)
        else:  # LOST / SEARCHING -> TRACKING when re-acquired (_restart); LOST -> SEARCHING (_region_reacquire)
            self._reacquire(frame, t0)
        tracking = self.state == TRACKING
        self.last_event = ("lost" if not tracking else "reacquired" if not was_tracking
                           else "registration" if self._registered_now else "f2f")
        ms = (time.perf_counter() - t0) * 1e3
        st = self.stats
        st.frames += 1
        st.lost_frames += int(not tracking)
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
        self.points.restart(frame, tracks if tracks is not None else self._seed(frame, pose, PointTracks.empty(), occluders))
        self._since_reg = 0
        self.cues.reset()
        self._reg_interval = self.params.recovery.register_every
        self._queue = []
        self.motion.reset()
        self._mono = frame.image.ndim == 2  # grey frames: the colour statistics are grey ones
        self._lost_updates = 0
        self.search.reset()
        if self.region is not None and learn:
            self.region.start(frame, pose)
        self.health = self.cues.health_at(frame, pose) if self.region is not None else Health()
        self.loss.reset(self.health if self.region is not None else None)
        self.ok, self.state = True, TRACKING

    def _seed(self, frame: Frame, pose, tracks: PointTracks, occluders) -> PointTracks:
        t0 = time.perf_counter()
        out = self.points.seed(frame, pose, tracks, occluders)
        self.stats.add("seed", (time.perf_counter() - t0) * 1e3)
        return out

    def _lose(self, score: float):
        self._estimate = self.pose
        self.ok, self.state = False, LOST
        self.score = float(score)
        self.pose = self.last_good
        self._queue = []
