"""Starting a tracker from a 2D box: the one place that says which estimator a tracker hands a
box ``(x, y, w, h)`` to (:class:`~gotrack_cv.pose.estimate.PoseEstimator` by default), so that
:mod:`gotrack_cv.tracking.track` knows only the factory (``TrackerGoTrack(..., estimator=...)``
takes another object or factory)."""
from __future__ import annotations

from ..pose.estimate import PoseEstimator, validate_box

__all__ = ["box_estimator", "validate_box"]


def box_estimator(model, camera) -> PoseEstimator:
    """The default estimator of ``TrackerGoTrack.init(frame, box)``: the object's pose from a box."""
    return PoseEstimator.create(model, camera)
