"""GoTrack model-to-frame registration on the CPU (METHOD.md section 1).

Each iteration: virtual-camera crop at the current pose -> render a template in that crop ->
matcher (flow + visibility) template -> crop -> lift template pixels to 3D with the template
depth -> RANSAC PnP + LM in the crop camera -> quality q = inlier weight / total weight.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import Camera, as_bgr
from .crop import VirtualCrop, make_crop
from .errors import InvalidInputError, InvalidTypeError
from .geometry import as_pose, invert, rotation_error_deg, transform_points
from .matchers import Matches, Template, create_matcher, quality
from .model import ObjectModel
from .pnp import PnPParams, solve_pnp
from .render import Light, RaycastRenderer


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
class RefineResult:
    """Outcome of :meth:`Refiner.refine`.

    ``pose`` 4x4 model->camera (the input pose when nothing could be done), ``score`` = q in
    [0, 1], ``ok`` trustworthy (q >= ``Params.min_score`` and enough inliers), ``n_matches`` /
    ``n_inliers`` of the last iteration, ``iterations`` run, ``timings`` ms per stage (summed),
    ``correspondences`` of the last iteration (image coordinates), ``debug`` last template/crop.
    """

    pose: np.ndarray
    score: float = 0.0
    ok: bool = False
    n_matches: int = 0
    n_inliers: int = 0
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    correspondences: Correspondences = field(default_factory=Correspondences.empty)
    reason: str = ""
    debug: dict = field(default_factory=dict)
    candidates: list = field(default_factory=list)


class Refiner:
    """Refines a coarse pose of one object in one image (GoTrack's model-to-frame registration).

    >>> refiner = Refiner.create(model, camera)
    >>> res = refiner.refine(image_bgr, pose0)   # res.pose, res.score, res.ok
    """

    @dataclass
    class Params:
        """``crop_size`` px (square; the paper uses 280), ``margin`` crop padding around the
        object's bounding sphere, ``iterations`` (paper: 5), ``matcher`` name or object with its
        ``matcher_kwargs``, ``pnp`` RANSAC settings (threshold in crop px), ``min_score`` /
        ``min_inliers`` for ``ok``, early stop when an update is below ``stop_rot_deg`` and
        ``stop_trans`` (fraction of the object diameter).  ``coarse_size``: when > 0, the first
        iteration runs on a crop of this size with ``coarse_margin`` (more context, larger search
        range) to pull in large initial errors.  When the refinement is not ``ok`` and
        ``hypotheses_deg`` > 0, six hypotheses rotated by that angle about the camera axes (around
        the object centre) are tried with ``hypotheses_iterations`` each, and the best by q is
        refined further (recovers 20-40 degree errors)."""

        crop_size: int = 224
        margin: float = 1.15
        iterations: int = 5
        matcher: object = "flow"
        matcher_kwargs: dict = field(default_factory=dict)
        pnp: PnPParams = field(default_factory=PnPParams)
        min_score: float = 0.5
        min_inliers: int = 30
        stop_rot_deg: float = 0.1
        stop_trans: float = 0.001
        coarse_size: int = 0
        coarse_margin: float = 1.6
        hypotheses_deg: float = 20.0
        hypotheses_iterations: int = 2
        light: Light = field(default_factory=Light)
        seed: int = 0

    def __init__(self, model: ObjectModel, camera: Camera, params: "Refiner.Params | None" = None,
                 renderer=None):
        if not isinstance(model, ObjectModel):
            raise InvalidTypeError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected gotrack_cv.Camera, got {type(camera).__name__}")
        self.model, self.camera = model, camera
        self.params = params or Refiner.Params()
        if self.params.iterations < 1:
            raise InvalidInputError(f"iterations: must be >= 1, got {self.params.iterations}")
        self.renderer = renderer or RaycastRenderer(model, light=self.params.light)
        self.matcher = create_matcher(self.params.matcher, **self.params.matcher_kwargs)
        self.rng = np.random.default_rng(self.params.seed)

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params: "Refiner.Params | None" = None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    # -- one model-to-frame registration step ----------------------------------------------------
    def register(self, image: np.ndarray, pose: np.ndarray, size: int | None = None,
                 margin: float | None = None, mask: np.ndarray | None = None, timings: dict | None = None):
        """One iteration at ``pose``: returns (new pose or None, score, Correspondences, debug).

        ``image`` must be validated BGR uint8 of the camera's size.
        """
        p = self.params
        tm = timings if timings is not None else {}
        t0 = time.perf_counter()
        crop = make_crop(self.model, pose, self.camera, size or p.crop_size, margin or p.margin)
        T_c = crop.pose_to_crop(pose)
        crop_img = crop.warp(image)
        t1 = time.perf_counter()
        r = self.renderer.render(T_c, crop.camera)
        tmpl = Template(r.bgr, r.depth, r.mask, crop.camera, T_c)
        t2 = time.perf_counter()
        m = self.matcher.match(tmpl, crop_img)
        if mask is not None and len(m):
            cm = crop.warp(mask.astype(np.uint8), interpolation=0) > 0
            xi = np.clip(np.round(m.crop_xy).astype(int), 0, crop.camera.width - 1)
            m = m.subset(cm[xi[:, 1], xi[:, 0]])
        t3 = time.perf_counter()
        X = self.lift(m, tmpl)
        good = np.isfinite(X).all(1)
        m, X = m.subset(good), X[good]
        res = solve_pnp(X, m.crop_xy, crop.camera.K, p.pnp, self.rng)
        t4 = time.perf_counter()
        for k, dt in (("crop", t1 - t0), ("render", t2 - t1), ("match", t3 - t2), ("pnp", t4 - t3)):
            tm[k] = tm.get(k, 0.0) + dt * 1e3
        score = quality(m.weights, res.inliers, m.n_candidates) if res.ok else 0.0
        corr = Correspondences(X, crop.crop_to_image(m.crop_xy), m.weights, res.inliers)
        debug = dict(template=tmpl, crop=crop, crop_bgr=crop_img, matches=m)
        new_pose = crop.pose_from_crop(res.pose) if res.ok else None
        return new_pose, score, corr, debug

    @staticmethod
    def lift(m: Matches, tmpl: Template) -> np.ndarray:
        """Back-project template pixels with the template depth into model coordinates, (N, 3);
        NaN where the pixel is off the object."""
        if not len(m):
            return np.zeros((0, 3))
        H, W = tmpl.depth.shape
        xi = np.clip(np.round(m.template_xy[:, 0]).astype(int), 0, W - 1)
        yi = np.clip(np.round(m.template_xy[:, 1]).astype(int), 0, H - 1)
        z = tmpl.depth[yi, xi].astype(np.float64)
        z[~tmpl.mask[yi, xi]] = np.nan
        P = tmpl.camera.backproject(m.template_xy, z)
        return transform_points(invert(tmpl.pose), P)

    # -- public API --------------------------------------------------------------------------------
    def validate(self, image, pose, name: str = "pose"):
        img = as_bgr(image, "image", self.camera)
        T = as_pose(pose, name)
        c = transform_points(T, self.model.center)[0]
        if c[2] <= 0:
            raise InvalidInputError(f"{name}: the object is behind the camera (z = {c[2]:.4g})")
        return img, T

    def in_view(self, pose) -> bool:
        """True when the object's bounding sphere at ``pose`` overlaps the image."""
        c = transform_points(pose, self.model.center)[0]
        if c[2] <= self.model.radius:
            return c[2] > 0
        uv = self.camera.project(c[None])[0]
        r = self.model.radius * self.camera.K[0, 0] / c[2]
        return bool(-r < uv[0] < self.camera.width + r and -r < uv[1] < self.camera.height + r)

    def refine(self, image, pose0, iterations: int | None = None, mask=None) -> RefineResult:
        """Refine ``pose0`` (4x4 model->camera) in ``image`` (BGR/gray/BGRA uint8 of the camera's size).

        ``mask``: optional (H, W) object mask in the image; matches outside it are dropped.
        Never raises for a pose that cannot be refined: returns ``ok=False`` (``score`` 0 when the
        object is out of view).
        """
        img, T = self.validate(image, pose0, "pose0")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != img.shape[:2]:
                raise InvalidInputError(f"mask: expected shape {img.shape[:2]}, got {mask.shape}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return self._refine(img, T, iterations or self.params.iterations, mask)

    def _refine(self, img, T, iterations, mask) -> RefineResult:
        p = self.params
        t_start = time.perf_counter()
        out = self._iterate(img, T, iterations, mask)
        if not out.ok and p.hypotheses_deg > 0 and out.reason != "object out of view":
            tries = [self._iterate(img, H, p.hypotheses_iterations, mask, out.timings)
                     for H in self._rotated_hypotheses(T, p.hypotheses_deg)]
            best = max(tries, key=lambda r: r.score)
            if best.score > out.score:
                more = self._iterate(img, best.pose, iterations, mask, out.timings)
                out = more if more.score >= best.score else best
                out.iterations += p.hypotheses_iterations * len(tries)
        out.ok = bool(out.score >= p.min_score and out.n_inliers >= p.min_inliers and self.in_view(out.pose))
        out.timings["total"] = (time.perf_counter() - t_start) * 1e3
        return out

    def _rotated_hypotheses(self, T, deg):
        """``T`` rotated by +-``deg`` about the camera x, y, z axes through the object centre."""
        c = transform_points(T, self.model.center)[0]
        hyps = []
        for axis in np.eye(3):
            for sign in (1.0, -1.0):
                dR = cv2.Rodrigues(axis * sign * np.radians(deg))[0]
                H = T.copy()
                H[:3, :3] = dR @ T[:3, :3]
                H[:3, 3] = dR @ (T[:3, 3] - c) + c
                hyps.append(H)
        return hyps

    def _iterate(self, img, T, iterations, mask, timings=None) -> RefineResult:
        """Up to ``iterations`` registrations from ``T``; keeps the best-scoring estimate."""
        p = self.params
        out = RefineResult(T.copy())
        out.timings = timings if timings is not None else {}
        if not self.in_view(T):
            out.reason = "object out of view"
            return out
        cur = T
        for it in range(iterations):
            coarse = it == 0 and p.coarse_size > 0 and iterations > 1
            try:
                new, score, corr, dbg = self.register(
                    img, cur, p.coarse_size if coarse else None, p.coarse_margin if coarse else None, mask,
                    out.timings)
            except InvalidInputError as exc:  # the estimate went behind the camera
                out.reason = str(exc)
                break
            out.iterations = it + 1
            if new is None:
                out.reason = "PnP failed (too few or degenerate correspondences)"
                break
            step_r = rotation_error_deg(new, cur)
            step_t = np.linalg.norm(new[:3, 3] - cur[:3, 3])
            cur = new
            if score >= out.score:
                out.pose, out.score, out.correspondences, out.debug = cur, score, corr, dbg
                out.n_matches, out.n_inliers = len(corr), int(corr.inliers.sum())
            if not self.in_view(cur):
                out.reason = "estimate left the image"
                break
            if not coarse and step_r < p.stop_rot_deg and step_t < p.stop_trans * self.model.diameter:
                break
        out.ok = bool(out.score >= p.min_score and out.n_inliers >= p.min_inliers)
        return out

    def refine_hypotheses(self, image, poses, iterations: int | None = None, mask=None) -> RefineResult:
        """Refine each pose hypothesis and return the best by quality q; all results are in
        ``result.candidates`` (same order as ``poses``)."""
        if len(poses) == 0:
            raise InvalidInputError("poses: expected at least one hypothesis")
        results = [self.refine(image, P, iterations, mask) for P in poses]
        best = max(results, key=lambda r: (r.ok, r.score))
        best.candidates = results
        return best
