"""What the two refiners share (:class:`gotrack_cv.pose.refine.JointRefiner`, the joint fit, and
:class:`gotrack_cv.pose.register.GoTrackRefiner`, GoTrack's PnP registrations): the result's
common fields, the input checks, the cv2-style factory, ``refine``'s frame (validation, out of
view, total time) and ``refine_hypotheses``.  Each refiner supplies its own ``_refine``.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..core.camera import Camera, as_bgr
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.model import ObjectModel


@dataclass
class Correspondences:
    """2D-3D correspondences in the *original* image: ``points3d`` (N, 3) model units,
    ``points2d`` (N, 2) image pixels, ``weights`` (N,), ``inliers`` (N,) bool."""

    points3d: np.ndarray
    points2d: np.ndarray
    weights: np.ndarray
    inliers: np.ndarray

    def __len__(self):
        return len(self.points3d)

    @staticmethod
    def empty() -> "Correspondences":
        return Correspondences(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros(0, bool))


@dataclass
class Refinement:
    """Outcome of a refinement, the fields both refiners fill.

    ``pose`` 4x4 model->camera; ``ok`` True means the refiner found a pose that beats the input
    pose by its own ``score`` and passes its own thresholds, and ``pose`` is that pose; ``ok``
    False means it cannot vouch for any pose it found, and ``pose`` is then exactly the input pose
    (do no harm).  ``score`` in [0, 1] at ``pose`` and ``score_start`` at the input pose (each
    refiner says what its score is), ``iterations`` run (each refiner says what one is),
    ``timings`` ms per stage (summed), ``reason`` why not ok, ``registration`` the best
    model-to-frame :class:`~gotrack_cv.pose.register.Registration` that ran (None when none ran),
    ``candidates`` all results of ``refine_hypotheses``.
    """

    pose: np.ndarray
    score: float = 0.0
    ok: bool = False
    score_start: float = 0.0
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    reason: str = ""
    registration: "Registration | None" = None  # noqa: F821 (pose.register imports this module)
    candidates: list = field(default_factory=list)

    @property
    def correspondences(self):
        """The 2D-3D :class:`Correspondences` of ``registration`` (image coordinates; empty when
        none ran)."""
        return self.registration.correspondences if self.registration is not None else Correspondences.empty()

    @property
    def n_matches(self) -> int:
        """Matches of ``registration`` (0 when none ran)."""
        return len(self.correspondences)

    @property
    def n_inliers(self) -> int:
        """PnP inliers among them."""
        return int(self.correspondences.inliers.sum())


class RefinerBase:
    """Input checks and the refinement frame of both refiners; subclasses set ``Params`` (their
    settings dataclass), ``Result`` (their :class:`Refinement` type) and implement
    ``_refine(image, pose, iterations, mask)``."""

    Params: type
    Result = Refinement

    def __init__(self, model: ObjectModel, camera: Camera, params=None, other: str = ""):
        """``params``: this refiner's ``Params`` (None: the defaults); another type raises
        InvalidTypeError, with ``other`` saying where such settings belong."""
        if not isinstance(model, ObjectModel):
            raise InvalidTypeError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected gotrack_cv.Camera, got {type(camera).__name__}")
        self.model, self.camera = model, camera
        self.params = params if params is not None else self.Params()
        if not isinstance(self.params, self.Params):
            raise InvalidTypeError(f"params: expected {self.Params.__qualname__}, got "
                                   f"{type(self.params).__qualname__} ({other})")

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params=None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    def _in_view(self, pose) -> bool:
        return self.model.in_view(pose, self.camera)

    def refine(self, image, pose0, iterations: int | None = None, mask=None) -> Refinement:
        """Refine ``pose0`` (4x4 model->camera) in ``image`` (BGR/gray/BGRA uint8 of the camera's size).

        ``iterations``: the refiner's own unit (see its class), default from its ``Params``.
        ``mask``: optional (H, W) object mask in the image; matches outside it are dropped.
        Never raises for a pose that cannot be refined: returns ``ok=False`` with the input pose
        (``score`` 0 when the object is out of view).  Raises :class:`InvalidInputError` /
        :class:`InvalidTypeError` naming the argument for malformed input or an object behind the camera.
        """
        img = as_bgr(image, "image", self.camera)
        T = self.model.check_pose(pose0, "pose0")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != img.shape[:2]:
                raise InvalidInputError(f"mask: expected shape {img.shape[:2]}, got {mask.shape}")
        if iterations is not None and iterations < 1:
            raise InvalidInputError(f"iterations: must be >= 1, got {iterations}")
        t_start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if not self._in_view(T):
                out = self.Result(T.copy(), reason="object out of view")
            else:
                out = self._refine(img, T, iterations, mask)
        out.timings["total"] = (time.perf_counter() - t_start) * 1e3
        return out

    def _refine(self, img: np.ndarray, T: np.ndarray, iterations: int | None, mask) -> Refinement:
        raise NotImplementedError

    def refine_hypotheses(self, image, poses, iterations: int | None = None, mask=None) -> Refinement:
        """Refine each pose hypothesis and return the best by (ok, score); all results are in
        ``result.candidates`` (same order as ``poses``)."""
        if len(poses) == 0:
            raise InvalidInputError("poses: expected at least one hypothesis")
        results = [self.refine(image, P, iterations, mask) for P in poses]
        best = max(results, key=lambda r: (r.ok, r.score))
        best.candidates = results
        return best
