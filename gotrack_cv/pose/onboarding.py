"""Onboarding: templates of one object over SO(3), with their retrieval features, cached on disk.

Viewpoints are spread uniformly on the sphere (Fibonacci lattice); each is rendered once with
:class:`~gotrack_cv.core.render.RaycastRenderer` at a canonical distance with the object centre on the
optical axis.  In-plane rotations about that axis are exact 2D rotations of such a view, so they
are not rendered: the features of each view are rotated analytically.  ``n_views`` x
``n_inplane`` templates (default 162 x 24 = 3888, about 15 degrees apart; the paper's ~800 are
about 25 degrees apart).

Features (docs/METHOD.md, section "Pose from a box"): gradient-orientation points as in LINE-2D —
points on the silhouette contour (orientation = contour normal) and strong interior gradients of
the rendering (shading and texture edges), orientation modulo 180 degrees so that the polarity of
the object against an unknown background does not matter.  Also per view: the mask's contour (for
the 2D box of every in-plane rotation) and a mean colour.

The cache file is ``<cache_dir>/<mesh hash>-<params hash>.npz``; ``cache_dir`` defaults to
``$GOTRACK_CV_CACHE/templates`` or ``~/.cache/gotrack_cv/templates``.  A corrupt or stale file is
rebuilt with a warning.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core import cache
from ..core.camera import Camera
from ..core.errors import InvalidInputError
from ..core.geometry import fibonacci_sphere
from ..core.model import ObjectModel
from ..core.render import Light, RaycastRenderer

FORMAT_VERSION = 2
N_BINS = 8  # orientation bins over 180 degrees, as LINE-2D


@dataclass
class OnboardingParams:
    """How templates are rendered and described (all are part of the cache key)."""

    n_views: int = 162            # viewpoints on the sphere (Fibonacci lattice); 162 ~ 16 deg apart
    n_inplane: int = 24           # in-plane rotations per viewpoint (360 / 24 = 15 deg)
    size: int = 128               # template image side, px
    margin: float = 1.15          # the bounding sphere times this spans the template side
    distance: float = 10.0        # canonical camera distance, in object radii
    n_contour: int = 64           # silhouette-contour feature points per view
    n_interior: int = 48          # interior gradient feature points per view (fewer if flat)
    min_gradient: float = 40.0    # Sobel magnitude (3x3, on 0..255 grey) of an interior feature
    image_size: int = 64          # side of the stored colour image and mask of each view, px


@dataclass
class Templates:
    """Onboarded templates of one model.

    Per view v (``n_views``): ``poses`` (V, 4, 4) model->template-camera (object centre on the axis at
    ``distance``), ``points`` (V, N, 2) feature offsets from the object-centre pixel (px, template
    scale), ``angles`` (V, N) gradient orientation (rad, modulo pi), ``kinds`` (V, N) 0 contour /
    1 interior / -1 unused slot, ``contours`` (V, C, 2) mask contour offsets, ``colors`` (V, 3) mean
    BGR, ``images`` (V, s, s, 3) uint8 and ``masks`` (V, s, s) uint8 the view downsampled to
    ``image_size``.  ``camera``: the template camera; ``inplane`` (P,) in-plane angles (rad).
    ``build_s``: seconds it took to render and describe them; ``from_cache``: loaded from disk.
    """

    poses: np.ndarray
    points: np.ndarray
    angles: np.ndarray
    kinds: np.ndarray
    contours: np.ndarray
    colors: np.ndarray
    images: np.ndarray
    masks: np.ndarray
    camera: Camera
    inplane: np.ndarray
    distance: float
    build_s: float = 0.0
    from_cache: bool = False

    def __len__(self) -> int:
        return len(self.poses) * len(self.inplane)

    def rotated(self):
        """Features of every (view, in-plane) template: points (V, P, N, 2), bins (V, P, N) int,
        kinds (V, N), box centre offsets (V, P, 2) and box sizes (V, P, 2) in template px."""
        c, s = np.cos(self.inplane), np.sin(self.inplane)
        Rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (P, 2, 2)
        pts = np.einsum("pij,vnj->vpni", Rot, self.points).astype(np.float32)
        ang = (self.angles[:, None, :] + self.inplane[None, :, None]) % np.pi
        bins = np.floor(ang / np.pi * N_BINS + 0.5).astype(np.int64) % N_BINS
        cont = np.einsum("pij,vnj->vpni", Rot, self.contours)
        lo, hi = cont.min(2), cont.max(2)
        return pts, bins, self.kinds, (lo + hi) / 2.0, hi - lo

    def box_images(self, grid: int, fill: float):
        """Every (view, in-plane) template's colour image and mask warped so that its 2D box is
        centred in a ``grid`` x ``grid`` image with its larger side spanning ``fill`` x ``grid``:
        (V, P, grid, grid, 3) float32 and (V, P, grid, grid) float32 in [0, 1]."""
        _, _, _, box_c, box_wh = self.rotated()
        V, P, s = len(self.poses), len(self.inplane), self.images.shape[1]
        ratio = self.camera.width / s  # template px per stored-image px
        c_img, g_c = (s - 1) / 2.0, (grid - 1) / 2.0
        imgs = np.zeros((V, P, grid, grid, 3), np.float32)
        masks = np.zeros((V, P, grid, grid), np.float32)
        for v in range(V):
            for p in range(P):
                a, k = self.inplane[p], grid * fill / max(box_wh[v, p].max(), 1e-6)
                Rk = k * ratio * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
                A = np.hstack([Rk, (g_c - k * box_c[v, p] - Rk @ [c_img, c_img])[:, None]])
                imgs[v, p] = cv2.warpAffine(self.images[v], A, (grid, grid), flags=cv2.INTER_LINEAR)
                masks[v, p] = cv2.warpAffine(self.masks[v], A, (grid, grid), flags=cv2.INTER_LINEAR) / 255.0
        return imgs, masks

    def pose(self, view: int, inplane: int) -> np.ndarray:
        """Model->template-camera pose of template (view, in-plane index)."""
        a = self.inplane[inplane]
        Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        T = self.poses[view].copy()
        T[:3] = Rz @ T[:3]
        return T


def view_pose(model: ObjectModel, direction, distance: float) -> np.ndarray:
    """Model->camera pose of a camera at ``model.center + distance * direction`` looking at the centre."""
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    z = -d
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ (model.center + distance * d)
    return T


def template_camera(p: OnboardingParams) -> Camera:
    """The square ``p.size`` px pinhole camera of the templates: the object's bounding sphere, seen
    from ``p.distance`` radii, spans the image side divided by ``p.margin``."""
    half = np.arcsin(1.0 / p.distance)
    f = p.size / (2.0 * p.margin * np.tan(half))
    c = (p.size - 1) / 2.0
    return Camera(np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]]), p.size, p.size)


def gradients(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(magnitude, orientation in [0, pi)) of the colour channel with the strongest 3x3 Sobel
    gradient at each pixel (LINE-2D's colour gradient)."""
    img = cv2.GaussianBlur(bgr, (3, 3), 0).astype(np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    if gx.ndim == 2:
        gx, gy = gx[..., None], gy[..., None]
    m2 = gx * gx + gy * gy
    k = m2.argmax(2)[..., None]
    gx, gy = np.take_along_axis(gx, k, 2)[..., 0], np.take_along_axis(gy, k, 2)[..., 0]
    return np.sqrt(np.take_along_axis(m2, k, 2)[..., 0]) / 4.0, np.arctan2(gy, gx) % np.pi


def _spread_pick(xy: np.ndarray, strength: np.ndarray, n: int, min_dist: float) -> np.ndarray:
    """Indices of up to ``n`` points, strongest first, at least ``min_dist`` apart (greedy)."""
    order = np.argsort(-strength)
    chosen: list[int] = []
    for i in order:
        if chosen and np.min(np.sum((xy[chosen] - xy[i]) ** 2, 1)) < min_dist ** 2:
            continue
        chosen.append(int(i))
        if len(chosen) == n:
            break
    return np.asarray(chosen, np.int64)


def describe_view(bgr: np.ndarray, mask: np.ndarray, p: OnboardingParams, n_contour_pts: int = 128):
    """Feature points of one rendered view: (points (N, 2) px, angles (N,), kinds (N,), contour (C, 2))."""
    N = p.n_contour + p.n_interior
    pts, ang, kind = np.zeros((N, 2)), np.zeros(N), np.full(N, -1, np.int8)
    m8 = mask.astype(np.uint8)
    cs, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return pts, ang, kind, np.zeros((n_contour_pts, 2))
    cont = np.concatenate([c[:, 0] for c in cs]).astype(np.float64)
    sel = np.linspace(0, len(cont), n_contour_pts, endpoint=False).astype(int)
    contour = cont[sel]
    # contour features: mask-gradient orientation at evenly spaced contour pixels
    _, ma = gradients(cv2.GaussianBlur(m8 * 255, (5, 5), 0))
    k = np.linspace(0, len(cont), p.n_contour, endpoint=False).astype(int)
    c_xy = cont[k]
    xi, yi = c_xy[:, 0].astype(int), c_xy[:, 1].astype(int)
    nc = len(k)
    pts[:nc], ang[:nc], kind[:nc] = c_xy, ma[yi, xi], 0
    # interior features: strongest image gradients away from the silhouette
    g, a = gradients(bgr)
    inner = cv2.erode(m8, np.ones((7, 7), np.uint8)) > 0
    ys, xs = np.nonzero(inner & (g >= p.min_gradient))
    if len(xs):
        idx = _spread_pick(np.stack([xs, ys], 1).astype(np.float64), g[ys, xs], p.n_interior,
                           max(3.0, np.sqrt(inner.sum() / max(p.n_interior, 1)) * 0.7))
        ni = len(idx)
        pts[nc:nc + ni], ang[nc:nc + ni], kind[nc:nc + ni] = np.stack([xs[idx], ys[idx]], 1), a[ys[idx], xs[idx]], 1
    return pts, ang, kind, contour


def cache_path(model: ObjectModel, p: OnboardingParams, light: Light, cache_dir=None) -> Path:
    """The template cache file of ``model`` under these parameters (gotrack_cv.core.cache, kind "templates")."""
    return cache.cache_path("templates", model, dict(asdict(p), light=asdict(light), version=FORMAT_VERSION),
                            cache_dir)


def build_templates(model: ObjectModel, p: OnboardingParams, light: Light | None = None,
                    progress: bool = False) -> Templates:
    """Render and describe ``p.n_views`` views (no cache); ``progress``: a bar on stderr when it is a terminal."""
    if p.n_views < 1 or p.n_inplane < 1 or p.size < 32:
        raise InvalidInputError(f"params: n_views, n_inplane >= 1 and size >= 32 required, got {p}")
    t0 = time.perf_counter()
    renderer = RaycastRenderer(model, light=light or Light(), background=(0, 0, 0))
    cam = template_camera(p)
    dist = p.distance * model.radius
    c0 = np.array([cam.K[0, 2], cam.K[1, 2]])
    dirs = fibonacci_sphere(p.n_views)
    N = p.n_contour + p.n_interior
    out = dict(poses=np.zeros((p.n_views, 4, 4)), points=np.zeros((p.n_views, N, 2)),
               angles=np.zeros((p.n_views, N)), kinds=np.zeros((p.n_views, N), np.int8),
               contours=np.zeros((p.n_views, 128, 2)), colors=np.zeros((p.n_views, 3)),
               images=np.zeros((p.n_views, p.image_size, p.image_size, 3), np.uint8),
               masks=np.zeros((p.n_views, p.image_size, p.image_size), np.uint8))
    it = range(p.n_views)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"onboarding {model.name}", unit="view", leave=False, disable=None)  # None: no bar in a log
    for v in it:
        T = view_pose(model, dirs[v], dist)
        r = renderer.render(T, cam)
        pts, ang, kind, cont = describe_view(r.bgr, r.mask, p)
        out["poses"][v] = T
        out["points"][v], out["angles"][v], out["kinds"][v] = pts - c0, ang, kind
        out["contours"][v] = cont - c0
        out["colors"][v] = r.bgr[r.mask].mean(0) if r.mask.any() else 0.0
        small = (p.image_size, p.image_size)
        out["images"][v] = cv2.resize(r.bgr, small, interpolation=cv2.INTER_AREA)
        out["masks"][v] = cv2.resize(r.mask.astype(np.uint8) * 255, small, interpolation=cv2.INTER_AREA)
    inplane = np.arange(p.n_inplane) * (2 * np.pi / p.n_inplane)
    return Templates(**out, camera=cam, inplane=inplane, distance=dist, build_s=time.perf_counter() - t0)


def _arrays(t: Templates) -> dict:
    return dict(version=FORMAT_VERSION, poses=t.poses, points=t.points, angles=t.angles, kinds=t.kinds,
                contours=t.contours, colors=t.colors, images=t.images, masks=t.masks, K=t.camera.K,
                size=t.camera.width, inplane=t.inplane, distance=t.distance, build_s=t.build_s)


def _templates(z: dict) -> Templates:
    """Templates from a cache file's arrays; ValueError/KeyError when stale or inconsistent."""
    if int(z["version"]) != FORMAT_VERSION:
        raise ValueError(f"format version {int(z['version'])} != {FORMAT_VERSION}")
    n = int(z["size"])
    t = Templates(z["poses"], z["points"], z["angles"], z["kinds"], z["contours"], z["colors"],
                  z["images"], z["masks"],
                  Camera(z["K"], n, n), z["inplane"], float(z["distance"]), float(z["build_s"]), True)
    if not (np.isfinite(t.points).all() and t.points.shape[:2] == t.angles.shape == t.kinds.shape
            and len(t.poses) == len(t.points)):
        raise ValueError("inconsistent arrays")
    return t


def onboard(model: ObjectModel, p: OnboardingParams | None = None, light: Light | None = None,
            cache_dir=None, use_cache: bool = True, progress: bool = False) -> Templates:
    """Templates of ``model``: loaded from the cache when present and valid, else built (and saved)."""
    p = p or OnboardingParams()
    light = light or Light()
    path = cache_path(model, p, light, cache_dir)
    arrays = cache.load_arrays(path) if use_cache else None   # None (with a warning) when corrupt
    if arrays is not None:
        try:
            return _templates(arrays)
        except (ValueError, KeyError) as exc:  # stale: another format or inconsistent
            warnings.warn(f"template cache {path} is stale ({exc}); rebuilding it", stacklevel=2)
    t = build_templates(model, p, light, progress)
    if use_cache:
        cache.save_arrays(path, **_arrays(t))
    return t
