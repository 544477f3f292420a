"""Pinhole camera with optional OpenCV distortion, and image validation helpers.

Pixel convention: OpenCV's, the centre of the top-left pixel is (0, 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputFileError, InvalidInputError, InvalidTypeError
from .files import read_json
from .imgops import grey


@dataclass
class Camera:
    """Pinhole camera ``K`` (3x3), image size ``width`` x ``height`` px, distortion ``dist``.

    ``dist`` follows OpenCV (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]) and may be
    ``None`` (no distortion).  Raises :class:`InvalidInputError` on malformed values.
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray | None = field(default=None)

    def __post_init__(self):
        try:
            K = np.asarray(self.K, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"K: expected a 3x3 numeric matrix, got {type(self.K).__name__}") from exc
        if K.shape == (9,):
            K = K.reshape(3, 3)
        if K.shape != (3, 3):
            raise InvalidInputError(f"K: expected shape (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise InvalidInputError("K: contains NaN or infinite values")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InvalidInputError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            raise InvalidInputError(f"K: last row must be [0, 0, 1] and K[1,0] == 0, got {K.tolist()}")
        self.K = K
        for nm in ("width", "height"):
            v = getattr(self, nm)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (
                    isinstance(v, float) and float(v).is_integer()):
                raise InvalidTypeError(f"{nm}: expected a positive integer, got {v!r}")
            if int(v) <= 0:
                raise InvalidInputError(f"{nm}: expected a positive integer, got {v!r}")
            setattr(self, nm, int(v))
        if self.dist is not None:
            d = np.asarray(self.dist, dtype=np.float64).reshape(-1)
            if d.size not in (4, 5, 8, 12, 14):
                raise InvalidInputError(f"dist: OpenCV distortion needs 4, 5, 8, 12 or 14 coefficients, got {d.size}")
            if not np.all(np.isfinite(d)):
                raise InvalidInputError("dist: contains NaN or infinite values")
            self.dist = None if not np.any(d) else d

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_json(cls, path) -> "Camera":
        """Read ``{"K": 3x3 or 9, "width", "height", "dist"?}`` or a BOP ``camera.json``
        (``fx, fy, cx, cy, width, height``); a missing or invalid file raises
        :class:`~gotrack_cv.core.errors.InputFileError` naming it."""
        d = read_json(path, "camera file")
        if not isinstance(d, dict):
            raise InputFileError(f"{path}: expected a JSON object with K/width/height (or BOP fx/fy/cx/cy), "
                                 f"got {type(d).__name__}")
        try:
            return cls.from_dict(d)
        except (ValueError, TypeError) as exc:
            raise InputFileError(f"{path}: not a valid camera ({exc})") from None

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        if "K" in d:
            K = d["K"]
        elif "cam_K" in d:
            K = d["cam_K"]
        elif all(k in d for k in ("fx", "fy", "cx", "cy")):
            K = [[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1]]
        else:
            raise InvalidInputError("camera: expected 'K' (3x3), 'cam_K' (9) or fx/fy/cx/cy keys")
        if "width" not in d or "height" not in d:
            raise InvalidInputError("camera: 'width' and 'height' are required")
        return cls(np.asarray(K, dtype=np.float64).reshape(3, 3), d["width"], d["height"], d.get("dist"))

    def to_dict(self) -> dict:
        out = {"K": self.K.tolist(), "width": self.width, "height": self.height}
        if self.dist is not None:
            out["dist"] = self.dist.tolist()
        return out

    # --- geometry -----------------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) as used by OpenCV's ``dsize``."""
        return self.width, self.height

    def project(self, points_cam) -> np.ndarray:
        """Project Nx3 camera-frame points to Nx2 pixels (with distortion when set)."""
        P = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        if self.dist is None:
            uvw = P @ self.K.T
            with np.errstate(divide="ignore", invalid="ignore"):
                return uvw[:, :2] / uvw[:, 2:3]
        uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(-1, 2)

    def backproject(self, uv, depth) -> np.ndarray:
        """Nx2 pixels + N depths (z, model units) -> Nx3 camera-frame points (undistorting)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(depth, dtype=np.float64).reshape(-1, 1)
        return np.hstack([self.normalized(uv), np.ones_like(z)]) * z

    def normalized(self, uv) -> np.ndarray:
        """Nx2 pixels -> Nx2 normalised image coordinates (x/z, y/z), undistorted."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.dist is None:
            return (uv - self.K[:2, 2]) / np.diag(self.K)[:2]
        return cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)

    def scaled(self, s: float) -> "Camera":
        """The same camera for an image resized by factor ``s``."""
        K = self.K.copy()
        K[:2] *= s
        K[:2, 2] = (self.K[:2, 2] + 0.5) * s - 0.5
        return Camera(K, int(round(self.width * s)), int(round(self.height * s)), self.dist)


def as_bgr(image, name: str = "image", camera: Camera | None = None) -> np.ndarray:
    """Validate an image and return it as contiguous BGR uint8 (H, W, 3).

    Accepts uint8 BGR, grayscale (H, W) or (H, W, 1) and BGRA (converted explicitly), and
    float images in [0, 1].  When ``camera`` is given, the size must match it.
    """
    if image is None:
        raise InvalidInputError(f"{name}: got None (did cv2.imread / VideoCapture.read fail?)")
    if not isinstance(image, np.ndarray):
        raise InvalidTypeError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise InvalidInputError(f"{name}: image is empty (shape {image.shape})")
    img = image
    if img.dtype != np.uint8:
        if img.dtype in (np.float32, np.float64) and np.isfinite(img).all() and img.max() <= 1.0 + 1e-6:
            img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
        else:
            raise InvalidTypeError(f"{name}: expected dtype uint8 (or float in [0, 1]), got {image.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif not (img.ndim == 3 and img.shape[2] == 3):
        raise InvalidInputError(f"{name}: expected (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    if camera is not None and (img.shape[1], img.shape[0]) != (camera.width, camera.height):
        raise InvalidInputError(
            f"{name}: size {img.shape[1]}x{img.shape[0]} does not match the camera's "
            f"{camera.width}x{camera.height}")
    return np.ascontiguousarray(img)


def as_gray(image, name: str = "image") -> np.ndarray:
    """Grayscale uint8 (H, W) view of a validated image."""
    img = np.asarray(image)
    if img.ndim == 2 and img.dtype == np.uint8:
        return img
    return grey(as_bgr(img, name))

