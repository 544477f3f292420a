"""MultiTracker: several objects in one video, in the shape of OpenCV's legacy ``cv2.MultiTracker``
(docs/METHOD.md, section Tracking).

Per frame the image is validated and converted to grey once; the tracked points of every object
that was tracked in the previous frame move in one forward-backward Lucas-Kanade call over the
union of their boxes (one image pyramid for all) when the objects are close together.  The
objects are then fitted front to back, each seeing where the nearer ones (at their new poses, or
predicted ones for those not yet fitted) cover it, as ICG's occlusion masks: a :class:`~gotrack_cv.cues.cover.Cover`
drawn from their silhouette outlines (their sparse viewpoint models, no render).  Its tracked
points, region-cue lines and edge samples hidden there sit out of the fit, of the colour
statistics it learns and of the loss detector's checks, so an object passing behind another is
neither pulled onto the other's outline nor declared lost for the part it cannot see.  An object
hidden but for :data:`MIN_VISIBLE` of its contour is not fitted at all: it coasts (``ok`` False)
until it comes out.  A lost object re-acquires on its own; it never stops the others.
"""
from __future__ import annotations

import time
import numpy as np

from ..core.camera import Camera
from ..core.errors import GoTrackError, InvalidTypeError
from ..core.geometry import transform_points
from ..core.model import ObjectModel
from ..cues.cover import COVER_GROW_PX, Cover
from .f2f import Frame, lk_moves, object_roi
from .from_box import is_box
from .track import TrackerGoTrack

# an object whose contour other objects hide but for this share is not fitted: it coasts (update) ...
MIN_VISIBLE = 0.35
# ... its centre moving on at its mean velocity over the frames with at least this share in view
CLEAR_VISIBLE = 0.8


def _outline(tracker: TrackerGoTrack, pose, camera: Camera):
    """((M, 2) pixels of the object's silhouette outline at ``pose``, in order along it, from its
    cues' sparse viewpoint model; the distance of its centre), or None without such a cue."""
    cue = tracker.edges if tracker.edges is not None and tracker.edges.views is not None else tracker.region
    if cue is None:
        return None
    views, c = cue.views, tracker.model.center
    v = views.nearest(pose, c)
    P = transform_points(pose, views.X[v][views.fg[v] > 0])
    if len(P) < 3 or (P[:, 2] <= 0).any():
        return None
    return camera.project(P), float(np.linalg.norm(pose[:3, :3] @ c + pose[:3, 3]))


class MultiTracker:
    """Tracks several objects seen by one camera.

    >>> mt = MultiTracker.create(camera)            # optional TrackerGoTrack.Params for all objects
    >>> i = mt.add(model, frame, pose)              # one call per object (a pose or a 2D box); returns its index
    >>> results = mt.update(frame)                  # [(ok, pose), ...] one per added object
    """

    def __init__(self, camera: Camera, params: "TrackerGoTrack.Params | None" = None):
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected gotrack_cv.Camera, got {type(camera).__name__}")
        self.camera = camera
        self.params = params or TrackerGoTrack.Params()
        self.trackers: list[TrackerGoTrack] = []
        self._frame: Frame | None = None  # the last frame, shared by the objects tracked in it
        self._clear: dict = {}   # index -> its centre in the last frame if it was in clear view there
        self._drift: dict = {}   # index -> running mean of its centre's motion per frame in clear view
        self.total_ms = 0.0
        self.frames = 0

    @classmethod
    def create(cls, camera: Camera, params: "TrackerGoTrack.Params | None" = None) -> "MultiTracker":
        """cv2-style factory."""
        return cls(camera, params)

    def __len__(self) -> int:
        return len(self.trackers)

    def add(self, model: ObjectModel, frame, pose, params: "TrackerGoTrack.Params | None" = None,
            estimator=None) -> int:
        """Start tracking ``model`` in ``frame`` at ``pose``: 4x4 model->camera (model units), or a
        2D box ``(x, y, w, h)`` in pixels that the object's tracker hands to its estimator
        (``estimator``: an object or factory as ``TrackerGoTrack(..., estimator=)`` takes; default
        :func:`gotrack_cv.tracking.from_box.box_estimator`); returns the object's index in
        :meth:`update`'s results.  The single tracker's rules, in its :meth:`TrackerGoTrack.init`:
        raises for a pose behind the camera or with NaNs, a malformed box or a frame of the wrong
        size; warns when mesh and pose seem to be in different units (e.g. m vs mm; a box has no
        units)."""
        if not isinstance(model, ObjectModel):
            raise InvalidTypeError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        tracker = TrackerGoTrack(model, self.camera, params or self.params, estimator=estimator)
        fr = Frame(frame, self.camera, "frame")
        if self._frame is not None and np.array_equal(self._frame.grey, fr.grey):
            fr = self._frame  # same frame: the objects share its Lucas-Kanade call
        # no point is seeded, no colour learned on this object where another one covers it
        if is_box(pose):  # the pose comes from the estimator, inside init
            others = [(j, t.pose) for j, t in enumerate(self.trackers) if t.tracking]
        else:
            T = model.check_pose(pose)
            others = self._occluders(model, T, {j: t.pose for j, t in enumerate(self.trackers)})
            self._set_cover(tracker, others, T)
        tracker.init(fr, pose, occluders=self._scenes(others))
        self._frame = fr
        self.trackers.append(tracker)
        return len(self.trackers) - 1

    def update(self, frame) -> list[tuple[bool, np.ndarray]]:
        """Track every object into ``frame``; returns ``[(ok, pose), ...]`` in the order of
        :meth:`add`.  Never raises for tracking failure."""
        if not self.trackers:
            raise GoTrackError("update() called before add(): add at least one object first")
        t0 = time.perf_counter()
        fr = Frame(frame, self.camera, "frame")
        moves = self._shared_moves(fr)
        # front to back, each at its predicted pose: the nearer objects' new poses hide the farther ones
        ahead = {i: t.predicted() if t.tracking else t.pose for i, t in enumerate(self.trackers)}
        order = sorted(ahead, key=lambda i: (ahead[i] @ np.r_[self.trackers[i].model.center, 1.0])[2])
        out = {}
        for i in order:
            t = self.trackers[i]
            others = self._occluders(t.model, ahead[i], ahead, skip=i)
            self._set_cover(t, others, ahead[i])
            seen = t.edges.visible_share(ahead[i]) if t.tracking and t.edges is not None else 1.0
            if t.tracking and seen < MIN_VISIBLE:
                # too little of it to fit: its centre coasts on at the velocity it had in clear
                # view, its orientation stays (turns estimated from single frames are too noisy to
                # extrapolate, those of the partly covered frames before are wrong); its points,
                # colour statistics and loss detector wait until it comes out
                out[i] = (False, t.coast(self._drift.get(i, 0.0)))
                self._clear[i] = None
            else:
                out[i] = t.step(fr, self._scenes(others), moves.get(i))
                c = t.pose[:3, :3] @ t.model.center + t.pose[:3, 3]
                clear = t.tracking and seen >= CLEAR_VISIBLE
                if clear and self._clear.get(i) is not None:
                    d = c - self._clear[i]
                    self._drift[i] = d if i not in self._drift else 0.7 * self._drift[i] + 0.3 * d
                elif not t.tracking:
                    self._drift.pop(i, None)
                self._clear[i] = c if clear else None
            ahead[i] = t.pose
        self._frame = fr
        self.total_ms += (time.perf_counter() - t0) * 1e3
        self.frames += 1
        return [out[i] for i in range(len(self.trackers))]

    def _occluders(self, model: ObjectModel, pose, poses: dict, skip: int | None = None) -> list:
        """(index, pose) of the tracked objects (but ``skip``) at ``poses`` that may hide ``model``
        at ``pose``: their boxes overlap its own and their bounding spheres reach nearer to the
        camera than its own does."""
        mine = object_roi(model, pose, self.camera, 2 * self.params.points.lk_window)
        far = np.linalg.norm(pose[:3, :3] @ model.center + pose[:3, 3]) + model.radius
        out = []
        for j, o in enumerate(self.trackers):
            P = poses.get(j)
            if j == skip or not o.tracking or P is None:
                continue
            if np.linalg.norm(P[:3, :3] @ o.model.center + P[:3, 3]) - o.model.radius >= far:
                continue  # wholly behind it
            if _overlap(mine, object_roi(o.model, P, self.camera, 0)):
                out.append((j, P))
        return out

    def _scenes(self, others: list) -> list:
        """(ray-casting scene, pose) of the objects ``others`` ((index, pose) pairs), for the occlusion tests of points."""
        return [(self.trackers[j].occluder()[0], P) for j, P in others]

    def _set_cover(self, t: TrackerGoTrack, others: list, pose) -> None:
        """Give ``t``'s cues the :class:`Cover` of the objects ``others`` (indices, at ``poses``)
        over its box at ``pose`` (None: nothing covers it)."""
        box = object_roi(t.model, pose, self.camera, 2 * COVER_GROW_PX) if others else None
        outlines = [o for o in (_outline(self.trackers[j], P, self.camera) for j, P in others) if o is not None]
        cover = Cover(outlines, box) if box is not None and outlines else None
        for cue in (t.region, t.edges):
            if cue is not None and cue.views is not None:  # (an edge cue on renders has no sparse contour to cover)
                cue.cover = cover  # the cues' visibility hook (gotrack_cv/cues/cover.py)

    def _shared_moves(self, fr: Frame) -> dict:
        """index -> (moved, good) for the Lucas-Kanade objects tracked in the previous frame: one
        forward-backward call over the union of their boxes, when that union is no larger than the
        boxes together (the image pyramid is built once); else {} (each object runs its own)."""
        p = self.params
        group = [i for i, t in enumerate(self.trackers)
                 if t.tracking and t.points.flow is None and t.last_grey is self._frame.grey
                 and (t.params.points.lk_window, t.params.points.lk_levels, t.params.points.fb_px) == (p.points.lk_window, p.points.lk_levels, p.points.fb_px)]
        rois = [object_roi(self.trackers[i].model, self.trackers[i].pose, self.camera, 2 * p.points.lk_window) for i in group]
        group = [i for i, r in zip(group, rois) if r is not None]
        rois = [r for r in rois if r is not None]
        if not group:
            return {}
        box = (min(r[0] for r in rois), min(r[1] for r in rois), max(r[2] for r in rois), max(r[3] for r in rois))
        if _area(box) > sum(_area(r) for r in rois):
            return {}
        xs = [self.trackers[i].tracked_pixels for i in group]
        guesses = [self.trackers[i].expected_pixels() for i in group]
        guess = np.vstack([x if g is None else g for x, g in zip(xs, guesses)])  # the motion predictions
        moved, good = lk_moves(self._frame.grey, fr.grey, np.vstack(xs), box, p.points.lk_window, p.points.lk_levels, p.points.fb_px, guess)
        out, k = {}, 0
        for i, x in zip(group, xs):
            out[i] = (moved[k:k + len(x)], good[k:k + len(x)])
            k += len(x)
        return out

    @property
    def mean_ms(self) -> float:
        """Mean ms per :meth:`update`."""
        return self.total_ms / max(self.frames, 1)


def _area(box) -> int:
    return (box[2] - box[0]) * (box[3] - box[1])


def _overlap(a, b) -> bool:
    """Whether image boxes ``a`` and ``b`` (x0, y0, x1, y1; None: off the image) intersect."""
    return a is not None and b is not None and a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
