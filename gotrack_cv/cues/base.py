"""The cue interface of the joint fit (docs/METHOD.md, section Joint pose fit).

A cue is a :class:`Modality`: it linearises its residuals at a pose as :class:`Residuals`, with
Jacobians in the update convention of :mod:`gotrack_cv.fit.optimize` (``theta``: a rotation vector
about the object's centre in camera axes, then a translation), which :func:`projection_jacobian`
gives for projected points.  :func:`gotrack_cv.fit.optimize.fit` sums the cues' normal equations.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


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
