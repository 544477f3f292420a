"""2D-3D pose fitting (docs/METHOD.md, section Pose fitting): RANSAC PnP + Levenberg-Marquardt polish.

Solved in a pinhole camera (the crop camera), so distortion never enters here.  Never raises on
degenerate input: the result says ``ok=False``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import pose_from_rvec_tvec, rvec_tvec_from_pose
from .params import check_params

METHODS = {
    "epnp": None,  # classic cv2.solvePnPRansac with SOLVEPNP_EPNP
    "usac_default": cv2.USAC_DEFAULT,
    "usac_magsac": cv2.USAC_MAGSAC,
    "usac_accurate": cv2.USAC_ACCURATE,
    "usac_fast": cv2.USAC_FAST,
    "usac_prosac": cv2.USAC_PROSAC,
}


@dataclass
class PnPParams:
    """Settings of :func:`solve_pnp` (RANSAC on a subset, inliers on all points, LM polish)."""

    method: str = "epnp"          # "epnp" (EPnP in classic RANSAC) or a "usac_*" variant (OpenCV's USAC flags)
    threshold: float = 4.0        # RANSAC and inlier reprojection error, px
    iterations: int = 400         # RANSAC iterations at most
    confidence: float = 0.99      # RANSAC confidence
    ransac_points: int = 2000     # RANSAC runs on a random subset of at most this many points; inliers are counted on all
    refine_lm: bool = True        # polish with cv2.solvePnPRefineLM on all inliers (kept unless it loses > 2 % of them)
    min_points: int = 6           # fewer points or inliers: no pose (ok=False)
    usac_params: object = None    # a full cv2.UsacParams, overrides method, threshold and iterations

    def __post_init__(self):
        check_params(self, choices={"method": tuple(METHODS)}, positive=("threshold",), ratio=("confidence",),
                     at_least={"iterations": 1, "ransac_points": 6, "min_points": 4}, where="PnPParams")


@dataclass
class PnPResult:
    """``pose`` 4x4 model->camera (None when failed), ``inliers`` (N,) bool over the input,
    ``ok`` whether a pose in front of the camera was found."""

    pose: np.ndarray | None
    inliers: np.ndarray
    ok: bool

    @staticmethod
    def failed(n: int) -> "PnPResult":
        return PnPResult(None, np.zeros(n, bool), False)


def reprojection_errors(pose, points3d, points2d, K) -> np.ndarray:
    """(N,) pixel distances between ``points2d`` and ``points3d`` projected at ``pose``."""
    P = points3d @ pose[:3, :3].T + pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (P @ K.T)[:, :2] / P[:, 2:3]
    e = np.linalg.norm(uv - points2d, axis=1)
    e[~(P[:, 2] > 0) | ~np.isfinite(e)] = np.inf
    return e


def solve_pnp(points3d, points2d, K, params: PnPParams | None = None, rng=None) -> PnPResult:
    """Fit a pose to (N, 3) model points and (N, 2) pixels of the pinhole camera ``K``.

    RANSAC (EPnP or USAC) on at most ``ransac_points`` points, inliers on all points, then
    ``cv2.solvePnPRefineLM`` on all inliers.  Rejects poses that put the points behind the camera.
    """
    p = params or PnPParams()
    X = np.ascontiguousarray(points3d, dtype=np.float64).reshape(-1, 3)
    x = np.ascontiguousarray(points2d, dtype=np.float64).reshape(-1, 2)
    n = len(X)
    if n < p.min_points or not (np.isfinite(X).all() and np.isfinite(x).all()):
        return PnPResult.failed(n)
    if np.linalg.matrix_rank(X - X.mean(0), tol=1e-9 * max(1.0, np.abs(X).max())) < 2:
        return PnPResult.failed(n)  # all points on a line or a single point
    rng = rng or np.random.default_rng(0)
    sub = rng.choice(n, p.ransac_points, replace=False) if n > p.ransac_points else np.arange(n)
    try:
        if p.method == "epnp":
            ok, rvec, tvec, _ = cv2.solvePnPRansac(
                X[sub], x[sub], K, None, iterationsCount=p.iterations, reprojectionError=p.threshold,
                confidence=p.confidence, flags=cv2.SOLVEPNP_EPNP)
        elif p.usac_params is not None:
            ok, rvec, tvec, _ = cv2.solvePnPRansac(X[sub], x[sub], K, None, params=p.usac_params)
        else:
            ok, rvec, tvec, _ = cv2.solvePnPRansac(
                X[sub], x[sub], K, None, iterationsCount=p.iterations, reprojectionError=p.threshold,
                confidence=p.confidence, flags=METHODS[p.method])
    except cv2.error:
        return PnPResult.failed(n)
    if not ok or rvec is None or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        return PnPResult.failed(n)
    pose = pose_from_rvec_tvec(rvec, tvec)
    inl = reprojection_errors(pose, X, x, K) < p.threshold
    if p.refine_lm and inl.sum() >= p.min_points:
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], x[inl], K, None, rvec.copy(), tvec.copy())
        refined = pose_from_rvec_tvec(rvec, tvec)
        inl_r = reprojection_errors(refined, X, x, K) < p.threshold
        if np.isfinite(refined).all() and inl_r.sum() >= inl.sum() * 0.98:
            pose, inl = refined, inl_r
    centre_z = (X[inl].mean(0) @ pose[2, :3] + pose[2, 3]) if inl.any() else -1.0
    if inl.sum() < p.min_points or centre_z <= 0:
        return PnPResult.failed(n)
    return PnPResult(pose, inl, True)


def refine_lm(points3d, points2d, K, pose, threshold: float = 4.0, min_points: int = 6,
              coarse_threshold: float = 20.0) -> PnPResult:
    """Robust local fit from an initial ``pose``: LM on the points within ``coarse_threshold`` px
    of the initial pose (the motion since then may be several px), then LM again on those within
    ``threshold`` px of that estimate, unless they are (almost) the same points.  Cheaper than
    RANSAC when the initial pose is close."""
    X = np.ascontiguousarray(points3d, dtype=np.float64).reshape(-1, 3)
    x = np.ascontiguousarray(points2d, dtype=np.float64).reshape(-1, 2)
    rvec, tvec = rvec_tvec_from_pose(pose)
    cur = np.asarray(pose, np.float64)
    used = reprojection_errors(cur, X, x, K) < max(coarse_threshold, threshold)
    for _ in range(2):
        if used.sum() < min_points:
            return PnPResult.failed(len(X))
        rvec, tvec = cv2.solvePnPRefineLM(X[used], x[used], K, None, rvec, tvec)
        cur = pose_from_rvec_tvec(rvec, tvec)
        inl = reprojection_errors(cur, X, x, K) < threshold
        if (used & ~inl).sum() <= 0.01 * used.sum():
            break  # the second pass would fit (almost) the same points again
        used = inl
    ok = bool(np.isfinite(cur).all() and inl.sum() >= min_points)
    return PnPResult(cur if ok else None, inl, ok)
