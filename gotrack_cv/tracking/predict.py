"""The tracker's motion predictor: where the object is expected in the next frame (constant
velocity: the last frame's motion repeated, ``PredictParams.predict`` of it)."""
from __future__ import annotations

import cv2
import numpy as np

from ..core.geometry import invert
from ..fit.optimize import apply_update
from .params import PredictParams


class MotionPredictor:
    """Constant-velocity motion model of one tracked object (poses 4x4 model->camera)."""

    Params = PredictParams

    def __init__(self, params: PredictParams | None = None):
        self.params = params or PredictParams()
        self.velocity: np.ndarray | None = None  # last frame's motion (4x4, camera frame)

    def reset(self) -> None:
        """Forget the motion (a restart: the next prediction is the pose itself)."""
        self.velocity = None

    def observe(self, old: np.ndarray, new: np.ndarray) -> None:
        """The object moved from ``old`` to ``new`` in one frame."""
        self.velocity = new @ invert(old)

    def predict(self, pose: np.ndarray, center: np.ndarray) -> np.ndarray:
        """The pose expected one frame after ``pose`` (``pose`` itself without a motion or with
        ``predict`` 0); ``center``: the model's centre, about which a partial motion turns."""
        v, k = self.velocity, self.params.predict
        if v is None or k <= 0:
            return pose
        out = v @ pose
        if k != 1.0:
            c = pose[:3, :3] @ center + pose[:3, 3]
            theta = np.r_[cv2.Rodrigues(v[:3, :3])[0].ravel(), (out[:3, :3] @ center + out[:3, 3]) - c]
            out = apply_update(pose, k * theta, center)
        u, _, vt = np.linalg.svd(out[:3, :3])  # rounding in the chain of fits must not build up
        out[:3, :3] = u @ vt
        return out

    def turn(self, frames: int) -> np.ndarray | None:
        """(3, 3) rotation the object had per frame, kept up over ``frames`` frames (None without a motion)."""
        if self.velocity is None:
            return None
        return cv2.Rodrigues(cv2.Rodrigues(self.velocity[:3, :3])[0] * frames)[0]
