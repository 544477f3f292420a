"""Virtual-camera crops (docs/METHOD.md, section Crop).

A :class:`VirtualCrop` is a pinhole camera sharing the optical centre of the real camera,
rotated so that its optical axis passes through the object's box centre, with a focal length
chosen so that the padded object fills a ``size`` x ``size`` image.  Images are warped into it
with the homography ``K_crop @ R @ K^-1`` (``cv2.warpPerspective``), or with ``cv2.remap`` when
the real camera has distortion.  Poses and pixels map back exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .errors import InvalidInputError
from .geometry import as_pose, transform_points


@dataclass
class VirtualCrop:
    """``camera``: the crop's pinhole Camera; ``R``: 3x3 rotation real-camera -> crop-camera
    coordinates; ``source``: the real Camera."""

    camera: Camera
    R: np.ndarray
    source: Camera

    @property
    def H(self) -> np.ndarray:
        """3x3 homography from (undistorted) source pixels to crop pixels."""
        return self.camera.K @ self.R @ np.linalg.inv(self.source.K)

    def warp(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR,
             border_value=(0, 0, 0)) -> np.ndarray:
        """Warp a source image (any channel count) into the crop."""
        S = self.camera.size
        if self.source.dist is None:
            return cv2.warpPerspective(image, self.H, S, flags=interpolation,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
        mx, my = self._distorted_maps()
        return cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)

    def _distorted_maps(self):
        """Source (distorted) pixel of every crop pixel: ``cv2.initUndistortRectifyMap`` with the
        crop's rotation as the rectification and its K as the new camera matrix."""
        return cv2.initUndistortRectifyMap(self.source.K, self.source.dist, self.R, self.camera.K,
                                           self.camera.size, cv2.CV_32FC1)

    def pose_to_crop(self, pose) -> np.ndarray:
        """Model->source-camera pose -> model->crop-camera pose."""
        T = np.asarray(pose, dtype=np.float64).copy()
        T[:3] = self.R @ T[:3]
        return T

    def pose_from_crop(self, pose_crop) -> np.ndarray:
        """Model->crop-camera pose -> model->source-camera pose."""
        T = np.asarray(pose_crop, dtype=np.float64).copy()
        T[:3] = self.R.T @ T[:3]
        return T

    def crop_to_image(self, uv) -> np.ndarray:
        """(N, 2) crop pixels -> (N, 2) source pixels (distortion applied when present)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        rays = np.hstack([self.camera.normalized(uv), np.ones((len(uv), 1))]) @ self.R  # R^T applied
        return self.source.project(rays)

    def image_to_crop(self, uv) -> np.ndarray:
        """(N, 2) source pixels -> (N, 2) crop pixels."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        rays = np.hstack([self.source.normalized(uv), np.ones((len(uv), 1))]) @ self.R.T
        return self.camera.project(rays)


def make_crop(model, pose, camera: Camera, size: int = 224, margin: float = 1.15) -> VirtualCrop:
    """Virtual crop camera looking at ``model`` in ``pose`` (model->camera).

    The axis passes through the centre of the 2D box of the projected model bounding box; the
    focal length makes the model's bounding sphere (radius ``model.radius``) times ``margin``
    span the ``size`` x ``size`` crop, so the crop scale does not change with rotation.
    Raises :class:`InvalidInputError` when the object centre is behind the camera.
    """
    T = as_pose(pose)
    if size < 16:
        raise InvalidInputError(f"size: crop size must be >= 16 px, got {size}")
    center = transform_points(T, model.center)[0]
    dist = float(np.linalg.norm(center))
    if center[2] <= 0 or dist <= model.radius * 1.0001:
        raise InvalidInputError(
            f"pose: the object centre is behind the camera or the camera is inside the object "
            f"(z = {center[2]:.4g}, distance {dist:.4g}, object radius {model.radius:.4g})")
    lo, hi = model.bbox
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pc = transform_points(T, corners)
    if np.all(pc[:, 2] > 1e-9 * dist):
        uv = pc[:, :2] / pc[:, 2:3]  # normalised coordinates, distortion-free
        axis = np.r_[(uv.min(0) + uv.max(0)) / 2.0, 1.0]
    else:
        axis = center.copy()
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    half_angle = np.arcsin(min(model.radius / dist, 0.999))
    f = size / (2.0 * margin * np.tan(half_angle))
    c = (size - 1) / 2.0
    K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
    return VirtualCrop(Camera(K, size, size), R, camera)
