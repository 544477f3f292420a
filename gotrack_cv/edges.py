"""Edge cue of the joint pose fit: the model's projected silhouette contour aligned to image edges
along its normals (docs/METHOD.md, section Refinement on real photographs).

The cue needs no appearance match between the model and the photo, only an intensity or colour
step where the object ends, in the direction the silhouette predicts; so it works for grey CAD
models of textured objects and across any render-to-photo gap.  At a pose, :meth:`EdgeModality.prepare`
renders the object's mask, samples its outer contour every ``step_px`` pixels and lifts the samples
to 3D with the rendered depth; each Gauss-Newton linearisation then searches along the contour
normal, over ``search`` samples spaced ``scale`` px apart, for the nearest image edge whose colour
gradient points along that normal (within ``orient_deg``; either polarity) and is strong, and
gives a point-to-line residual with a Tukey weight.  Large ``scale`` (blurred gradients, wide
search) pulls in large errors; small ``scale`` aligns precisely.

:meth:`EdgeModality.score` is the share of contour samples with such an edge within ~2 px at a pose;
:meth:`EdgeModality.interior_score` (the share of the model's own texture edges the image repeats)
is half of the joint refiner's score (:meth:`gotrack_cv.joint.JointFit.score`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .imgops import sample_bilinear
from .geometry import invert, transform_points
from .model import ObjectModel
from .optimize import Modality, Residuals, projection_jacobian
from .render import Light, RaycastRenderer


@dataclass
class EdgeParams:
    """Settings of :class:`EdgeModality`."""

    step_px: float = 2.0          # spacing of the contour samples along the contour (px)
    max_points: int = 300         # at most this many contour samples (the spacing grows for large objects)
    orient_deg: float = 40.0      # an image edge counts when its gradient is within this angle of the normal
    min_contrast: float = 20.0    # ... and the colour step there (max over channels, grey levels) is above this
    relative_peak: float = 0.3    # ... and it is at least this share of the strongest edge on its search line
    search: int = 7               # search samples on each side of the contour, ``scale`` px apart
    sigma_px: float = 1.0         # residual unit (px) at scale 1; scale s uses s * sigma_px
    tukey: float = 4.0            # Tukey threshold on the residual, in units of sigma
    score_px: float = 2.0         # score: a contour sample is explained by an edge within this distance (px)
    min_interior: int = 30        # interior_score: fewer texture-edge pixels than this -> no interior score
    weight: float = 1.0           # weight of the cue in the joint fit


class EdgeModality(Modality):
    """Silhouette-contour-to-image-edge residuals for :func:`gotrack_cv.optimize.fit`.

    >>> edges = EdgeModality(model, camera)
    >>> edges.set_image(image_bgr)
    >>> edges.prepare(pose, scale=4)     # contour samples at pose, search lines 4 px apart
    >>> fit([edges], pose, model.center, model.diameter)
    """

    def __init__(self, model: ObjectModel, camera: Camera, params: EdgeParams | None = None,
                 renderer: RaycastRenderer | None = None):
        self.model, self.camera = model, camera
        self.params = params or EdgeParams()
        self.weight = self.params.weight
        self.renderer = renderer or RaycastRenderer(model)
        self._albedo: RaycastRenderer | None = None    # unshaded renderer of interior_score, built on first use
        self._grads: dict = {}
        self._image = None
        self._offset = np.zeros(2)         # image px of the gradient images' top-left corner
        self.X = np.zeros((0, 3))          # contour samples, model coordinates
        self.normals = np.zeros((0, 2))    # their outward 2D normals at the prepared pose
        self.scale = 1.0

    # -- image side ---------------------------------------------------------------------------------
    def set_image(self, image_bgr: np.ndarray, roi=None) -> None:
        """Use ``image_bgr`` (validated BGR uint8 of the camera's size) for the next fits; ``roi``
        (x0, y0, x1, y1) limits the gradient images to that box (lookups outside it see no edge)."""
        H, W = image_bgr.shape[:2]
        x0, y0, x1, y1 = (0, 0, W, H) if roi is None else (int(max(0, roi[0])), int(max(0, roi[1])),
                                                              int(min(W, roi[2])), int(min(H, roi[3])))
        if x1 - x0 < 4 or y1 - y0 < 4:
            x0, y0, x1, y1 = 0, 0, W, H
        self._image, self._grads = image_bgr[y0:y1, x0:x1], {}
        self._offset = np.array([x0, y0], np.float64)

    def roi_around(self, pose: np.ndarray, extra_px: float) -> tuple:
        """(x0, y0, x1, y1) image box of the object's bounding sphere at ``pose`` plus ``extra_px``."""
        c = transform_points(pose, self.model.center)[0]
        uv = self.camera.project(c[None])[0]
        r = self.model.radius * self.camera.K[0, 0] / max(c[2], 1e-9) * 1.2 + extra_px
        return uv[0] - r, uv[1] - r, uv[0] + r + 1, uv[1] + r + 1

    def gradients(self, scale: float) -> np.ndarray:
        """(H, W, 2) float32 colour gradient (per pixel the channel with the largest magnitude)
        of the image blurred for ``scale``, normalised so that a step edge of height h peaks at h."""
        key = round(float(scale), 3)
        g = self._grads.get(key)
        if g is None:
            img = self._image.astype(np.float32)
            sigma = max(0.8, 0.6 * scale)
            img = cv2.GaussianBlur(img, (0, 0), sigma)
            norm = np.sqrt(2 * np.pi * (sigma ** 2 + 0.5)) / 8.0   # Sobel /8 = derivative; peak of a blurred step
            gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) * norm
            gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) * norm
            best = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
            g = self._grads[key] = np.concatenate([np.take_along_axis(gx, best, 2),
                                                   np.take_along_axis(gy, best, 2)], axis=2)
        return g

    # -- model side ---------------------------------------------------------------------------------
    def contour(self, pose: np.ndarray, scale: float = 1.0):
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

    def prepare(self, pose: np.ndarray, scale: float) -> int:
        """Contour samples at ``pose`` for search lines ``scale`` px apart; returns their count."""
        self.X, _, self.normals = self.contour(pose, scale)
        self.scale = float(scale)
        return len(self.X)

    # -- correspondence search ------------------------------------------------------------------------
    def search(self, uv: np.ndarray, normals: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (px, along the normal) from each of ``uv`` (N, 2) to the nearest
        qualifying image edge on its search line, and whether one was found (N,) bool."""
        p = self.params
        if not len(uv):
            return np.zeros(0), np.zeros(0, bool)
        g = self.gradients(scale)
        offs = np.arange(-p.search, p.search + 1) * scale                       # (S,)
        q = uv[:, None, :] - self._offset + offs[None, :, None] * normals[:, None, :]   # (N, S, 2)
        s = sample_bilinear(g, q[..., 0].ravel(), q[..., 1].ravel(), cv2.BORDER_CONSTANT).reshape(
            len(uv), len(offs), 2)
        along = np.abs((s * normals[:, None, :]).sum(2))                         # |g . n|
        mag = np.linalg.norm(s, axis=2)
        aligned = along >= np.cos(np.radians(p.orient_deg)) * mag
        strong = along >= np.maximum(p.min_contrast, p.relative_peak * along.max(1, keepdims=True))
        peak = np.ones_like(aligned)
        peak[:, 1:] &= along[:, 1:] >= along[:, :-1]
        peak[:, :-1] &= along[:, :-1] >= along[:, 1:]
        cand = aligned & strong & peak
        found = cand.any(1)
        dist = np.where(cand, np.abs(offs)[None], np.inf)
        k = np.argmin(dist, axis=1)
        # sub-sample position of the peak: parabola through the neighbours
        kk = np.clip(k, 1, len(offs) - 2)
        a, b, c = (along[np.arange(len(uv)), kk + d] for d in (-1, 0, 1))
        den = a - 2 * b + c
        sub = np.where((k == kk) & (np.abs(den) > 1e-9), 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
        return (offs[k] + np.clip(sub, -0.5, 0.5) * scale), found

    def residuals(self, pose: np.ndarray) -> Residuals:
        if not len(self.X) or self._image is None:
            return Residuals.empty()
        p = self.params
        P = transform_points(pose, self.X)
        front = P[:, 2] > 1e-6
        uv = self.camera.project(P)
        n = self.normals
        d, found = self.search(np.nan_to_num(uv), n, self.scale)
        sigma = p.sigma_px * self.scale
        r = np.where(found, -d, 0.0) / sigma                          # n . (uv - edge), edge = uv + d n
        c = pose[:3, :3] @ self.model.center + pose[:3, 3]
        Jp = projection_jacobian(P, c, self.camera.K)                 # (N, 2, 6)
        J = np.einsum("nk,nkj->nj", n, Jp) / sigma
        u = np.clip(np.abs(r) / p.tukey, 0, 1)
        w = np.where(found & front, (1 - u * u) ** 2, 0.0) / max(len(r), 1) * 100.0
        return Residuals(r, J, w)

    def interior_score(self, pose: np.ndarray) -> float | None:
        """Share in [0, 1] of the model's own texture edges (albedo steps at least 3 px inside the
        silhouette) at ``pose`` that the image repeats: an image edge of at least ``min_contrast``
        there whose orientation is within ``orient_deg`` / 2 (either polarity).  Orientation, not
        colour, is compared, so a render-to-photo gap matters little.  None when the model shows
        fewer than ``min_interior`` such edge pixels there (e.g. an untextured CAD model)."""
        p = self.params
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
        g = sample_bilinear(self.gradients(1.0), xx + x0 - self._offset[0], yy + y0 - self._offset[1],
                            cv2.BORDER_CONSTANT)
        t = np.stack([tx[sel], ty[sel]], 1) / tm[sel, None]
        gm = np.linalg.norm(g, axis=1)
        cos = np.abs((g * t).sum(1)) / np.maximum(gm, 1e-6)
        return float(((cos >= np.cos(np.radians(p.orient_deg / 2))) & (gm >= 0.5 * p.min_contrast)).mean())

    def score(self, pose: np.ndarray) -> float:
        """Share in [0, 1] of the silhouette's contour samples at ``pose`` that have an image edge
        within ``score_px`` along their normal (0 when the object is not in view)."""
        _, uv, n = self.contour(pose, 1.0)
        if not len(uv):
            return 0.0
        d, found = self.search(uv, n, 1.0)
        return float((found & (np.abs(d) <= self.params.score_px)).mean())
