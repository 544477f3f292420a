"""The one pose convention of gotrack_cv, and the helpers that work on it.

Convention (used everywhere in the package):

* A **pose** is a 4x4 ``float64`` matrix ``T_m2c`` that maps homogeneous model points to
  camera coordinates: ``X_cam = T[:3, :3] @ X_model + T[:3, 3]``  (model -> camera).
* Camera axes follow OpenCV: x right, y down, z forward (out of the lens). A point in front
  of the camera has ``z > 0``.
* Translations are in the **mesh file's own units** (BOP meshes: millimetres).  Nothing in
  the package rescales silently.
* ``rvec`` is an OpenCV Rodrigues rotation vector (radians), ``tvec`` a 3-vector, both as
  accepted/returned by ``cv2.solvePnP``.
"""
from __future__ import annotations

import cv2
import numpy as np

from .errors import InvalidInputError, InvalidTypeError


def as_pose(pose, name: str = "pose") -> np.ndarray:
    """Validate and return ``pose`` as a 4x4 float64 rigid transform.

    Accepts a 4x4 matrix or a 3x4 ``[R|t]``. Raises :class:`InvalidInputError` naming
    ``name`` when the shape is wrong, an entry is not finite, or the rotation part is not a
    rotation (det != 1 or not orthonormal to 1e-2).  Small non-orthonormality (as in BOP
    ground truth) is projected onto SO(3).
    """
    try:
        T = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected a 4x4 numeric matrix, got {type(pose).__name__}") from exc
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise InvalidInputError(f"{name}: expected shape (4, 4) model->camera matrix, got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidInputError(f"{name}: contains NaN or infinite values")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise InvalidInputError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > 1e-2 or np.linalg.det(R) < 0:
        raise InvalidInputError(
            f"{name}: rotation part is not a rotation (|R R^T - I| = {err:.3g}, det = {np.linalg.det(R):.3g})")
    if err > 1e-9:
        T = T.copy()
        T[:3, :3] = project_to_so3(R)
    return T


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (Frobenius norm) to a 3x3 matrix, via SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def pose_from_rt(R, t) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def pose_from_rvec_tvec(rvec, tvec) -> np.ndarray:
    """4x4 pose from an OpenCV Rodrigues vector (rad) and a translation."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return pose_from_rt(R, tvec)


def rvec_tvec_from_pose(pose) -> tuple[np.ndarray, np.ndarray]:
    """(rvec 3x1, tvec 3x1) float64 from a 4x4 pose, as used by ``cv2.solvePnP``."""
    T = as_pose(pose)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    return rvec.reshape(3, 1), T[:3, 3].reshape(3, 1).copy()


def invert(pose) -> np.ndarray:
    """Inverse of a rigid transform (camera -> model for a model -> camera pose)."""
    T = np.asarray(pose, dtype=np.float64)
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def compose(*poses) -> np.ndarray:
    """Matrix product ``poses[0] @ poses[1] @ ...`` (apply the last one first)."""
    T = np.eye(4)
    for P in poses:
        T = T @ np.asarray(P, dtype=np.float64)
    return T


def transform_points(pose, points) -> np.ndarray:
    """Apply a 4x4 pose to Nx3 points; returns Nx3 float64."""
    T = np.asarray(pose, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return P @ T[:3, :3].T + T[:3, 3]


def rotation_error_deg(R_est, R_gt) -> float:
    """Geodesic angle between two rotations (3x3 or 4x4 poses), degrees."""
    Ra = np.asarray(R_est, dtype=np.float64)[:3, :3]
    Rb = np.asarray(R_gt, dtype=np.float64)[:3, :3]
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error(t_est, t_gt) -> float:
    """Euclidean distance between translations (3-vectors or 4x4 poses), model units."""
    a = np.asarray(t_est, dtype=np.float64)
    b = np.asarray(t_gt, dtype=np.float64)
    a = a[:3, 3] if a.shape == (4, 4) else a.reshape(3)
    b = b[:3, 3] if b.shape == (4, 4) else b.reshape(3)
    return float(np.linalg.norm(a - b))


def random_rotation(rng: np.random.Generator, max_angle_deg: float) -> np.ndarray:
    """Rotation about a uniformly random axis by an angle uniform in [0, max_angle_deg]."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_angle_deg))
    R, _ = cv2.Rodrigues(axis * angle)
    return R


def perturb_pose(pose, rng: np.random.Generator, rot_deg: float, trans: float,
                 exact: bool = True) -> np.ndarray:
    """Perturb a pose by a rotation about the object centre and a translation.

    ``exact=True`` uses exactly ``rot_deg`` degrees (random axis) and a translation of norm
    ``trans`` (random direction); ``exact=False`` draws both uniformly up to those values.
    The rotation is applied in the camera frame around the object's origin, so the object
    stays where it was in the image when ``trans == 0``.
    """
    T = as_pose(pose)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = rot_deg if exact else rng.uniform(0.0, rot_deg)
    dR, _ = cv2.Rodrigues(axis * np.radians(ang))
    d = rng.normal(size=3)
    d *= (trans if exact else rng.uniform(0.0, trans)) / np.linalg.norm(d)
    out = T.copy()
    out[:3, :3] = dR @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + d
    return out


def look_at_pose(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Model->camera pose of a camera at ``eye`` (model coords) looking at ``target``.

    The camera's y axis (down in the image) points opposite to ``up`` as far as possible.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    if abs(np.dot(up / np.linalg.norm(up), z)) > 0.999:
        up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, -up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_c2m = np.stack([x, y, z], axis=1)
    return invert(pose_from_rt(R_c2m, eye))


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors (a Fibonacci lattice on the sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def turned_about_center(T, center_model, R) -> np.ndarray:
    """``T`` (4x4 model->camera) with the rotation ``R`` (3x3, camera axes) applied about the
    object's centre (``center_model``, model coordinates): the centre stays where it is."""
    T = np.asarray(T, dtype=np.float64)
    c = T[:3, :3] @ np.asarray(center_model, dtype=np.float64) + T[:3, 3]
    out = T.copy()
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = R @ (T[:3, 3] - c) + c
    return out


def rotated_about_center(T, center_model, deg: float) -> list:
    """``T`` rotated by +-``deg`` about the camera x, y, z axes through the object's centre (six
    poses; none for ``deg`` <= 0): the hypotheses of re-acquisition and of the refiner's fallback."""
    if deg <= 0:
        return []
    return [turned_about_center(T, center_model, cv2.Rodrigues(axis * sign * np.radians(deg))[0])
            for axis in np.eye(3) for sign in (1.0, -1.0)]
