"""Standard 6DoF pose metrics: ADD, ADD-S, AUC, 5cm-5deg, and BOP's MSSD / MSPD recalls.

Poses follow :mod:`gotrack_cv.core.geometry` (4x4 model->camera, translation in mesh units, e.g. mm).
Distances are returned in mesh units, reprojection errors in pixels, angles in degrees.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.geometry import as_pose, rotation_error_deg, transform_points, translation_error

__all__ = ["add", "adds", "auc", "cm_deg_success", "mssd", "mspd", "average_recall", "mssd_recall",
           "mspd_recall", "symmetries_from_models_info", "rotation_error_deg", "translation_error",
           "MSSD_THRESHOLDS", "MSPD_THRESHOLDS"]

#: BOP MSSD thresholds, fractions of the object diameter (0.05, 0.10, ..., 0.50).
MSSD_THRESHOLDS = np.linspace(0.05, 0.5, 10)
#: BOP MSPD thresholds in pixels for a 640 px wide image (5, 10, ..., 50).
MSPD_THRESHOLDS = np.linspace(5.0, 50.0, 10)


def _points(points, name: str = "points") -> np.ndarray:
    try:
        P = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected an Nx3 numeric array, got {type(points).__name__}") from exc
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise InvalidInputError(f"{name}: expected a non-empty Nx3 array, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InvalidInputError(f"{name}: contains NaN or infinite values")
    return P


def _errors(errors, name: str = "errors") -> np.ndarray:
    """1-D float array; NaN becomes inf (a failure)."""
    try:
        e = np.asarray(errors, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected a 1-D numeric array, got {type(errors).__name__}") from exc
    if e.size == 0:
        raise InvalidInputError(f"{name}: is empty")
    return np.where(np.isnan(e), np.inf, e)


def _positive(value, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise InvalidInputError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _symmetries(symmetries) -> np.ndarray:
    if symmetries is None:
        return np.eye(4)[None]
    S = [as_pose(s, f"symmetries[{i}]") for i, s in enumerate(symmetries)]
    if not S:
        raise InvalidInputError("symmetries: is empty (pass None for identity only)")
    return np.stack(S)


def add(pose_est, pose_gt, points) -> float:
    """ADD: mean distance (mesh units) between model ``points`` (Nx3) under both poses."""
    P = _points(points)
    d = transform_points(as_pose(pose_est, "pose_est"), P) - transform_points(as_pose(pose_gt, "pose_gt"), P)
    return float(np.linalg.norm(d, axis=1).mean())


def adds(pose_est, pose_gt, points) -> float:
    """ADD-S: mean distance (mesh units) from each model point under ``pose_est`` to the
    closest model point under ``pose_gt`` (points Nx3; for symmetric objects)."""
    from scipy.spatial import cKDTree  # here, not at the top: ``import gotrack_cv`` stays free of scipy.spatial

    P = _points(points)
    dist, _ = cKDTree(transform_points(as_pose(pose_gt, "pose_gt"), P)).query(
        transform_points(as_pose(pose_est, "pose_est"), P))
    return float(dist.mean())


def auc(errors, max_threshold, n_steps: int | None = None) -> float:
    """Area under the accuracy-vs-threshold curve for thresholds 0..``max_threshold``, in [0, 100].

    ``accuracy(t)`` is the share of ``errors`` <= t; ``max_threshold`` is in the errors' units
    (YCB-V / PoseCNN: 10 cm, i.e. ``100`` for errors in mm).  Inf/NaN errors are failures.

    ``n_steps=None`` (default) integrates the empirical step curve exactly:
    ``100 * mean(clip(1 - e / max_threshold, 0, 1))``.  An integer uses the trapezoid rule on the
    uniform grid ``linspace(0, max_threshold, n_steps + 1)``, which converges to the exact value.
    (PoseCNN's VOC-style ``VOCap`` instead uses right-endpoint steps on the sorted errors and
    overestimates by up to ``100 / len(errors)``.)
    """
    e = _errors(errors)
    m = _positive(max_threshold, "max_threshold")
    if n_steps is None:
        return float(100.0 * np.clip(1.0 - e / m, 0.0, 1.0).mean())
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise InvalidInputError(f"n_steps: expected a positive integer or None, got {n_steps!r}")
    t = np.linspace(0.0, m, int(n_steps) + 1)
    acc = np.searchsorted(np.sort(e), t, side="right") / e.size
    return float(100.0 * np.trapezoid(acc, t) / m)


def cm_deg_success(pose_est, pose_gt, cm: float = 5.0, deg: float = 5.0, units_per_cm: float = 10.0) -> bool:
    """True when translation error < ``cm`` cm and rotation error < ``deg`` degrees.

    ``units_per_cm`` converts centimetres to mesh units (10 for mm meshes, 0.01 for metres).
    """
    Te, Tg = as_pose(pose_est, "pose_est"), as_pose(pose_gt, "pose_gt")
    return bool(translation_error(Te, Tg) < cm * _positive(units_per_cm, "units_per_cm")
                and rotation_error_deg(Te, Tg) < deg)


def _sym_gt_points(pose_gt, points, symmetries) -> tuple[np.ndarray, np.ndarray]:
    """(Nx3 model points, SxNx3 points under ``pose_gt @ S`` for every symmetry S)."""
    P = _points(points)
    T = as_pose(pose_gt, "pose_gt") @ _symmetries(symmetries)
    return P, np.einsum("sij,nj->sni", T[:, :3, :3], P) + T[:, None, :3, 3]


def mssd(pose_est, pose_gt, points, symmetries=None) -> float:
    """BOP Maximum Symmetry-Aware Surface Distance (mesh units).

    ``min_S max_x || T_est x - T_gt S x ||`` over model points x (Nx3) and symmetry
    transforms S (list of 4x4 in model coordinates; ``None``: identity only).
    """
    P, Pg = _sym_gt_points(pose_gt, points, symmetries)
    Pe = transform_points(as_pose(pose_est, "pose_est"), P)
    return float(np.linalg.norm(Pe[None] - Pg, axis=2).max(axis=1).min())


def mspd(pose_est, pose_gt, points, K, symmetries=None) -> float:
    """BOP Maximum Symmetry-Aware Projection Distance (pixels).

    ``min_S max_x || proj(T_est x) - proj(T_gt S x) ||`` with ``K`` a 3x3 intrinsic matrix or a
    :class:`~gotrack_cv.core.camera.Camera` (whose distortion is then applied).
    """
    P, Pg = _sym_gt_points(pose_gt, points, symmetries)
    cam = K if isinstance(K, Camera) else Camera(K, 1, 1)
    Pe = cam.project(transform_points(as_pose(pose_est, "pose_est"), P))
    uv_g = cam.project(Pg.reshape(-1, 3)).reshape(len(Pg), -1, 2)
    return float(np.linalg.norm(Pe[None] - uv_g, axis=2).max(axis=1).min())


def average_recall(errors, thresholds) -> float:
    """Mean over ``thresholds`` of the share of ``errors`` strictly below it, in [0, 1].

    ``thresholds`` may be (T,) or (T, N) (per-error thresholds).  Inf/NaN errors (e.g. missing
    estimates) are failures.
    """
    e = _errors(errors)
    th = np.asarray(thresholds, dtype=np.float64)
    if th.size == 0 or th.ndim > 2:
        raise InvalidInputError(f"thresholds: expected shape (T,) or (T, N), got {th.shape}")
    th = th.reshape(len(th), -1)
    if th.shape[1] not in (1, e.size):
        raise InvalidInputError(f"thresholds: {th.shape[1]} columns do not match {e.size} errors")
    return float((e[None] < th).mean())


def mssd_recall(errors, diameter) -> float:
    """BOP AR_MSSD: average recall of MSSD ``errors`` over thresholds 0.05..0.5 x ``diameter``
    (step 0.05; ``diameter`` scalar or one per error, mesh units)."""
    d = np.asarray(diameter, dtype=np.float64).reshape(-1)
    if d.size == 0 or not np.all(np.isfinite(d) & (d > 0)):
        raise InvalidInputError(f"diameter: expected positive finite value(s), got {diameter!r}")
    return average_recall(errors, MSSD_THRESHOLDS[:, None] * d[None])


def mspd_recall(errors, image_width: float = 640) -> float:
    """BOP AR_MSPD: average recall of MSPD ``errors`` (px) over thresholds 5..50 px (step 5)
    scaled by ``image_width / 640``."""
    return average_recall(errors, MSPD_THRESHOLDS * _positive(image_width, "image_width") / 640.0)


def symmetries_from_models_info(info: dict, n_continuous: int = 36) -> np.ndarray:
    """Symmetry transforms (M, 4, 4) of one BOP ``models_info`` entry, identity first.

    ``symmetries_discrete``: row-major 4x4 lists, translation in mm.  Each of
    ``symmetries_continuous`` (``axis``, ``offset`` mm) is sampled every ``360 / n_continuous``
    degrees (including 0).  The result holds every product continuous x discrete, as in the BOP
    toolkit (which, unlike here, leaves out the identity when continuous symmetries exist).
    """
    if not isinstance(info, dict):
        raise InvalidTypeError(f"info: expected a models_info dict, got {type(info).__name__}")
    if isinstance(n_continuous, bool) or not isinstance(n_continuous, (int, np.integer)) or n_continuous < 1:
        raise InvalidInputError(f"n_continuous: expected a positive integer, got {n_continuous!r}")
    syms = [np.eye(4)] + [as_pose(np.reshape(np.asarray(s, dtype=np.float64), (4, 4)),
                                  f"symmetries_discrete[{i}]")
                          for i, s in enumerate(info.get("symmetries_discrete", []))]
    for i, c in enumerate(info.get("symmetries_continuous", [])):
        axis = np.asarray(c.get("axis", ()), dtype=np.float64).reshape(-1)
        offset = np.asarray(c.get("offset", (0, 0, 0)), dtype=np.float64).reshape(-1)
        if axis.shape != (3,) or offset.shape != (3,) or not np.isfinite(axis).all() or not np.any(axis):
            raise InvalidInputError(f"symmetries_continuous[{i}]: expected 'axis' (non-zero 3) and 'offset' (3)")
        axis /= np.linalg.norm(axis)
        cont = []
        for a in np.arange(n_continuous) * (2.0 * np.pi / n_continuous):
            C = np.eye(4)
            C[:3, :3] = cv2.Rodrigues(axis * a)[0]
            C[:3, 3] = offset - C[:3, :3] @ offset
            cont.append(C)
        syms = [C @ S for C in cont for S in syms]
    return np.stack(syms)
