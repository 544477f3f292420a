"""One robust pose fit over several cues (docs/METHOD.md, section Joint pose fit).

Every cue (2D-3D points moved by flow, colour statistics along the contour, edges...) is a
:class:`Modality` that linearises its residuals at a pose; :func:`fit` sums their weighted normal
equations and takes damped Gauss-Newton steps, with a Tikhonov prior that pulls the update towards
the start pose, as ICG (Stoiber et al., "Iterative Corresponding Geometry", CVPR 2022) does.

Update convention, used by every cue: ``theta`` (6,) is a rotation vector (rad) about the object's
centre, in camera axes, followed by a translation (camera axes, model units)::

    c = R @ center + t;   R' = dR @ R;   t' = dR @ (t - c) + c + dt

Rotating about the object's centre rather than the camera's origin keeps rotation and translation
nearly decoupled, so the prior's two scales mean what they say.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InvalidInputError
from .pnp import reprojection_errors


def apply_update(pose: np.ndarray, theta, center_model) -> np.ndarray:
    """``pose`` moved by ``theta`` (see the module docstring); returns a new 4x4 pose."""
    theta = np.asarray(theta, np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    c = R @ np.asarray(center_model, np.float64) + t
    dR = cv2.Rodrigues(theta[:3])[0]
    out = np.eye(4)
    out[:3, :3] = dR @ R
    out[:3, 3] = dR @ (t - c) + c + theta[3:]
    return out


def projection_jacobian(P_cam: np.ndarray, c_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2, 6) derivative of the pinhole projection ``(u, v)`` of camera-frame points ``P_cam``
    with respect to ``theta`` (rotation about ``c_cam``, then translation)."""
    P = np.asarray(P_cam, np.float64)
    X, Y, Z = P[:, 0], P[:, 1], np.maximum(P[:, 2], 1e-9)
    fx, fy = K[0, 0], K[1, 1]
    # d(u, v) / dP
    du = np.stack([fx / Z, np.zeros_like(Z), -fx * X / Z ** 2], 1)
    dv = np.stack([np.zeros_like(Z), fy / Z, -fy * Y / Z ** 2], 1)
    # dP / d(w, v): -[P - c]x for the rotation, identity for the translation; du . (w x q) =
    # w . (q x du), written out (du[1] = dv[0] = 0; np.cross is several times slower on these sizes)
    q = P - c_cam
    J = np.empty((len(P), 2, 6))
    J[:, 0, 0] = q[:, 1] * du[:, 2]
    J[:, 0, 1] = q[:, 2] * du[:, 0] - q[:, 0] * du[:, 2]
    J[:, 0, 2] = -q[:, 1] * du[:, 0]
    J[:, 1, 0] = q[:, 1] * dv[:, 2] - q[:, 2] * dv[:, 1]
    J[:, 1, 1] = -q[:, 0] * dv[:, 2]
    J[:, 1, 2] = q[:, 0] * dv[:, 1]
    J[:, 0, 3:] = du
    J[:, 1, 3:] = dv
    return J


@dataclass
class Residuals:
    """Linearised residuals of one cue: ``r`` (N,) in units of the cue's own sigma, ``J`` (N, 6)
    = d r / d theta, ``w`` (N,) weights >= 0 (robust weights already applied by the cue)."""

    r: np.ndarray
    J: np.ndarray
    w: np.ndarray

    @staticmethod
    def empty() -> "Residuals":
        return Residuals(np.zeros(0), np.zeros((0, 6)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.r)


class Modality(ABC):
    """One cue of the joint fit.  ``weight`` scales its whole contribution."""

    weight: float = 1.0

    @abstractmethod
    def residuals(self, pose: np.ndarray) -> Residuals:
        """Residuals and Jacobian linearised at ``pose`` (4x4 model->camera)."""


def huber_weights(r: np.ndarray, k: float) -> np.ndarray:
    """IRLS weights of the Huber loss with threshold ``k`` (same units as ``r``)."""
    a = np.abs(r)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))


class PointModality(Modality):
    """2D-3D correspondences: reprojection residuals (2 rows per point) in px / ``sigma_px``,
    Huber-weighted beyond ``huber_px``; ``weights`` (N,) per point (default 1)."""

    def __init__(self, K, points3d, points2d, weights=None, sigma_px: float = 1.0, huber_px: float = 2.0,
                 weight: float = 1.0):
        self.K = np.asarray(K, np.float64)
        self.X = np.asarray(points3d, np.float64).reshape(-1, 3)
        self.x = np.asarray(points2d, np.float64).reshape(-1, 2)
        if len(self.X) != len(self.x):
            raise InvalidInputError(f"points2d: expected {len(self.X)} points like points3d, got {len(self.x)}")
        self.pw = np.ones(len(self.X)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
        self.sigma, self.huber, self.weight = float(sigma_px), float(huber_px), float(weight)
        self.center = np.zeros(3)  # set by fit(): the object centre in model coordinates

    def errors(self, pose) -> np.ndarray:
        """(N,) reprojection error in px at ``pose`` (inf behind the camera)."""
        return reprojection_errors(pose, self.X, self.x, self.K)

    def residuals(self, pose) -> Residuals:
        if not len(self.X):
            return Residuals.empty()
        P = self.X @ pose[:3, :3].T + pose[:3, 3]
        front = P[:, 2] > 1e-9
        Z = np.where(front, P[:, 2], 1.0)
        uv = P[:, :2] / Z[:, None] * self.K[[0, 1], [0, 1]] + self.K[:2, 2]
        c = pose[:3, :3] @ self.center + pose[:3, 3]
        J = projection_jacobian(P, c, self.K) / self.sigma
        r = (uv - self.x) / self.sigma
        e = np.linalg.norm(r, axis=1)
        w = huber_weights(e, self.huber / self.sigma) * self.pw * front
        return Residuals(r.reshape(-1), J.reshape(-1, 6), np.repeat(w, 2))


@dataclass
class FitParams:
    """Settings of :func:`fit`."""

    iterations: int = 3            # Gauss-Newton steps
    damping: float = 1e-3          # Levenberg-Marquardt damping, relative to the Hessian's diagonal
    step_rot: float = 0.0          # Tikhonov damping of each step's rotation (1 / rad^2), as ICG's
    step_trans: float = 0.0        # ... and translation (1 / diameter^2): tames weakly observed directions
    prior_rot: float = 0.0         # Tikhonov prior pulling the total update back to the start (1 / rad^2)
    prior_trans: float = 0.0       # ... and its translation part (1 / diameter^2)
    max_step_rot_deg: float = 10.0  # steps are clipped to this rotation (deg) ...
    max_step_trans: float = 0.1    # ... and this translation (fraction of the object diameter)
    stop_rot_deg: float = 0.01     # stop when a step is smaller than this rotation (deg) ...
    stop_trans: float = 1e-4       # ... and this translation (fraction of the object diameter)
    final_cost: bool = True        # evaluate the cost at the final pose (one more linearisation of every cue)


@dataclass
class FitResult:
    """Outcome of :func:`fit`: ``pose``, weighted squared cost at the start and at the end (the
    last linearisation's when ``final_cost`` is off),
    ``iterations`` run, ``information`` = the 6x6 Gauss-Newton Hessian at the end (its smallest
    eigenvalues show the directions the cues leave unconstrained), ``n_residuals`` used."""

    pose: np.ndarray
    cost_start: float = 0.0
    cost: float = 0.0
    iterations: int = 0
    information: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    n_residuals: int = 0


def normal_equations(modalities, pose) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Sum over cues of (J^T W J, J^T W r, r^T W r, count), each scaled by the cue's weight."""
    H, g, cost, n = np.zeros((6, 6)), np.zeros(6), 0.0, 0
    for m in modalities:
        res = m.residuals(pose)
        if not len(res):
            continue
        w = res.w * m.weight
        Jw = res.J * w[:, None]
        H += Jw.T @ res.J
        g += Jw.T @ res.r
        cost += float(w @ (res.r ** 2))
        n += int((w > 0).sum())
    return H, g, cost, n


def fit(modalities, pose, center_model, diameter: float, params: FitParams | None = None) -> FitResult:
    """Damped Gauss-Newton over the sum of the cues' residuals, from ``pose``.

    ``center_model`` is the object's centre (model coordinates, the rotation pivot); ``diameter``
    scales the step limits and stop tests.  Never returns a non-finite pose: a step that is not
    finite ends the fit at the last finite pose.
    """
    p = params or FitParams()
    pose = np.asarray(pose, np.float64).copy()
    center = np.asarray(center_model, np.float64)
    for m in modalities:
        if isinstance(m, PointModality):
            m.center = center
    d2 = max(diameter, 1e-12) ** 2
    prior = np.diag([p.prior_rot] * 3 + [p.prior_trans / d2] * 3)
    damp = np.diag([p.step_rot] * 3 + [p.step_trans / d2] * 3)
    out = FitResult(pose.copy())
    total = np.zeros(6)  # the update so far: the prior pulls it back towards the start pose
    for it in range(p.iterations):
        H, g, cost, n = normal_equations(modalities, pose)
        if it == 0:
            out.cost_start = cost
        out.cost, out.information, out.n_residuals = cost, H, n
        if n == 0:
            break
        A = H + prior + damp + p.damping * np.diag(np.maximum(np.diag(H), 1e-12))
        try:
            step = -np.linalg.solve(A, g + prior @ total)
        except np.linalg.LinAlgError:
            break
        if not np.isfinite(step).all():
            break
        rot = np.linalg.norm(step[:3])
        max_rot = np.radians(p.max_step_rot_deg)
        if rot > max_rot:
            step[:3] *= max_rot / rot
        tr = np.linalg.norm(step[3:])
        max_tr = p.max_step_trans * diameter
        if tr > max_tr:
            step[3:] *= max_tr / tr
        pose = apply_update(pose, step, center)
        total += step
        out.pose, out.iterations = pose.copy(), it + 1
        if np.degrees(np.linalg.norm(step[:3])) < p.stop_rot_deg and np.linalg.norm(step[3:]) < p.stop_trans * diameter:
            break
    if out.iterations and p.final_cost:
        out.cost = normal_equations(modalities, out.pose)[2]
    return out
