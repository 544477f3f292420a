"""The tracker's point tracks (docs/METHOD.md, section Tracking): model points seeded from the
model at a pose (:func:`~gotrack_cv.tracking.f2f.seed_tracks`), moved to each new frame by sparse
pyramidal Lucas-Kanade with a forward-backward check (``flow="lk"``) or a dense flow backend on a
virtual crop, lifted onto the model again where the pose was corrected."""
from __future__ import annotations

import numpy as np

from ..core.camera import Camera
from ..core.flow import create_flow
from ..core.model import ObjectModel
from .f2f import Frame, PointTracks, cast, dense_moves, lk_moves, object_roi, seed_tracks, union_roi
from .params import PointParams


class PointTracker:
    """The tracked points of one object (``tracks``) and the grey frame they were last seen in
    (``grey``); ``scene``: the model's ray-casting scene (seeding, re-anchoring)."""

    Params = PointParams

    def __init__(self, model: ObjectModel, camera: Camera, scene, params: PointParams | None = None):
        self.model, self.camera, self.scene = model, camera, scene
        self.params = p = params or PointParams()
        self.flow = None if p.flow == "lk" else create_flow(p.flow, **p.flow_kwargs)  # None: Lucas-Kanade
        self.tracks = PointTracks.empty()
        self.grey: np.ndarray | None = None
        self.seeded = 1  # points after the last seeding: replenish relative to what the object offers

    def restart(self, frame: Frame, tracks: PointTracks) -> None:
        """Track ``tracks``, seen at their pixels in ``frame``."""
        self.tracks, self.grey = tracks, frame.grey

    def moves(self, frame: Frame, pose, pred=None, guess=None):
        """(moved (N, 2), good (N,)) of the points from their last frame (the object at ``pose``) to
        ``frame``; ``pred``: the pose predicted there and ``guess`` the points' pixels at it (where
        Lucas-Kanade starts; None: at their last pixels)."""
        p, tr = self.params, self.tracks
        if self.flow is None:
            roi = object_roi(self.model, pose, self.camera, 2 * p.lk_window)
            if guess is not None:
                roi = union_roi(roi, object_roi(self.model, pred, self.camera, 2 * p.lk_window))
            return lk_moves(self.grey, frame.grey, tr.x, roi, p.lk_window, p.lk_levels, p.fb_px, guess)
        return dense_moves(self.flow, self.model, pose, self.camera, self.grey, frame.grey, tr.x,
                           p.crop_size, p.margin)

    def moves_anywhere(self, frame: Frame):
        """(moved, good) by Lucas-Kanade over the whole image with one pyramid level more and twice
        the forward-backward tolerance: re-acquisition from the last frame the points were seen in."""
        p = self.params
        roi = (0, 0, self.camera.width, self.camera.height)
        return lk_moves(self.grey, frame.grey, self.tracks.x, roi, p.lk_window, p.lk_levels + 1, 2 * p.fb_px)

    def seed(self, frame: Frame, pose, tracks: PointTracks, occluders=()) -> PointTracks:
        """``tracks`` and new points seeded at ``pose`` in ``frame`` up to ``n_points`` (none behind
        ``occluders``: (scene, pose) of other objects)."""
        new = seed_tracks(self.scene, self.model, pose, self.camera, frame.grey,
                          self.params.n_points - len(tracks), tracks.x, occluders)
        out = tracks.concat(new) if len(tracks) else new
        self.seeded = max(len(out), 1)
        return out

    def needs_seeding(self) -> bool:
        """Fewer than ``replenish`` of the last seeding's points remain."""
        return len(self.tracks) < self.params.replenish * self.seeded

    def reanchor(self, pose, min_hits: int = 0) -> None:
        """Lift the points' pixels onto the model at ``pose`` again (points seeded at a pose since
        corrected would keep pulling back towards it); only when at least ``min_hits`` land on it."""
        tr = self.tracks
        hit, _, X, n = cast(self.scene, pose, self.camera, tr.x)
        if hit.sum() >= min_hits:
            self.tracks = PointTracks(X[hit], tr.x[hit], n[hit], tr.age[hit])
