"""Sparse viewpoint model of an object's silhouette, as in ICG (Stoiber et al., CVPR 2022)
(docs/METHOD.md, section Region modality).

Once per mesh, the silhouette is rendered from ``n_views`` directions on a Fibonacci sphere and
``n_lines`` contour points are kept per view: their 3D model point, 3D outward normal and how far
the object (and the background) extends along that normal.  At run time the view nearest to the
current viewing direction gives contour samples at any pose without rendering.  The contour
generator changes slowly with the viewing direction (for a smooth surface a point ``a`` rad off the
limb lies ``r a^2 / 2`` inside the silhouette), so views ~6 deg apart are enough.

The views are rendered from ``distance`` object radii.  Seen from ``D`` radii, a sphere's contour
generator is a circle of radius ``r sqrt(1 - 1 / D^2)``; seen from another distance it projects
inside (nearer views) or outside (farther views) the true silhouette: from 4 radii, 2.6 % of the
radius too small for an object 9 radii away, 1.2 px on a 45 px radius, a one-sided pull where the
image border cuts the silhouette.  The tracker's edge cue therefore uses views from 10 radii
(0.1 % at 9 radii); the region cue keeps the 4 radii it was measured with on LM-O.
"""
from __future__ import annotations

import math
import sys
import time
import warnings
import weakref
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..core.cache import cache_path, load_arrays, save_arrays
from ..core.camera import Camera
from ..core.geometry import fibonacci_sphere, invert, look_at_pose, transform_points
from ..core.model import ObjectModel
from ..core.render import RaycastRenderer

VIEW_SIZE = 128        # px of the view renders; the object's bounding sphere spans 80 % of them
VIEW_DISTANCE = 4.0    # default view camera distance, in object radii (see above)
MAX_EXTENT_PX = 64     # how far the in/out extents along a normal are searched in a view render (px)


@dataclass
class SparseViews:
    """Contour points of the silhouette seen from ``dirs`` (V, 3) (unit vectors from the object's
    centre towards the camera, model frame): per view ``X`` (V, M, 3) model points, ``N`` (V, M, 3)
    outward normals (model frame), ``fg`` / ``bg`` (V, M) how far object / background extend along the
    normal (model units; 0 marks a padded, unused point)."""

    dirs: np.ndarray
    X: np.ndarray
    N: np.ndarray
    fg: np.ndarray
    bg: np.ndarray

    def check(self, n_views: int, n_lines: int) -> None:
        """Raise ValueError unless the arrays have the expected shapes and are finite."""
        shapes = (self.dirs.shape, self.X.shape, self.N.shape, self.fg.shape, self.bg.shape)
        want = ((n_views, 3), (n_views, n_lines, 3), (n_views, n_lines, 3), (n_views, n_lines), (n_views, n_lines))
        if shapes != want:
            raise ValueError(f"array shapes {shapes}, expected {want}")
        if not all(np.isfinite(a).all() for a in (self.dirs, self.X, self.N, self.fg, self.bg)):
            raise ValueError("non-finite values")

    def nearest(self, pose, center) -> int:
        """Index of the view closest to the viewing direction of ``pose``."""
        cam_in_model = -pose[:3, :3].T @ pose[:3, 3]
        d = cam_in_model - center
        return int(np.argmax(self.dirs @ (d / max(math.sqrt(d.dot(d)), 1e-12))))


def contour_points(mask: np.ndarray, n_points: int):
    """Up to ``n_points`` evenly spaced pixels of the outer contour of ``mask`` and their outward unit
    normals (from the smoothed mask's gradient): (K, 2) int, (K, 2) float; ``None`` when empty."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return None
    pts = np.concatenate([c[:, 0] for c in cs])
    if len(pts) < 8:
        return None
    pick = pts[np.linspace(0, len(pts) - 1, min(n_points, len(pts))).astype(int)]
    soft = cv2.GaussianBlur(mask.astype(np.float32), (7, 7), 1.5)
    g = -np.stack([cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)[pick[:, 1], pick[:, 0]],
                   cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)[pick[:, 1], pick[:, 0]]], 1)
    norm = np.linalg.norm(g, axis=1)
    ok = norm > 1e-6
    return pick[ok], g[ok] / norm[ok, None]


def _extents(mask, start, n) -> tuple[np.ndarray, np.ndarray]:
    """Px from ``start`` along ``-n`` until ``mask`` ends (the object's extent inwards) and along
    ``n`` until it begins (the background's extent outwards), each capped at MAX_EXTENT_PX."""
    H, W = mask.shape
    steps = np.r_[-np.arange(1, MAX_EXTENT_PX + 1), np.arange(1, MAX_EXTENT_PX + 1)].astype(np.float64)
    x = np.rint(start[:, :1] + steps * n[:, :1]).astype(np.intp)
    y = np.rint(start[:, 1:] + steps * n[:, 1:]).astype(np.intp)
    # samples off the image read a False pixel: the mask padded by one pixel of False all round
    # (steps run at most MAX_EXTENT_PX px, so the ones beyond the pad are clipped onto it)
    padded = np.zeros((H + 2, W + 2), bool)
    padded[1:-1, 1:-1] = mask
    np.clip(x + 1, 0, W + 1, out=x)
    np.clip(y + 1, 0, H + 1, out=y)
    y *= W + 2
    y += x
    m = padded.ravel().take(y)
    out = []
    for change in (~m[:, :MAX_EXTENT_PX], m[:, MAX_EXTENT_PX:]):
        out.append(np.where(change.any(1), change.argmax(1), MAX_EXTENT_PX).astype(np.float64))
    return out[0], out[1]


def _silhouettes(rend: RaycastRenderer, poses, cam: Camera, batch: int = 64):
    """(mask (H, W) bool, depth (H, W) float32) of the model at each of ``poses`` in ``cam``: what
    ``rend.render(pose, cam)`` gives for them, without its shading, with rays only inside the box
    of the projected vertices (no ray outside it can hit) and one ray cast per ``batch`` views."""
    import open3d as o3d
    H, W = cam.height, cam.width
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    uv1 = np.stack([u.ravel(), v.ravel(), np.ones(u.size, np.float32)], 1)
    d_cam = uv1 @ np.linalg.inv(cam.K).T.astype(np.float32)   # as RaycastRenderer's pinhole ray grid
    pix = np.arange(H * W).reshape(H, W)
    from scipy.spatial import ConvexHull, QhullError  # here: `import gotrack_cv` does not load scipy.spatial

    V = rend.model.vertices
    try:  # the projected hull's box is the projected mesh's box (the views see the object from outside it)
        V = V[ConvexHull(V).vertices]
    except (QhullError, ValueError):  # flat or degenerate meshes: every vertex
        pass
    for b in range(0, len(poses), batch):
        rays, spans = [], []
        for T in poses[b:b + batch]:
            uv = cam.project(transform_points(T, V))
            x0, y0 = (int(q) for q in np.clip(np.floor(uv.min(0)) - 2, 0, [W, H]))
            x1, y1 = (int(q) for q in np.clip(np.ceil(uv.max(0)) + 3, 0, [W, H]))
            # only the pixels of the projected hull's outline (drawn 2 px wider) can be hit
            near = np.zeros((y1 - y0, x1 - x0), np.uint8)
            poly = cv2.convexHull(np.round((uv - [x0, y0]) * 16).astype(np.int32))
            cv2.fillConvexPoly(near, poly, 1, cv2.LINE_8, 4)
            cv2.polylines(near, [poly], True, 1, 5, cv2.LINE_8, 4)
            idx = pix[y0:y1, x0:x1][near > 0]
            Tc2m = invert(T)
            r = np.empty((len(idx), 6), np.float32)
            r[:, :3] = Tc2m[:3, 3]
            r[:, 3:] = d_cam[idx] @ Tc2m[:3, :3].astype(np.float32).T
            rays.append(r)
            spans.append(idx)
        t = rend.scene.cast_rays(o3d.core.Tensor.from_numpy(np.concatenate(rays)), nthreads=rend.threads)["t_hit"]
        t = t.numpy()
        start = 0
        for idx in spans:
            ti = t[start:start + len(idx)]
            start += len(idx)
            hit = np.isfinite(ti)
            mask, depth = np.zeros(H * W, bool), np.zeros(H * W, np.float32)
            mask[idx[hit]], depth[idx[hit]] = True, ti[hit]
            yield mask.reshape(H, W), depth.reshape(H, W)


def build_sparse_views(model: ObjectModel, n_views: int, n_lines: int, distance: float = VIEW_DISTANCE,
                       renderer=None) -> SparseViews:
    """Render the silhouette from ``n_views`` directions ``distance`` radii away and keep ``n_lines``
    contour points each."""
    rend = renderer or RaycastRenderer(model)
    dist = distance * model.radius
    f = 0.4 * VIEW_SIZE * dist / model.radius
    c0 = (VIEW_SIZE - 1) / 2.0
    cam = Camera([[f, 0, c0], [0, f, c0], [0, 0, 1]], VIEW_SIZE, VIEW_SIZE)
    dirs = fibonacci_sphere(n_views)
    X = np.zeros((n_views, n_lines, 3))
    N = np.zeros((n_views, n_lines, 3))
    fg = np.zeros((n_views, n_lines))
    bg = np.zeros((n_views, n_lines))
    poses = [look_at_pose(model.center + d * dist, model.center) for d in dirs]
    for k, (T, (mask, depth)) in enumerate(zip(poses, _silhouettes(rend, poses, cam))):
        cont = contour_points(mask, n_lines)
        if cont is None:
            continue
        pick, n2 = cont
        z = depth[pick[:, 1], pick[:, 0]].astype(np.float64)
        ok = z > 0
        pick, n2, z = pick[ok], n2[ok], z[ok]
        c = pick + 0.5 * n2  # the contour lies half a pixel outside the last object pixel
        m = len(c)
        X[k, :m] = transform_points(invert(T), cam.backproject(c, z))
        N[k, :m] = np.c_[n2, np.zeros(m)] @ T[:3, :3]       # camera-plane normal -> model frame
        inwards, outwards = _extents(mask, c, n2)
        fg[k, :m] = inwards * z / f
        bg[k, :m] = outwards * z / f
    return SparseViews(dirs, X, N, fg, bg)


_VIEWS: dict = {}  # (id(model), distance) -> (weakref to the model, key, SparseViews): one build per mesh and process
FORMAT_VERSION = 2  # 2: float32 on disk (compressed), ~3x smaller than 1's float64


def sparse_views(model: ObjectModel, n_views: int, n_lines: int, distance: float = VIEW_DISTANCE,
                 use_cache: bool = True) -> SparseViews:
    """The sparse viewpoint model of ``model`` seen from ``distance`` radii: built once per process,
    model and distance, and kept on disk (gotrack_cv.core.cache, kind ``viewpoints``) across processes
    unless ``use_cache`` is False.  A build (1-3 s for 1000 views) says so in one line on stderr."""
    key = dict(n_views=n_views, n_lines=n_lines, size=VIEW_SIZE, distance=float(distance),
               extent=MAX_EXTENT_PX, version=FORMAT_VERSION)
    hit = _VIEWS.get((id(model), float(distance)))
    if hit is not None and hit[0]() is model and hit[1] == key:
        return hit[2]
    path = cache_path("viewpoints", model, key)
    arrays = load_arrays(path) if use_cache else None
    views = None
    if arrays is not None:
        try:
            views = SparseViews(**{k: a.astype(np.float64) for k, a in arrays.items()})
            views.check(n_views, n_lines)
        except (TypeError, ValueError) as exc:
            warnings.warn(f"cache file {path} is stale ({exc}); rebuilding it", stacklevel=2)
            views = None
    if views is None:
        t0 = time.perf_counter()
        print(f"gotrack_cv: building the sparse viewpoint model of {model.name or 'the mesh'} ({n_views} views, once per "
              f"mesh{'; cached in ' + str(path.parent) if use_cache else ''}) ...", end="", file=sys.stderr, flush=True)
        built = build_sparse_views(model, n_views, n_lines, distance)
        print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        stored = {k: a.astype(np.float32) for k, a in asdict(built).items()}
        views = SparseViews(**{k: a.astype(np.float64) for k, a in stored.items()})  # as a cache hit reads it
        if use_cache:
            save_arrays(path, **stored)
    _VIEWS[(id(model), float(distance))] = (weakref.ref(model), key, views)
    return views
