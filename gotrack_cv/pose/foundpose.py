"""Pose from a box with DINOv2 patch features, FoundPose-style (docs/METHOD.md, section "The DINOv2
stage"): the learned coarse stage of :class:`~gotrack_cv.pose.estimate.PoseEstimator`
(``Params.method = "dinov2"``).

1. Onboarding (:func:`onboard_features`, once per mesh, cached on disk): ``n_views`` viewpoints x
   ``n_inplane`` in-plane rotations, each rendered into a box crop (as a query is cropped from its
   box) and encoded; the block-``block`` patch tokens whose patch lies on the object are kept with
   the mean model coordinates of their pixels.  FoundPose's normalisation: PCA fitted on the
   object's template tokens, then L2 (:class:`~gotrack_cv.learned.dinov2.FeaturePCA`).
2. Retrieval: the query crop's patch tokens inside the box against every template: the mean over
   query patches of the best cosine similarity to the template's patches.  (FoundPose's
   bag-of-words with tf-idf over k-means words was measured and lost: docs/METHOD.md.)
3. For the best ``n_templates``: nearest-neighbour patch matches query -> template give 2D-3D
   correspondences; PnP-RANSAC (OpenCV USAC) per template; hypotheses ranked by inliers x mean
   inlier similarity, then handed to the estimator's refinement.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..core import cache
from ..core.camera import Camera
from ..core.crop import VirtualCrop
from ..core.errors import InvalidInputError
from ..core.geometry import fibonacci_sphere, rotation_error_deg
from ..core.model import ObjectModel
from ..core.pnp import PnPParams, solve_pnp
from ..core.render import Light, RaycastRenderer
from ..learned.dinov2 import PATCH, Encoder, FeaturePCA
from .onboarding import view_pose

FORMAT_VERSION = 1


@dataclass
class FeatureParams:
    """Learned templates and their use (the first seven are part of the cache key)."""

    n_views: int = 24             # viewpoints on the sphere (Fibonacci lattice; ~42 deg apart)
    n_inplane: int = 6            # in-plane rotations per viewpoint (60 deg apart; PnP absorbs the rest)
    crop_px: int = 224            # template and query crop side, px (multiple of 14: 16 x 16 patches)
    crop_scale: float = 1.2       # crop side = the box's larger side x this
    block: int | str = 8          # DINOv2 block whose tokens are used (FIELD_NOTES: 8 beats the last)
    pca_dims: int = 256           # PCA components of the normalised features (FoundPose: 256)
    min_coverage: float = 0.5     # a template patch counts when this share of its pixels is on the object
    n_templates: int = 10         # templates matched and solved by PnP
    pnp_threshold: float = 14.0   # PnP-RANSAC inlier threshold, crop px (one patch at 224 px)
    pnp_iterations: int = 1000    # PnP-RANSAC iterations (OpenCV USAC MAGSAC)
    model: str | None = None      # DINOv2 ONNX file (None: the fetched one, gotrack_cv.learned.dinov2.model_path())
    threads: int | None = None    # onnxruntime threads (None: its default)


@dataclass
class FeatureTemplates:
    """Onboarded patch features of one model: per template t (``T`` = views x in-plane):
    ``poses`` (T, 4, 4) model -> template-crop camera, ``Ks`` (T, 3, 3) the crop cameras; per kept
    patch m: ``feats`` (M, D) PCA-normalised tokens, ``xyz`` (M, 3) model coordinates, ``tid`` (M,)
    its template (sorted); ``pca_mean`` / ``pca_basis``; ``build_s`` seconds to build;
    ``from_cache`` loaded from disk."""

    poses: np.ndarray
    Ks: np.ndarray
    feats: np.ndarray
    xyz: np.ndarray
    tid: np.ndarray
    pca_mean: np.ndarray
    pca_basis: np.ndarray
    build_s: float = 0.0
    from_cache: bool = False

    @property
    def pca(self) -> FeaturePCA:
        return FeaturePCA(self.pca_mean, self.pca_basis)


def box_crop(camera: Camera, box, size: int, scale: float) -> VirtualCrop:
    """Virtual ``size`` x ``size`` crop camera through the centre of ``box`` (x, y, w, h) of
    ``camera`` whose side is the box's larger side x ``scale``."""
    x, y, w, h = box
    ray = np.r_[camera.normalized([[x + (w - 1) / 2.0, y + (h - 1) / 2.0]])[0], 1.0]
    z = ray / np.linalg.norm(ray)
    xa = np.cross([0.0, 1.0, 0.0], z)
    xa /= np.linalg.norm(xa)
    R = np.stack([xa, np.cross(z, xa), z])
    f = size / (scale * max(w / camera.K[0, 0], h / camera.K[1, 1]))
    c = (size - 1) / 2.0
    return VirtualCrop(Camera(np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]]), size, size), R, camera)


def patch_centres(rows: int, cols: int) -> np.ndarray:
    """(rows x cols, 2) pixel centres of the patches, row-major."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    return np.stack([c * PATCH + (PATCH - 1) / 2.0, r * PATCH + (PATCH - 1) / 2.0], 1)



def template_poses(model: ObjectModel, n_views: int, n_inplane: int, distance: float = 10.0) -> np.ndarray:
    """(n_views x n_inplane, 4, 4) model->camera poses: Fibonacci viewpoints at ``distance``
    object radii, each turned about the optical axis by ``n_inplane`` equal steps."""
    out = []
    for d in fibonacci_sphere(n_views):
        T0 = view_pose(model, d, distance * model.radius)
        for a in np.arange(n_inplane) * (2 * np.pi / n_inplane):
            T = T0.copy()
            Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
            T[:3] = Rz @ T[:3]
            out.append(T)
    return np.stack(out)


def projected_box(model: ObjectModel, pose, camera: Camera):
    """(x, y, w, h) box of the model's vertices projected at ``pose`` (the silhouette's box)."""
    P = model.vertices @ pose[:3, :3].T + pose[:3, 3]
    uv = camera.project(P)
    lo, hi = uv.min(0), uv.max(0)
    return (lo[0], lo[1], hi[0] - lo[0] + 1, hi[1] - lo[1] + 1)


def _patch_points(r, crop: VirtualCrop, T_crop, rows, cols, min_cov):
    """Per patch of a template rendering: on-object flag and mean model coordinates of its pixels."""
    H, W = r.depth.shape
    v, u = np.mgrid[0:H, 0:W]
    K = crop.camera.K
    X = np.stack([(u - K[0, 2]) / K[0, 0] * r.depth, (v - K[1, 2]) / K[1, 1] * r.depth, r.depth], -1)
    Xm = (X.reshape(-1, 3) - T_crop[:3, 3]) @ T_crop[:3, :3]  # camera -> model
    m = r.mask.reshape(rows, PATCH, cols, PATCH).astype(np.float64)
    cov = m.mean((1, 3)).ravel()
    s = (Xm.reshape(rows, PATCH, cols, PATCH, 3) * m[..., None]).sum((1, 3)).reshape(-1, 3)
    return cov >= min_cov, s / np.maximum(m.sum((1, 3)).ravel(), 1)[:, None]


def build_features(model: ObjectModel, encoder: Encoder, p: FeatureParams, light: Light | None = None,
                   progress: bool = False) -> FeatureTemplates:
    """Render, encode and describe every template (no cache)."""
    if p.crop_px % PATCH or p.crop_px < PATCH or p.n_views < 1 or p.n_inplane < 1:
        raise InvalidInputError(f"params: crop_px a multiple of {PATCH}, n_views, n_inplane >= 1 required, got {p}")
    t0 = time.perf_counter()
    renderer = RaycastRenderer(model, light=light or Light(), background=(0, 0, 0))
    poses = template_poses(model, p.n_views, p.n_inplane)
    f = 4.0 * p.crop_px
    cam = Camera(np.array([[f, 0, 2 * p.crop_px], [0, f, 2 * p.crop_px], [0, 0, 1.0]]), 4 * p.crop_px, 4 * p.crop_px)
    rows = cols = p.crop_px // PATCH
    it = range(0, len(poses), 8)
    if progress:
        from tqdm import tqdm
        # disable=None: a bar only when stderr is a terminal (none in a log)
        it = tqdm(it, desc=f"onboarding {model.name} (DINOv2)", unit="batch", leave=False, disable=None)
    Tc, Ks, feats, xyz, tid = [], [], [], [], []
    for i0 in it:
        imgs = []
        for t in range(i0, min(i0 + 8, len(poses))):
            crop = box_crop(cam, projected_box(model, poses[t], cam), p.crop_px, p.crop_scale)
            T = crop.pose_to_crop(poses[t])
            r = renderer.render(T, crop.camera)
            ok, pts = _patch_points(r, crop, T, rows, cols, p.min_coverage)
            imgs.append(r.bgr)
            Tc.append(T), Ks.append(crop.camera.K), xyz.append(pts[ok]), tid.append(np.full(ok.sum(), t, np.int32))
            feats.append(ok)
        tok = encoder.encode(np.stack(imgs)).tokens
        for j, t in enumerate(range(i0, i0 + len(imgs))):
            feats[t] = tok[j][feats[t]]
    raw = np.concatenate(feats)
    pca = FeaturePCA.fit(raw, p.pca_dims)
    return FeatureTemplates(np.stack(Tc), np.stack(Ks), pca(raw).astype(np.float16),
                            np.concatenate(xyz).astype(np.float32), np.concatenate(tid), pca.mean, pca.basis,
                            time.perf_counter() - t0)


def cache_path(model: ObjectModel, p: FeatureParams, light: Light, encoder: Encoder, cache_dir=None) -> Path:
    """The feature-template cache file of ``model`` (gotrack_cv.core.cache, kind "dinov2_templates");
    the key holds the template parameters, the light and the encoder file's name and size."""
    keep = {k: v for k, v in asdict(p).items() if k in ("n_views", "n_inplane", "crop_px", "crop_scale", "block",
                                                        "pca_dims", "min_coverage")}
    enc = dict(file=encoder.path.name, bytes=encoder.path.stat().st_size)
    return cache.cache_path("dinov2_templates", model, dict(keep, light=asdict(light), encoder=enc,
                                                            version=FORMAT_VERSION), cache_dir)


def onboard_features(model: ObjectModel, encoder: Encoder, p: FeatureParams, light: Light | None = None,
                     cache_dir=None, use_cache: bool = True, progress: bool = False) -> FeatureTemplates:
    """Feature templates of ``model``: from the cache when present and valid, else built and saved."""
    light = light or Light()
    path = cache_path(model, p, light, encoder, cache_dir)
    z = cache.load_arrays(path) if use_cache else None
    if z is not None:
        try:
            if int(z.pop("version")) != FORMAT_VERSION:
                raise ValueError("format version")
            names = ("poses", "Ks", "feats", "xyz", "tid", "pca_mean", "pca_basis")
            t = FeatureTemplates(*(z[k] for k in names), build_s=float(z["build_s"]), from_cache=True)
            if len(t.feats) != len(t.xyz) or len(t.Ks) != len(t.poses):
                raise ValueError("inconsistent arrays")
            return t
        except (ValueError, KeyError, TypeError) as exc:
            warnings.warn(f"feature-template cache {path} is stale ({exc}); rebuilding it", stacklevel=2)
    t = build_features(model, encoder, p, light, progress)
    if use_cache:
        cache.save_arrays(path, version=FORMAT_VERSION, **{k: v for k, v in asdict(t).items() if k != "from_cache"})
    return t


@dataclass
class Hypothesis:
    """One PnP hypothesis: ``template`` index, ``pose`` (4x4 model->camera), ``inliers`` count,
    ``quality`` inliers x mean inlier similarity (the ranking), ``retrieval`` the template's
    retrieval score, ``matches`` (K, 4) query uv and template uv of the inliers (crop px)."""

    template: int
    pose: np.ndarray | None
    inliers: int
    quality: float
    retrieval: float
    matches: np.ndarray


@dataclass
class FeatureStage:
    """What the learned coarse stage found for one query: ``hypotheses`` best quality first,
    ``scores`` (T,) every template's retrieval score, ``crop`` the query's virtual crop and
    ``crop_img`` its image."""

    hypotheses: list
    scores: np.ndarray
    crop: VirtualCrop
    crop_img: np.ndarray


class FeatureEstimator:
    """Retrieval and PnP over :class:`FeatureTemplates` (module docstring, steps 2 and 3)."""

    def __init__(self, model: ObjectModel, camera: Camera, p: FeatureParams, light: Light | None = None,
                 cache_dir=None, use_cache: bool = True, progress: bool = False, encoder: Encoder | None = None):
        self.model, self.camera, self.params = model, camera, p
        self.encoder = encoder or Encoder(p.model, block=p.block, threads=p.threads)
        self.templates = onboard_features(model, self.encoder, p, light, cache_dir, use_cache, progress)
        self.pca = self.templates.pca
        t = self.templates
        self._starts = np.searchsorted(t.tid, np.arange(len(t.poses) + 1))  # tid is sorted

    def query(self, img, box, tm: dict):
        """(crop, crop image, (N, D) normalised query tokens inside the box, (N, 2) their crop px)."""
        p = self.params
        if min(box[2], box[3]) < PATCH:
            raise InvalidInputError(f"box: {box[2]:g} x {box[3]:g} px is smaller than one {PATCH} px DINOv2 patch "
                                    "on a side: too small for the patch grid")
        crop = box_crop(self.camera, box, p.crop_px, p.crop_scale)
        crop_img = crop.warp(img)
        out = self.encoder.encode(crop_img)
        tm["encoder_ms"] = out.ms
        rows, cols = out.grid
        uv = patch_centres(rows, cols)
        f = crop.camera.K[0, 0]
        half = np.array([box[2] * f / self.camera.K[0, 0], box[3] * f / self.camera.K[1, 1]]) / 2.0
        inside = np.all(np.abs(uv - (p.crop_px - 1) / 2.0) <= half, 1)  # patch centres inside the box
        if inside.sum() < 6:
            raise InvalidInputError(f"box: {box[2]:g} x {box[3]:g} px holds {inside.sum()} DINOv2 patch centres "
                                    "in the query crop; PnP needs at least 6 (a box that thin has no usable pose)")
        return crop, crop_img, self.pca(out.tokens[0][inside]), uv[inside]

    def retrieve(self, q: np.ndarray) -> np.ndarray:
        """(T,) retrieval score of every template for query features ``q`` (higher is better)."""
        t, st = self.templates, self._starts
        sim = q @ t.feats.T.astype(np.float32)  # (N, M)
        best = np.maximum.reduceat(sim, np.minimum(st[:-1], len(t.feats) - 1), axis=1).mean(0)
        return np.where(st[1:] > st[:-1], best, -1.0)

    def solve(self, crop: VirtualCrop, q: np.ndarray, uv: np.ndarray, template: int, score: float) -> Hypothesis:
        """PnP-RANSAC on the nearest-neighbour matches query patch -> template patch."""
        t, p = self.templates, self.params
        a, b = self._starts[template], self._starts[template + 1]
        if b - a < 6:
            return Hypothesis(template, None, 0, 0.0, score, np.zeros((0, 4)))
        sim = q @ t.feats[a:b].T.astype(np.float32)
        nn = sim.argmax(1)
        s = sim[np.arange(len(q)), nn]
        X = t.xyz[a:b][nn]
        pp = PnPParams(method="usac_magsac", threshold=p.pnp_threshold, iterations=p.pnp_iterations)
        r = solve_pnp(X, uv, crop.camera.K, pp)
        if not r.ok:
            return Hypothesis(template, None, 0, 0.0, score, np.zeros((0, 4)))
        k = int(r.inliers.sum())
        Kt, Tt = t.Ks[template], t.poses[template]
        Pt = X[r.inliers] @ Tt[:3, :3].T + Tt[:3, 3]
        uv_t = (Pt @ Kt.T)[:, :2] / Pt[:, 2:3]
        return Hypothesis(template, crop.pose_from_crop(r.pose), k, float(k * s[r.inliers].mean()), score,
                          np.hstack([uv[r.inliers], uv_t]))

    def hypotheses(self, img, box, tm: dict) -> FeatureStage:
        """PnP hypotheses of the best ``n_templates`` templates, best quality first; also every
        template's retrieval score, the query crop and its image."""
        crop, crop_img, q, uv = self.query(img, box, tm)
        t0 = time.perf_counter()
        scores = self.retrieve(q)
        t1 = time.perf_counter()
        top = np.argsort(-scores)[:self.params.n_templates]
        hyps = [self.solve(crop, q, uv, int(k), float(scores[k])) for k in top]
        tm["retrieval_ms"] = (t1 - t0) * 1e3
        tm["pnp_ms"] = (time.perf_counter() - t1) * 1e3
        hyps.sort(key=lambda h: -h.quality)
        return FeatureStage(hyps, scores, crop, crop_img)

    def template_pose(self, crop: VirtualCrop, template: int) -> np.ndarray:
        """Model->camera pose of a template placed in the query crop (its crop is the query's up to
        the focal length, so the distance scales with the focal ratio)."""
        T = self.templates.poses[template].copy()
        T[:3, 3] *= crop.camera.K[0, 0] / self.templates.Ks[template][0, 0]
        return crop.pose_from_crop(T)

    def poses(self, stage: FeatureStage, n: int, min_gap_deg: float) -> list[tuple[int, float, np.ndarray]]:
        """Up to ``n`` (template, quality, pose) at least ``min_gap_deg`` apart in rotation: the PnP
        hypotheses of ``stage`` best first, then (where PnP failed) retrieved templates placed in the box."""
        out: list[tuple[int, float, np.ndarray]] = []
        order = [(h.template, h.quality, h.pose) for h in stage.hypotheses if h.pose is not None]
        order += [(int(k), 0.0, self.template_pose(stage.crop, int(k))) for k in np.argsort(-stage.scores)[:4 * n]]
        for k, qual, T in order:
            if all(rotation_error_deg(T, o[2]) >= min_gap_deg for o in out):
                out.append((k, qual, T))
            if len(out) == n:
                break
        return out
