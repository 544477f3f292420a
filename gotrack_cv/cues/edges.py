"""Edge cue: the model's silhouette contour aligned to image edges along its normals
(docs/METHOD.md, section Refinement on real photographs), used by the refiner's joint fit and by
the tracker's drift correction and per-frame check.

The cue needs no appearance match between the model and the photo, only an intensity or colour
step where the object ends, in the direction the silhouette predicts; so it works for grey CAD
models of textured objects and across any render-to-photo gap.  Contour samples come either from a
render at the exact pose (``contour="render"``, the refiner's: the mask's outer contour lifted to
3D with the rendered depth, 2D normals fixed at the prepared pose) or from the sparse viewpoint
model (``contour="views"``, the tracker's: :mod:`gotrack_cv.cues.viewpoints`, no render, 3D normals that
follow the pose).  Each Gauss-Newton linearisation projects them, searches along each normal,
over ``search`` samples spaced ``scale`` px apart, for the nearest image edge whose gradient points
along the normal (within ``orient_deg``; either polarity) and is strong, and gives a point-to-line
residual with a Tukey weight.  Gradients are taken once per image and scale, inside a region of
interest only; colour images use the strongest channel, grey images their one channel.  Large
``scale`` (blurred gradients, wide search) pulls in large errors; small ``scale`` aligns precisely.

:meth:`EdgeModality.score` is the share of contour samples with such an edge within ~2 px at a pose;
:meth:`EdgeModality.interior_score` (the share of the model's own texture edges the image repeats)
is one of the joint refiner's score terms (:class:`gotrack_cv.fit.joint.ScoreTerms`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.imgops import sample_bilinear
from ..core.errors import InvalidInputError
from ..core.geometry import invert, transform_points
from ..core.model import ObjectModel
from . import kernels
from .base import Frame, Modality, Residuals, as_frame, normal_jacobian
from ..core.render import Light, RaycastRenderer
from .viewpoints import sparse_views

NORMAL_PROBE = 1e-3  # a normal is projected as the image step of a point moved this share of the diameter


@dataclass
class EdgeParams:
    """Settings of :class:`EdgeModality`."""

    contour: str = "render"       # "render": samples from a render at the exact pose (refinement); "views": from the
                                  # sparse viewpoint model, no render, normals follow the pose (tracking: cheap)
    step_px: float = 2.0          # "render": spacing of the contour samples along the contour (px) ...
    max_points: int = 300         # ... at most this many (the spacing grows for large objects)
    viewpoints: int = 1000        # "views": directions of the sparse viewpoint model (as RegionParams)
    n_points: int = 200           # "views": contour samples per view (as RegionParams.n_lines)
    view_distance: float = 10.0   # "views": distance of the views, in object radii (gotrack_cv/cues/viewpoints.py says why)
    orient_deg: float = 40.0      # an image edge counts when its gradient is within this angle of the normal
    min_contrast: float = 20.0    # ... and the colour step there (max over channels, grey levels) is above this
    relative_peak: float = 0.3    # ... and it is at least this share of the strongest edge on its search line
    search: int = 7               # search samples on each side of the contour, ``scale`` px apart
    sigma_px: float = 1.0         # residual unit (px) at scale 1; scale s uses s * sigma_px
    tukey: float = 4.0            # Tukey threshold on the residual, in units of sigma
    score_px: float = 2.0         # score: a contour sample is explained by an edge within this distance (px)
    min_interior: int = 30        # interior_score: fewer texture-edge pixels than this -> no interior score
    normalize: bool = True        # weights sum to 100 whatever the sample count (else 1 per sample)


def _finite(a: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(a)``, without its cost when every value is finite already."""
    return a if np.isfinite(a).all() else np.nan_to_num(a)


class EdgeModality(Modality):
    """Silhouette-contour-to-image-edge residuals for :func:`gotrack_cv.fit.optimize.fit`.

    >>> edges = EdgeModality(model, camera)
    >>> frame = Frame(image, camera, roi=edges.roi_around(pose, 40))   # BGR or grey; gradients in the roi
    >>> edges.prepare(frame, pose, scale=4)   # contour samples at pose, search lines 4 px apart
    >>> fit([edges], pose, model.center, model.diameter)
    >>> edges.score(frame, pose)
    """

    def __init__(self, model: ObjectModel, camera: Camera, params: EdgeParams | None = None,
                 renderer: RaycastRenderer | None = None):
        self.model, self.camera = model, camera
        self.params = p = params or EdgeParams()
        if p.contour not in ("render", "views"):
            raise InvalidInputError(f"contour: expected 'render' or 'views', got {p.contour!r}")
        self.views = sparse_views(model, p.viewpoints, p.n_points, p.view_distance) if p.contour == "views" else None
        self.renderer = (renderer or RaycastRenderer(model)) if p.contour == "render" else None
        self.normals = np.zeros((0, 2))    # "render": outward 2D normals at the prepared pose
        self._albedo: RaycastRenderer | None = None    # unshaded renderer of interior_score, built on first use
        self.frame: Frame | None = None    # the frame of the last prepare (residuals search its edges)
        self.X = np.zeros((0, 3))          # contour samples, model coordinates
        self.N = np.zeros((0, 3))          # their outward 3D normals, model coordinates
        self._X_probe = self.X             # "views": X moved along N by the normal probe (_project)
        self.scale = 1.0

    # -- image side ---------------------------------------------------------------------------------
    @staticmethod
    def _roi_image(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """``frame.image`` (BGR or grey, as given) cut to ``frame.roi`` (lookups outside it see no
        edge; a box under 4 px: the whole image), and (2,) image px of its top-left corner."""
        got = frame.cache.get("edges_roi")
        if got is None:
            H, W = frame.image.shape[:2]
            roi = frame.roi
            x0, y0, x1, y1 = (0, 0, W, H) if roi is None else (int(max(0, roi[0])), int(max(0, roi[1])),
                                                                  int(min(W, roi[2])), int(min(H, roi[3])))
            if x1 - x0 < 4 or y1 - y0 < 4:
                x0, y0, x1, y1 = 0, 0, W, H
            got = frame.cache["edges_roi"] = frame.image[y0:y1, x0:x1], np.array([x0, y0], np.float64)
        return got

    def offset(self, frame: Frame) -> np.ndarray:
        """(2,) image px of the top-left corner of ``frame``'s gradient images (its ``roi``)."""
        return self._roi_image(frame)[1]

    def roi_around(self, pose: np.ndarray, extra_px: float) -> tuple:
        """(x0, y0, x1, y1) image box of the object's bounding sphere at ``pose`` plus ``extra_px``."""
        c = transform_points(pose, self.model.center)[0]
        uv = self.camera.project(c[None])[0]
        r = self.model.radius * self.camera.K[0, 0] / max(c[2], 1e-9) * 1.2 + extra_px
        return uv[0] - r, uv[1] - r, uv[0] + r + 1, uv[1] + r + 1

    def gradients(self, frame: Frame, scale: float) -> np.ndarray:
        """(H, W, 2) float32 gradient over ``frame``'s roi (colour: per pixel the channel with the
        largest magnitude) of the image blurred for ``scale`` (grey at scale 1: unblurred),
        normalised so that a step edge of height h peaks at about h; kept in ``frame.cache``."""
        key = ("edges_grad", round(float(scale), 3))
        g = frame.cache.get(key)
        image = self._roi_image(frame)[0]
        if g is None and image.ndim == 2 and scale <= 1.0:
            # grey at full resolution (the tracker): OpenCV's fused 3x3 Sobel on uint8, no blur;
            # a step edge of height h peaks at 4 h, hence the 1/4
            gx, gy = cv2.spatialGradient(np.ascontiguousarray(image))
            g = frame.cache[key] = np.dstack([gx, gy]).astype(np.float32) * 0.25
        if g is None:
            img = image.astype(np.float32)
            sigma = max(0.8, 0.6 * scale)
            img = cv2.GaussianBlur(img, (0, 0), sigma)
            norm = np.sqrt(2 * np.pi * (sigma ** 2 + 0.5)) / 8.0   # Sobel /8 = derivative; peak of a blurred step
            gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) * norm
            gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) * norm
            if gx.ndim == 2:
                g = frame.cache[key] = np.dstack([gx, gy])
                return g
            best = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
            g = frame.cache[key] = np.concatenate([np.take_along_axis(gx, best, 2),
                                                   np.take_along_axis(gy, best, 2)], axis=2)
        return g

    # -- model side ---------------------------------------------------------------------------------
    def _rendered_contour(self, pose: np.ndarray, scale: float = 1.0):
        """Outer contour samples of the rendered silhouette at ``pose``: (model points (N, 3),
        pixels (N, 2), outward unit normals (N, 2)); empty when the object is not in view.  For
        ``scale`` > 2 the silhouette is rendered at 2 / ``scale`` of the resolution (cheaper)."""
        f = min(1.0, 2.0 / scale)
        cam = self.camera if f == 1.0 else self.camera.scaled(f)
        r = self.renderer.render(pose, cam, roi=True)
        empty = np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2))
        if r.mask.sum() < 20:
            return empty
        m8 = r.mask.astype(np.uint8)
        cs, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = np.concatenate([c[:, 0] for c in cs]).astype(np.float64)
        step = max(self.params.step_px, len(pts) / self.params.max_points)
        pts = pts[np.round(np.arange(0, len(pts), step)).astype(int) % len(pts)]
        # outward normal = minus the gradient of the blurred mask
        blur = cv2.GaussianBlur(m8.astype(np.float32), (0, 0), 2.0)
        g = sample_bilinear(np.dstack([cv2.Sobel(blur, cv2.CV_32F, 1, 0), cv2.Sobel(blur, cv2.CV_32F, 0, 1)]),
                            pts[:, 0], pts[:, 1])
        nrm = np.linalg.norm(g, axis=1)
        keep = nrm > 1e-6
        pts, n = pts[keep], -g[keep] / nrm[keep, None]
        xi, yi = pts[:, 0].astype(int), pts[:, 1].astype(int)
        z = r.depth[yi, xi].astype(np.float64)
        ok = z > 0
        pts = pts + 0.5 * n            # the silhouette runs half a pixel outside the boundary pixels
        P = cam.backproject(pts[ok], z[ok])
        return transform_points(invert(pose), P), self.camera.project(P), n[ok].astype(np.float64)

    def contour(self, pose: np.ndarray, uncovered: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Contour samples of the sparse view nearest to ``pose``: model points (N, 3) and their
        outward 3D normals (N, 3), but (``uncovered``) those whose search line ``cover`` hides
        (:func:`~gotrack_cv.cues.cover.hidden_samples`); empty when the object is behind the camera."""
        from .cover import hidden_samples
        v = self.views.nearest(pose, self.model.center)
        used = self.views.fg[v] > 0
        X, N = self.views.X[v][used], self.views.N[v][used]
        if (transform_points(pose, X)[:, 2] <= 0).any():
            return np.zeros((0, 3)), np.zeros((0, 3))
        if self.cover is None or not uncovered or not len(X):
            return X, N
        keep = ~hidden_samples(self.cover, self, pose, X, N)
        return X[keep], N[keep]

    def visible_share(self, pose: np.ndarray) -> float:
        """Share of the contour samples at ``pose`` that ``cover`` does not hide (1 without a cover)."""
        from .cover import hidden_samples
        if self.cover is None:
            return 1.0
        X, N = self.contour(pose, uncovered=False)
        return float((~hidden_samples(self.cover, self, pose, X, N)).mean()) if len(X) else 1.0

    def _project(self, pose, X, N, X_probe=None):
        """Camera points (N, 3), pixels (N, 2) and 2D unit normals (N, 2) of samples ``X``, ``N``
        (``X_probe``: ``X`` moved along ``N`` by the normal probe, when already known)."""
        if X_probe is None:
            X_probe = X + N * (NORMAL_PROBE * self.model.diameter)
        R, t = pose[:3, :3].T, pose[:3, 3]
        P = X @ R + t
        if self.camera.dist is None:  # Camera.project, both point sets at once
            K = self.camera.K.T
            with np.errstate(divide="ignore", invalid="ignore"):
                uvw = P @ K
                uv = uvw[:, :2] / uvw[:, 2:3]
                uvw = (X_probe @ R + t) @ K
                step = uvw[:, :2] / uvw[:, 2:3] - uv
        else:
            uv = self.camera.project(P)
            step = self.camera.project(X_probe @ R + t) - uv
        n = step / np.maximum(np.sqrt((step * step).sum(1))[:, None], 1e-12)
        return P, _finite(uv), _finite(n)

    def prepare(self, frame: Frame, pose: np.ndarray, scale: float = 1.0) -> int:
        """Contour samples at ``pose`` for search lines ``scale`` px apart in ``frame`` (a
        :class:`~gotrack_cv.cues.base.Frame`; an image: whole-image gradients); returns their count."""
        self.frame = as_frame(frame, self.camera)
        if self.views is None:
            self.X, _, self.normals = self._rendered_contour(pose, scale)
        else:
            self.X, self.N = self.contour(pose)
            self._X_probe = self.X + self.N * (NORMAL_PROBE * self.model.diameter)
        self.scale = float(scale)
        return len(self.X)

    def _samples_at(self, pose):
        """Camera points, pixels and 2D normals of the prepared samples at ``pose``."""
        if self.views is None:
            P = transform_points(pose, self.X)
            return P, np.nan_to_num(self.camera.project(P)), self.normals
        return self._project(pose, self.X, self.N, self._X_probe)

    # -- correspondence search ------------------------------------------------------------------------
    def search(self, frame: Frame, uv: np.ndarray, normals: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (px, along the normal) from each of ``uv`` (N, 2) to the nearest
        qualifying edge of ``frame`` on its search line, and whether one was found (N,) bool."""
        p = self.params
        N = len(uv)
        if not N:
            return np.zeros(0), np.zeros(0, bool)
        g = self.gradients(frame, scale)
        offs = np.arange(-p.search, p.search + 1) * scale                       # (S,)
        S = len(offs)
        # the search lines as (S, N) arrays: each operation runs over all lines at once
        o = self.offset(frame)
        nx, ny = normals[:, 0], normals[:, 1]
        qx = (uv[:, 0] - o[0])[None] + offs[:, None] * nx[None]
        qy = (uv[:, 1] - o[1])[None] + offs[:, None] * ny[None]
        # bilinear gradient samples (as imgops.sample_bilinear, without its flat map)
        sx, sy = (c.astype(np.float32, copy=False) for c in cv2.split(cv2.remap(
            g, qx.astype(np.float32), qy.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)))
        k = kernels.get()
        if k is not None:
            return k.edge_pick(sx, sy, nx, ny, offs, float(np.cos(np.radians(p.orient_deg))), float(p.min_contrast),
                               float(p.relative_peak), float(scale))
        along = np.abs(sx * nx + sy * ny)                                       # |g . n|
        cand = along >= np.cos(np.radians(p.orient_deg)) * np.sqrt(sx * sx + sy * sy)  # aligned ...
        cand &= along >= np.maximum(p.min_contrast, p.relative_peak * along.max(0))  # ... strong ...
        cand[1:] &= along[1:] >= along[:-1]                                     # ... a peak
        cand[:-1] &= along[:-1] >= along[1:]
        found = cand.any(0)
        # the candidate nearest to the contour (of two at the same distance: the inner one)
        k = np.argmin(np.where(cand, np.abs(offs)[:, None], np.inf), axis=0)
        # sub-sample position of the peak: parabola through the neighbours
        kk = np.minimum(np.maximum(k, 1), S - 2)
        i = np.arange(N)
        a, b, c = along[kk - 1, i], along[kk, i], along[kk + 1, i]
        den = a - 2 * b + c
        sub = np.where((k == kk) & (np.abs(den) > 1e-9), 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
        return offs[k] + np.minimum(np.maximum(sub, -0.5), 0.5) * scale, found

    def residuals(self, pose: np.ndarray) -> Residuals:
        if not len(self.X) or self.frame is None:
            return Residuals.empty()
        p = self.params
        P, uv, n = self._samples_at(pose)
        front = P[:, 2] > 1e-6
        d, found = self.search(self.frame, uv, n, self.scale)
        sigma = p.sigma_px * self.scale
        r = np.where(found, -d, 0.0) / sigma                          # n . (uv - edge), edge = uv + d n
        c = pose[:3, :3] @ self.model.center + pose[:3, 3]
        J = normal_jacobian(P, c, self.camera.K, n) / sigma           # (N, 6)
        u = np.minimum(np.abs(r) / p.tukey, 1)
        w = np.where(found & front, (1 - u * u) ** 2, 0.0)
        if p.normalize:
            w *= 100.0 / max(len(r), 1)
        return Residuals(r, J, w)

    def interior_score(self, frame: Frame, pose: np.ndarray) -> float | None:
        """Share in [0, 1] of the model's own texture edges (albedo steps at least 3 px inside the
        silhouette) at ``pose`` that the image repeats: an image edge of at least ``min_contrast``
        of ``frame`` there whose orientation is within ``orient_deg`` / 2 (either polarity).  Orientation, not
        colour, is compared, so a render-to-photo gap matters little.  None when the model shows
        fewer than ``min_interior`` such edge pixels there (e.g. an untextured CAD model)."""
        p, frame = self.params, as_frame(frame, self.camera)
        if self._albedo is None:
            self._albedo = RaycastRenderer(self.model, light=Light(ambient=1.0, diffuse=0.0))
        r = self._albedo.render(pose, self.camera, roi=True)
        if r.mask.sum() < 20:
            return None
        ys, xs = np.nonzero(r.mask)
        x0, y0 = max(xs.min() - 3, 0), max(ys.min() - 3, 0)
        box = np.s_[y0:ys.max() + 4, x0:xs.max() + 4]
        mask, bgr = r.mask[box], r.bgr[box]
        inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        grey = cv2.GaussianBlur(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32), (0, 0), 0.8)
        norm = np.sqrt(2 * np.pi * (0.8 ** 2 + 0.5)) / 8.0
        tx, ty = cv2.Sobel(grey, cv2.CV_32F, 1, 0) * norm, cv2.Sobel(grey, cv2.CV_32F, 0, 1) * norm
        tm = np.hypot(tx, ty)
        sel = inner & (tm >= 0.5 * p.min_contrast)
        if sel.sum() < p.min_interior:
            return None
        yy, xx = np.nonzero(sel)
        o = self.offset(frame)
        g = sample_bilinear(self.gradients(frame, 1.0), xx + x0 - o[0], yy + y0 - o[1], cv2.BORDER_CONSTANT)
        t = np.stack([tx[sel], ty[sel]], 1) / tm[sel, None]
        gm = np.linalg.norm(g, axis=1)
        cos = np.abs((g * t).sum(1)) / np.maximum(gm, 1e-6)
        return float(((cos >= np.cos(np.radians(p.orient_deg / 2))) & (gm >= 0.5 * p.min_contrast)).mean())

    def score(self, frame: Frame, pose: np.ndarray) -> float:
        """Share in [0, 1] of the silhouette's contour samples at ``pose`` that have an edge of
        ``frame`` within ``score_px`` along their normal (0 when the object is not in view)."""
        frame = as_frame(frame, self.camera)
        if self.views is None:
            _, uv, n = self._rendered_contour(pose, 1.0)
        else:
            X, N = self.contour(pose)
            _, uv, n = self._project(pose, X, N)
        if not len(uv):
            return 0.0
        d, found = self.search(frame, uv, n, 1.0)
        return float((found & (np.abs(d) <= self.params.score_px)).mean())
