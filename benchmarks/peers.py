"""The classical OpenCV peers every benchmark runs in the same run as gotrack_cv: ``cv2.rapid``
(Rapid / GOS / OLS) as a refiner and as a tracker, a static pose and no refinement."""
from __future__ import annotations

import time

import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv.core.geometry import pose_from_rvec_tvec, rvec_tvec_from_pose

ONE_ITER = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1, 1.0)  # 2+ iterations assert in OpenCV 5.1
# cv2.rapid as a refiner: (search lines, search radius px, calls); coarse to fine.  Tuned on 10
# synthetic samples per object at 5 and 15 deg: a fixed radius of 20 px drifts more, 5 px alone
# cannot pull in 15 deg.
RAPID_SCHEDULE = ((200, 20, 3), (200, 10, 3), (200, 5, 4))
# ... and for small objects (LM-O's, 60-150 px across at ~1 m): the wide schedule runs off in depth
# there; of (128|64 lines) x (5|10 px) x (1|2 calls) and two-stage mixes, 64 lines / 5 px / 2 calls
# did best on the first 10 dev photos (refine_real.py's numbers for it are in docs/BENCHMARKS.md).
RAPID_SCHEDULE_SMALL = ((64, 5, 2),)


def _rapid_on(factory, model):
    """A cv2.rapid tracker on a <= 2k-triangle copy of ``model`` (more makes it slow, not better)."""
    d = model.decimated(2000)
    return factory(d.vertices.astype(np.float32), d.faces.astype(np.int32))


class RapidRefiner:
    """cv2.rapid.Rapid run as a refiner (``schedule`` of one-iteration compute() calls)."""

    def __init__(self, model, camera, schedule=RAPID_SCHEDULE):
        self.tracker = _rapid_on(cv2.rapid.Rapid_create, model)
        self.K, self.schedule = camera.K, schedule

    def refine(self, image, pose0):
        t0 = time.perf_counter()
        rvec, tvec = rvec_tvec_from_pose(pose0)
        calls = 0
        try:
            for num, radius, n in self.schedule:
                for _ in range(n):
                    _, rv, tv = self.tracker.compute(image, num, radius, self.K, rvec, tvec, ONE_ITER)
                    if tv[2] <= 0 or not np.isfinite(rv).all():
                        raise cv2.error("estimate behind the camera")
                    rvec, tvec, calls = rv, tv, calls + 1
        except cv2.error:  # lost the object: keep the last estimate
            pass
        return gt.RefineResult(pose_from_rvec_tvec(rvec, tvec), iterations=calls,
                               timings={"total": (time.perf_counter() - t0) * 1e3})


class NoRefinement:
    """Returns the pose it was given: the floor every refiner must not fall below."""

    def refine(self, image, pose0):
        return gt.RefineResult(np.asarray(pose0, float).copy(), timings={"total": 0.0})


class CvRapid:
    """A ``cv2.rapid`` tracker (``factory``: Rapid_create / GOSTracker_create / OLSTracker_create),
    ``calls`` one-iteration compute() calls per frame; keeps the last estimate when compute()
    raises or the object goes behind the camera."""

    def __init__(self, factory, model, camera, num, radius, calls):
        self.tracker = _rapid_on(factory, model)
        self.K, self.num, self.radius, self.calls = camera.K, num, radius, calls

    def init(self, bgr, pose):
        self.tracker.clearState()
        self.rvec, self.tvec = rvec_tvec_from_pose(pose)
        return True

    def update(self, bgr):
        rvec, tvec = self.rvec.copy(), self.tvec.copy()
        try:
            for _ in range(self.calls):
                _, rvec, tvec = self.tracker.compute(bgr, self.num, self.radius, self.K, rvec, tvec, ONE_ITER)
            ok = bool(tvec[2] > 0 and np.isfinite(rvec).all())
        except cv2.error:
            ok = False
        if ok:
            self.rvec, self.tvec = rvec, tvec
        return ok, pose_from_rvec_tvec(self.rvec, self.tvec)


class Static:
    """Never moves: the floor of a tracking benchmark."""

    def init(self, bgr, pose):
        self.pose = np.asarray(pose, float).copy()
        return True

    def update(self, bgr):
        return True, self.pose.copy()
