"""MultiTracker: several objects in one video, in the shape of OpenCV's legacy ``cv2.MultiTracker``
(docs/METHOD.md, section Tracking).

Per frame the image is validated and converted to grey once; the tracked points of every object
that was tracked in the previous frame move in one forward-backward Lucas-Kanade call over the
union of their boxes (one image pyramid for all) when the objects are close together; each
object's fit then drops its points hidden behind the others whose boxes overlap its own (their
meshes ray-cast at their current poses), so a tracked object is not mistaken for another's
background.  A lost object re-acquires on its own; it never stops the others.
"""
from __future__ import annotations

import time

import numpy as np

from ..core.camera import Camera
from ..core.errors import GoTrackError, InvalidTypeError
from .f2f import Frame, lk_moves, object_roi
from ..core.model import ObjectModel
from .track import TrackerGoTrack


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
        # no point is seeded on this object where another one covers it
        tracker.init(fr, pose, occluders=[t.occluder() for t in self.trackers if t.tracking])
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
        out = []
        for i, t in enumerate(self.trackers):
            mine = object_roi(t.model, t.pose, self.camera, 2 * t.params.lk_window)
            others = [o.occluder() for j, o in enumerate(self.trackers)
                      if j != i and o.tracking and _overlap(mine, object_roi(o.model, o.pose, self.camera, 0))]
            out.append(t.step(fr, others, moves.get(i)))
        self._frame = fr
        self.total_ms += (time.perf_counter() - t0) * 1e3
        self.frames += 1
        return out

    def _shared_moves(self, fr: Frame) -> dict:
        """index -> (moved, good) for the Lucas-Kanade objects tracked in the previous frame: one
        forward-backward call over the union of their boxes, when that union is no larger than the
        boxes together (the image pyramid is built once); else {} (each object runs its own)."""
        p = self.params
        group = [i for i, t in enumerate(self.trackers)
                 if t.tracking and t.flow is None and t.last_grey is self._frame.grey and t.params.mode == "f2f"
                 and (t.params.lk_window, t.params.lk_levels, t.params.fb_px) == (p.lk_window, p.lk_levels, p.fb_px)]
        rois = [object_roi(self.trackers[i].model, self.trackers[i].pose, self.camera, 2 * p.lk_window) for i in group]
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
        moved, good = lk_moves(self._frame.grey, fr.grey, np.vstack(xs), box, p.lk_window, p.lk_levels, p.fb_px, guess)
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
