"""Starting a tracker from a 2D box: the one place that says which estimator a tracker hands a
box ``(x, y, w, h)`` to (:class:`~gotrack_cv.pose.estimate.PoseEstimator` by default), so that
:mod:`gotrack_cv.tracking.track` knows only the factory (``TrackerGoTrack(..., estimator=...)``
takes another object or factory)."""
from __future__ import annotations

import numpy as np

from ..pose.estimate import PoseEstimator, validate_box

__all__ = ["box_estimator", "is_box", "validate_box"]


def is_box(pose_or_box) -> bool:
    """The one rule by which ``init`` / ``add`` tell a 2D box from a pose: four numbers ``(x, y,
    w, h)`` are a box; anything else is taken as a pose (4x4 or 3x4 ``[R|t]``, checked by
    :func:`~gotrack_cv.core.geometry.as_pose`)."""
    return np.size(pose_or_box) == 4


def box_estimator(model, camera) -> PoseEstimator:
    """The default estimator of ``TrackerGoTrack.init(frame, box)``: the object's pose from a box."""
    return PoseEstimator.create(model, camera)
