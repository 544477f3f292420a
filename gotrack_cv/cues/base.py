"""The cue interface of the joint fit (docs/METHOD.md, section Joint pose fit).

A cue is a :class:`Modality` with three calls, the same for every cue (region, edges, points and
the learned ones to come):

- ``prepare(frame, pose, scale)``: linearisation data at ``pose`` (contour lines, samples...) for
  a search scale of ``scale`` px; returns how many residuals it can give (0: none, leave it out);
- ``residuals(pose)``: :class:`Residuals` linearised at ``pose``, with Jacobians in the update
  convention of :mod:`gotrack_cv.fit.optimize` (``theta``: a rotation vector about the object's
  centre in camera axes, then a translation), which :func:`projection_jacobian` gives for
  projected points; :func:`gotrack_cv.fit.optimize.fit` sums the cues' normal equations;
- ``score(frame, pose)``: how well ``pose`` agrees with the image by this cue, in [0, 1].

``frame`` is a :class:`Frame`: the image validated and converted once, shared by every cue and
every call of one fit (a raw image is accepted too and converted once per call).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera, as_bgr, as_gray
from . import kernels


class Frame:
    """One validated camera image, shared by every cue (and every tracked object) that looks at it
    (``name``: the argument named in a validation error):
    ``image`` as given (grey (H, W) uint8 stays grey; anything else becomes BGR uint8),
    ``grey`` (H, W) uint8 and ``bgr`` (H, W, 3) uint8 (each converted on first use when the image
    came in the other form), ``roi`` (x0, y0, x1, y1): the box derived images are computed in (the edge cue's
    gradients; None: the whole image), ``cache``: those derived images, per cue and scale."""

    def __init__(self, image, camera: Camera, name: str = "image", roi=None):
        if (isinstance(image, np.ndarray) and image.ndim == 2 and image.dtype == np.uint8
                and image.shape == (camera.height, camera.width)):
            self.image = self._grey = image
            self._bgr = None
        else:
            self.image = self._bgr = as_bgr(image, name, camera)
            self._grey = None
        self.camera, self.roi, self.cache = camera, roi, {}

    @property
    def bgr(self) -> np.ndarray:
        if self._bgr is None:
            self._bgr = cv2.cvtColor(self._grey, cv2.COLOR_GRAY2BGR)
        return self._bgr

    @property
    def grey(self) -> np.ndarray:
        if self._grey is None:
            self._grey = as_gray(self._bgr)
        return self._grey


def as_frame(image, camera: Camera) -> Frame:
    """``image`` itself when it is a :class:`Frame`, else a new one (validated once)."""
    return image if isinstance(image, Frame) else Frame(image, camera)


def projection_jacobian(P_cam: np.ndarray, c_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2, 6) derivative of the pinhole projection ``(u, v)`` of camera-frame points ``P_cam``
    with respect to ``theta`` (rotation about ``c_cam``, then translation)."""
    P = np.asarray(P_cam, np.float64)
    k = kernels.get()
    if k is not None:
        return k.projection_jacobian(P, np.asarray(c_cam, np.float64), float(K[0, 0]), float(K[1, 1]))
    X, Y, Z = P[:, 0], P[:, 1], np.maximum(P[:, 2], 1e-9)
    fx, fy = K[0, 0], K[1, 1]
    # d(u, v) / dP = (a, 0, b), (0, c, d)
    Z2 = Z ** 2
    a, b = fx / Z, -fx * X / Z2
    c, d = fy / Z, -fy * Y / Z2
    # dP / d(w, v): -[P - c]x for the rotation, identity for the translation; du . (w x q) =
    # w . (q x du), written out (np.cross is several times slower on these sizes)
    q = P - c_cam
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    J = np.empty((len(P), 2, 6))
    J[:, 0, 0] = q1 * b
    J[:, 0, 1] = q2 * a - q0 * b
    J[:, 0, 2] = -q1 * a
    J[:, 1, 0] = q1 * d - q2 * c
    J[:, 1, 1] = -q0 * d
    J[:, 1, 2] = q0 * c
    J[:, 0, 3], J[:, 0, 4], J[:, 0, 5] = a, 0.0, b
    J[:, 1, 3], J[:, 1, 4], J[:, 1, 5] = 0.0, c, d
    return J


def normal_jacobian(P_cam: np.ndarray, c_cam: np.ndarray, K: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(N, 6) derivative of ``n . (u, v)`` (``n`` (N, 2): fixed image directions, e.g. contour
    normals) of camera-frame points ``P_cam`` with respect to ``theta`` (:func:`projection_jacobian`)."""
    k = kernels.get()
    if k is not None:
        return k.normal_jacobian(np.asarray(P_cam, np.float64), np.asarray(c_cam, np.float64), float(K[0, 0]),
                                 float(K[1, 1]), np.asarray(n, np.float64))
    return np.einsum("nk,nkj->nj", n, projection_jacobian(P_cam, c_cam, K))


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
    """One cue of the joint fit (the interface: the module docstring).  ``weight`` scales its
    whole contribution."""

    weight: float = 1.0
    cover = None  # visibility hook: an object with hides(uv, dist) -> (N,) bool of points another object hides (cues/cover.py)

    @abstractmethod
    def prepare(self, frame: Frame, pose: np.ndarray, scale: float = 1.0) -> int:
        """Linearisation data at ``pose`` (4x4 model->camera) in ``frame`` for search scale
        ``scale`` (px); returns the number of usable residuals (0: leave the cue out)."""

    @abstractmethod
    def residuals(self, pose: np.ndarray) -> Residuals:
        """Residuals and Jacobian linearised at ``pose`` (4x4 model->camera), from the last ``prepare``."""

    @abstractmethod
    def score(self, frame: Frame, pose: np.ndarray) -> float:
        """Agreement of ``pose`` with ``frame`` by this cue, in [0, 1] (0 when out of view)."""


def huber_weights(r: np.ndarray, k: float) -> np.ndarray:
    """IRLS weights of the Huber loss with threshold ``k`` (same units as ``r``)."""
    a = np.abs(r)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
