"""The points cue: 2D-3D correspondences (model points and where flow or a matcher put them)."""
from __future__ import annotations

import numpy as np

from ..core.errors import InvalidInputError
from ..core.pnp import reprojection_errors
from . import kernels
from .base import Frame, Modality, Residuals, huber_weights, projection_jacobian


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

    def prepare(self, frame: Frame, pose, scale: float = 1.0) -> int:
        """Nothing to prepare (the correspondences are the image evidence); the point count."""
        return len(self.X)

    def score(self, frame: Frame, pose) -> float:
        """Weighted share in [0, 1] of the correspondences that ``pose`` reprojects within
        ``huber_px`` (0 without correspondences)."""
        total = self.pw.sum()
        return float(self.pw[self.errors(pose) <= self.huber].sum() / total) if total > 0 else 0.0

    def errors(self, pose) -> np.ndarray:
        """(N,) reprojection error in px at ``pose`` (inf behind the camera)."""
        return reprojection_errors(pose, self.X, self.x, self.K)

    def residuals(self, pose) -> Residuals:
        if not len(self.X):
            return Residuals.empty()
        P = self.X @ pose[:3, :3].T + pose[:3, 3]
        c = pose[:3, :3] @ self.center + pose[:3, 3]
        k = kernels.get()
        if k is not None:
            K = self.K
            return Residuals(*k.point_residuals(P, c, self.x, K[0, 0], K[1, 1], K[0, 2], K[1, 2], self.sigma,
                                                self.huber / self.sigma, self.pw))
        front = P[:, 2] > 1e-9
        Z = np.where(front, P[:, 2], 1.0)
        uv = P[:, :2] / Z[:, None] * self.K[[0, 1], [0, 1]] + self.K[:2, 2]
        J = projection_jacobian(P, c, self.K) / self.sigma
        r = (uv - self.x) / self.sigma
        e = np.linalg.norm(r, axis=1)
        w = huber_weights(e, self.huber / self.sigma) * self.pw * front
        return Residuals(r.reshape(-1), J.reshape(-1, 6), np.repeat(w, 2))
