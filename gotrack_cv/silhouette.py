"""Silhouette-to-edge cue of the tracker (docs/METHOD.md, section Tracking).

Drift correction and a per-frame check that need no appearance match between the model and the
frame: the outer contour of the model's silhouette must lie on an image edge whose gradient runs
along the contour normal.  Tracking-specific and cheap: the contour is sampled from a render only
every few frames (:meth:`SilhouetteEdges.prepare`, by ray casting; each sample keeps its 3D point and a 3D probe
one pixel along its normal, so the samples follow the pose between renders), and the image
gradients are taken on the grey frame inside the object's box only (:meth:`SilhouetteEdges.set_frame`).
"""
from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .f2f import cast, silhouette_grid
from .geometry import invert, transform_points
from .imgops import sample_bilinear
from .optimize import Modality, Residuals, projection_jacobian


class SilhouetteEdges(Modality):
    """Point-to-edge residuals along the silhouette normals, Tukey-weighted.

    ``search``: px searched on each side of the projected contour; ``min_contrast``: grey-level
    step of a qualifying edge; ``orient_deg``: its gradient within this angle of the normal;
    ``sigma_px``: residual unit; ``tukey``: Tukey threshold (sigmas); ``score_px``: a contour sample
    counts as explained by an edge within this distance; ``max_points``: contour samples;
    ``grid_px``: ray spacing of the silhouette grid; ``scene``: the model's open3d RaycastingScene.
    """

    def __init__(self, model, camera: Camera, scene, search: int = 6, min_contrast: float = 12.0,
                 orient_deg: float = 40.0, sigma_px: float = 1.0, tukey: float = 4.0, score_px: float = 2.0,
                 max_points: int = 160, grid_px: int = 3, weight: float = 1.0):
        self.model, self.camera, self.scene, self.grid_px = model, camera, scene, int(grid_px)
        self.search_px, self.min_contrast, self.cos = int(search), float(min_contrast), np.cos(np.radians(orient_deg))
        self.sigma, self.tukey, self.score_px = float(sigma_px), float(tukey), float(score_px)
        self.max_points, self.weight = int(max_points), float(weight)
        self.X = self.Xn = np.zeros((0, 3))
        self._g, self._origin = None, np.zeros(2)

    def prepare(self, pose) -> int:
        """Contour samples of the silhouette at ``pose``; returns their count.  The silhouette is
        ray-cast on a grid every ``grid_px``; each contour sample is then located to half a pixel
        by a few rays along its normal."""
        self.X = self.Xn = np.zeros((0, 3))
        s = self.grid_px
        g = silhouette_grid(self.scene, self.model, pose, self.camera, s, 2 * s)
        if g is None or g[0].sum() < 4:
            return 0
        grid, origin = g
        m8 = np.pad(grid.astype(np.uint8), 1)
        cs, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = np.concatenate([c[:, 0] for c in cs]).astype(np.float64)
        pts = pts[np.linspace(0, len(pts), min(self.max_points, len(pts)), endpoint=False).astype(int)]
        blur = cv2.GaussianBlur(m8.astype(np.float32), (0, 0), 1.0)
        gr = sample_bilinear(np.dstack([cv2.Sobel(blur, cv2.CV_32F, 1, 0), cv2.Sobel(blur, cv2.CV_32F, 0, 1)]),
                             pts[:, 0], pts[:, 1])
        norm = np.linalg.norm(gr, axis=1)
        keep = norm > 1e-6
        uv, n = (pts[keep] - 1) * s + origin, -gr[keep] / norm[keep, None]
        # rays every half pixel along the normal, from 1.5 grid steps inside to 1.5 outside
        offs = np.arange(-1.5 * s, 1.5 * s + 1e-9, 0.5)
        q = (uv[:, None, :] + offs[None, :, None] * n[:, None, :]).reshape(-1, 2)
        hit, _, X, _ = cast(self.scene, pose, self.camera, q, 0.0)
        hit, X = hit.reshape(len(uv), len(offs)), X.reshape(len(uv), len(offs), 3)
        last = len(offs) - 1 - np.argmax(hit[:, ::-1], axis=1)       # outermost hit on each line
        ok = hit.any(1) & (last < len(offs) - 1)
        i = np.flatnonzero(ok)
        X, n = X[i, last[i]], n[i]
        z = transform_points(pose, X)[:, 2]
        c = self.camera.project(transform_points(pose, X)) + 0.25 * n  # halfway to the first miss
        Tinv = invert(pose)
        self.X = transform_points(Tinv, self.camera.backproject(c, z))
        self.Xn = transform_points(Tinv, self.camera.backproject(c + n, z))
        return len(self.X)

    def set_frame(self, grey, roi) -> None:
        """3x3 Sobel gradients of the grey frame inside ``roi`` (x0, y0, x1, y1), scaled so that a
        step edge of height h peaks at about h."""
        x0, y0, x1, y1 = roi
        gx, gy = cv2.spatialGradient(np.ascontiguousarray(grey[y0:y1, x0:x1]))
        self._g = np.dstack([gx, gy]).astype(np.float32) * 0.25  # 3x3 Sobel: a step of h peaks at h
        self._origin = np.array([x0, y0], np.float64)

    def _project(self, pose):
        P = transform_points(pose, self.X)
        uv, un = self.camera.project(P), self.camera.project(transform_points(pose, self.Xn))
        n = un - uv
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
        return P, np.nan_to_num(uv), np.nan_to_num(n)

    def search(self, uv, n):
        """Signed distance (px along ``n``) from each of ``uv`` to the nearest qualifying edge, and
        whether one was found."""
        offs = np.arange(-self.search_px, self.search_px + 1, dtype=np.float64)
        q = uv[:, None, :] + offs[None, :, None] * n[:, None, :] - self._origin
        s = sample_bilinear(self._g, q[..., 0].ravel(), q[..., 1].ravel(), cv2.BORDER_CONSTANT).reshape(len(uv), -1, 2)
        along = np.abs((s * n[:, None, :]).sum(2))
        cand = (along >= self.cos * np.linalg.norm(s, axis=2)) & (
            along >= np.maximum(self.min_contrast, 0.3 * along.max(1, keepdims=True)))
        cand[:, 1:] &= along[:, 1:] >= along[:, :-1]
        cand[:, :-1] &= along[:, :-1] >= along[:, 1:]
        found = cand.any(1)
        k = np.argmin(np.where(cand, np.abs(offs)[None], np.inf), axis=1)
        kk = np.clip(k, 1, len(offs) - 2)
        i = np.arange(len(uv))
        a, b, c = along[i, kk - 1], along[i, kk], along[i, kk + 1]
        den = a - 2 * b + c
        sub = np.where((k == kk) & (np.abs(den) > 1e-9), 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
        return offs[k] + np.clip(sub, -0.5, 0.5), found

    def residuals(self, pose) -> Residuals:
        if not len(self.X) or self._g is None:
            return Residuals.empty()
        P, uv, n = self._project(pose)
        d, found = self.search(uv, n)
        r = np.where(found, -d, 0.0) / self.sigma
        c = pose[:3, :3] @ self.model.center + pose[:3, 3]
        J = np.einsum("nk,nkj->nj", n, projection_jacobian(P, c, self.camera.K)) / self.sigma
        u = np.clip(np.abs(r) / self.tukey, 0, 1)
        w = np.where(found & (P[:, 2] > 0), (1 - u * u) ** 2, 0.0)
        return Residuals(r, J, w)

    def score(self, pose) -> float:
        """Share in [0, 1] of the contour samples with a qualifying edge within ``score_px`` at ``pose``."""
        if not len(self.X) or self._g is None:
            return 0.0
        _, uv, n = self._project(pose)
        d, found = self.search(uv, n)
        return float((found & (np.abs(d) <= self.score_px)).mean())
