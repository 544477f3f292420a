"""Region modality: colour statistics along lines normal to the projected contour
(docs/METHOD.md, section Region modality).

The classical answer to real photographs of objects whose CAD model has no usable appearance,
after RBOT (Tjaden et al., TPAMI 2019), SRT3D (Stoiber et al., IJCV 2022) and ICG (Stoiber et al.,
CVPR 2022): no template has to look like the photo; only the object's colours have to differ from
its surroundings.

At a pose, the model is rendered (mask + depth) in a virtual crop camera whose resolution follows
the object's size; ``n_lines`` points are sampled on the silhouette's outer contour, each with its
3D model point and its 2D outward normal.  Along each normal (a *correspondence line*), pixels are
classified with foreground/background colour histograms; segments of ``scale`` pixels give a
discrete posterior of where the contour lies on the line (smoothed-step likelihood, as in SRT3D).
Its mean and variance become one Gaussian residual per line: ``(n . (u(theta) - c) - mean) / sigma``,
which :func:`gotrack_cv.optimize.fit` combines with any other cue.  Coarse scales give a wide
basin, fine scales precision.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera, as_bgr
from .crop import VirtualCrop, make_crop
from .errors import InvalidInputError
from .geometry import invert, transform_points
from .model import ObjectModel
from .optimize import FitParams, Modality, Residuals, fit, huber_weights, projection_jacobian
from .render import RaycastRenderer

BINS_BITS = 4  # 16 bins per colour channel (ICG's default): 4096-bin joint BGR histograms


@dataclass
class RegionParams:
    """Settings of :class:`RegionModality`."""

    n_lines: int = 200                  # correspondence lines sampled along the contour
    crop_size: int = 192                # px of the virtual crop the contour and lines live in
    margin: float = 1.4                 # crop padding around the bounding sphere (room for the lines)
    function_length: int = 8            # segments in the smoothed-step likelihood window (SRT3D)
    distribution_length: int = 11       # candidate contour positions per line (odd: one at the centre)
    function_amplitude: float = 0.43    # smoothed step: 0.5 +- amplitude far from the contour
    function_slope: float = 0.5         # smoothed step slope, in segments
    band_px: int = 16                   # crop px on each side of the contour that train the histograms
    learning_rate: float = 0.2          # histogram blend per update_histograms() call
    min_sigma_px: float = 0.5           # floor on a line's standard deviation (crop px)
    huber: float = 1.5                  # Huber threshold on a line's residual (in its own sigmas)
    scales: tuple = (6, 4, 2, 1)        # segment lengths (crop px) of refine(), coarse to fine
    iterations_per_scale: int = 2       # Gauss-Newton steps per scale in refine()
    step_rot: float = 1000.0            # refine(): Tikhonov damping per step, rotation (1 / rad^2) ...
    step_trans: float = 2e4             # ... and translation (1 / diameter^2); ICG's regularisation
    score_px: int = 6                   # crop px on each side of the contour that score() compares
    weight: float = 1.0                 # weight of this cue in a joint fit


@dataclass
class _Lines:
    """Correspondence lines prepared at one pose, in the crop camera."""

    crop: VirtualCrop
    X: np.ndarray        # (N, 3) model points on the contour
    c: np.ndarray        # (N, 2) line centres (crop px)
    n: np.ndarray        # (N, 2) outward unit normals (crop px)
    mean: np.ndarray     # (N,) posterior mean of the contour offset along n (crop px)
    sigma: np.ndarray    # (N,) posterior standard deviation (crop px)


class RegionModality(Modality):
    """ICG-style region cue for one object (see the module docstring).

    >>> region = RegionModality(model, camera)
    >>> region.start(image, pose)              # learn colour statistics at a trusted pose
    >>> pose = region.refine(image, pose0)     # or: prepare() + optimize.fit([region, ...])
    >>> region.score(image, pose)              # in [0, 1]: how well inside and outside differ
    """

    Params = RegionParams

    def __init__(self, model: ObjectModel, camera: Camera, params: RegionParams | None = None, renderer=None):
        self.model, self.camera = model, camera
        self.params = p = params or RegionParams()
        if p.n_lines < 8:
            raise InvalidInputError(f"n_lines: expected >= 8, got {p.n_lines}")
        if p.distribution_length % 2 == 0 or p.function_length % 2:
            raise InvalidInputError("distribution_length must be odd and function_length even (so that one "
                                    f"candidate sits on the contour), got {p.distribution_length}, {p.function_length}")
        self.weight = p.weight
        self.renderer = renderer or RaycastRenderer(model)
        self.hist_f = self.hist_b = None
        self.lines: _Lines | None = None
        self._step = 0.5 - p.function_amplitude * np.tanh(
            (np.arange(p.function_length) + 0.5 - p.function_length / 2) / (2 * p.function_slope))

    # -- colour statistics --------------------------------------------------------------------------
    @staticmethod
    def _bins(bgr: np.ndarray) -> np.ndarray:
        q = (bgr >> (8 - BINS_BITS)).astype(np.int32)
        return (q[..., 0] << (2 * BINS_BITS)) | (q[..., 1] << BINS_BITS) | q[..., 2]

    def _geometry(self, image, pose):
        """Crop, its BGR warp, the render's mask and depth there."""
        crop = make_crop(self.model, pose, self.camera, self.params.crop_size, self.params.margin)
        T_c = crop.pose_to_crop(pose)
        r = self.renderer.render(T_c, crop.camera)
        return crop, T_c, crop.warp(image), r.mask, r.depth

    def _band_histograms(self, crop_bgr, mask):
        band = self.params.band_px
        m8 = mask.astype(np.uint8)
        d_in = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
        d_out = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 3)
        bins = self._bins(crop_bgr)
        n = 1 << (3 * BINS_BITS)
        hf = np.bincount(bins[mask & (d_in <= band)], minlength=n).astype(np.float64)
        hb = np.bincount(bins[~mask & (d_out <= band)], minlength=n).astype(np.float64)
        return hf / max(hf.sum(), 1.0), hb / max(hb.sum(), 1.0)

    def start(self, image, pose) -> None:
        """Learn the foreground/background histograms at ``pose`` (replaces any previous ones)."""
        img = as_bgr(image, "image", self.camera)
        crop, _, crop_bgr, mask, _ = self._geometry(img, pose)
        self.hist_f, self.hist_b = self._band_histograms(crop_bgr, mask)

    def update_histograms(self, image, pose) -> None:
        """Blend the statistics at ``pose`` in with ``learning_rate`` (or start them)."""
        if self.hist_f is None:
            return self.start(image, pose)
        img = as_bgr(image, "image", self.camera)
        _, _, crop_bgr, mask, _ = self._geometry(img, pose)
        hf, hb = self._band_histograms(crop_bgr, mask)
        a = self.params.learning_rate
        self.hist_f = (1 - a) * self.hist_f + a * hf
        self.hist_b = (1 - a) * self.hist_b + a * hb

    def _pf(self, crop_bgr, hists=None) -> np.ndarray:
        """Per-pixel foreground probability of the crop (H, W) float32 (learned or given histograms)."""
        hf, hb = hists or (self.hist_f, self.hist_b)
        lut = (hf + 1e-6) / (hf + hb + 2e-6)
        return lut[self._bins(crop_bgr)].astype(np.float32)

    # -- correspondence lines -------------------------------------------------------------------------
    def _contour(self, mask, depth, crop, T_c):
        """Evenly spaced outer-contour points: model points (N, 3), crop px (N, 2), normals (N, 2)."""
        cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not cs:
            return None
        pts = np.concatenate([c[:, 0] for c in cs])
        if len(pts) < 8:
            return None
        pick = pts[np.linspace(0, len(pts) - 1, min(self.params.n_lines, len(pts))).astype(int)]
        soft = cv2.GaussianBlur(mask.astype(np.float32), (7, 7), 1.5)
        gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)[pick[:, 1], pick[:, 0]]
        gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)[pick[:, 1], pick[:, 0]]
        g = np.stack([-gx, -gy], 1)  # outward: down the mask's gradient
        norm = np.linalg.norm(g, axis=1)
        ok = norm > 1e-6
        pick, n = pick[ok], g[ok] / norm[ok, None]
        z = depth[pick[:, 1], pick[:, 0]].astype(np.float64)
        ok = z > 0
        pick, n, z = pick[ok], n[ok], z[ok]
        c = pick + 0.5 * n  # the contour lies half a pixel outside the last object pixel
        X = transform_points(invert(T_c), crop.camera.backproject(c, z))
        return X, c, n

    def _line_samples(self, pf, c, n, offsets):
        """pf at ``c + offsets * n`` (nearest pixel), (N, len(offsets)); NaN outside the crop."""
        H, W = pf.shape
        x = np.rint(c[:, :1] + offsets[None] * n[:, :1]).astype(np.int32)
        y = np.rint(c[:, 1:] + offsets[None] * n[:, 1:]).astype(np.int32)
        inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
        out = pf[np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)]
        return np.where(inside, out, np.nan)

    def prepare(self, image, pose, scale: int = 1) -> int:
        """Correspondence lines at ``pose`` with segments of ``scale`` crop px; returns the number
        of usable lines (0 when the object is out of view).  ``start`` must have run (or it runs
        now, at ``pose``)."""
        p = self.params
        img = as_bgr(image, "image", self.camera)
        self.lines = None
        try:
            crop, T_c, crop_bgr, mask, depth = self._geometry(img, pose)
        except InvalidInputError:
            return 0
        if self.hist_f is None:
            self.hist_f, self.hist_b = self._band_histograms(crop_bgr, mask)
        cont = self._contour(mask, depth, crop, T_c)
        if cont is None:
            return 0
        X, c, n = cont
        F, D = p.function_length, p.distribution_length
        L = F + D - 1
        s = max(int(scale), 1)
        offsets = np.arange(L * s) + 0.5 - L * s / 2
        pf = self._line_samples(self._pf(crop_bgr), c, n, offsets)
        # a line needs its central window in the crop; samples beyond the crop carry no information
        mid = slice((L * s) // 2 - (F * s) // 2, (L * s) // 2 + (F * s) // 2)
        valid = np.isfinite(pf[:, mid]).all(1)
        pf = np.clip(np.nan_to_num(pf[valid], nan=0.5), 1e-4, 1 - 1e-4).reshape(-1, L, s)
        # segment probability from the pixels' log odds (product of independent pixels)
        logit = np.log(pf / (1 - pf)).sum(2)
        seg_f = 1.0 / (1.0 + np.exp(-np.clip(logit, -30, 30)))
        # posterior over the D contour positions: product over the F segments around each
        log_post = np.zeros((len(seg_f), D))
        for o in range(F):
            h = self._step[o]
            sf = seg_f[:, o:o + D]
            log_post += np.log(h * sf + (1 - h) * (1 - sf))
        log_post -= log_post.max(1, keepdims=True)
        post = np.exp(log_post)
        post /= post.sum(1, keepdims=True)
        pos = (np.arange(D) - (D - 1) / 2) * s
        mean = post @ pos
        var = post @ (pos ** 2) - mean ** 2
        sigma = np.sqrt(np.maximum(var, 0) + (p.min_sigma_px * s) ** 2)
        self.lines = _Lines(crop, X[valid], c[valid], n[valid], mean, sigma)
        return len(mean)

    def residuals(self, pose) -> Residuals:
        ln = self.lines
        if ln is None or not len(ln.mean):
            return Residuals.empty()
        T_c = ln.crop.pose_to_crop(pose)
        P = transform_points(T_c, ln.X)
        K = ln.crop.camera.K
        uv = P[:, :2] / np.maximum(P[:, 2:], 1e-9) * K[[0, 1], [0, 1]] + K[:2, 2]
        delta = ((uv - ln.c) * ln.n).sum(1)
        c_v = transform_points(T_c, self.model.center)[0]
        Jp = projection_jacobian(P, c_v, K)                      # d(u, v)/d theta in crop axes
        J = np.einsum("nk,nkj->nj", ln.n, Jp)
        Rv = ln.crop.R
        J = np.concatenate([J[:, :3] @ Rv, J[:, 3:] @ Rv], 1)    # to the original camera's axes
        r = (delta - ln.mean) / ln.sigma
        return Residuals(r, J / ln.sigma[:, None], huber_weights(r, self.params.huber))

    # -- convenience ----------------------------------------------------------------------------------
    def refine(self, image, pose, scales=None, iterations_per_scale: int | None = None,
               fit_params: FitParams | None = None) -> np.ndarray:
        """Multi-scale region-only refinement from ``pose``; returns the new 4x4 pose."""
        p = self.params
        fp = fit_params or FitParams(iterations=iterations_per_scale or p.iterations_per_scale,
                                     step_rot=p.step_rot, step_trans=p.step_trans)
        for s in scales or p.scales:
            if not self.prepare(image, pose, s):
                break
            pose = fit([self], pose, self.model.center, self.model.diameter, fp).pose
        return pose

    def score(self, image, pose) -> float:
        """Mean over contour lines of (foreground probability inside - outside), ``score_px``
        crop px on each side, clipped to [0, 1]: 1 when the silhouette at ``pose`` separates two
        distinct colour populations exactly, ~0 when it cuts through one.  Uses the learned
        histograms, or the statistics at ``pose`` itself when ``start`` has not run."""
        img = as_bgr(image, "image", self.camera)
        try:
            crop, T_c, crop_bgr, mask, depth = self._geometry(img, pose)
        except InvalidInputError:
            return 0.0
        cont = self._contour(mask, depth, crop, T_c)
        if cont is None:
            return 0.0
        hists = None if self.hist_f is not None else self._band_histograms(crop_bgr, mask)
        k = self.params.score_px
        offsets = np.r_[-np.arange(k, 0, -1) + 0.5, np.arange(k) + 0.5]
        pf = self._line_samples(self._pf(crop_bgr, hists), cont[1], cont[2], offsets)
        valid = np.isfinite(pf).all(1)
        if not valid.any():
            return 0.0
        pf = pf[valid]
        contrast = pf[:, :k].mean(1) - pf[:, k:].mean(1)
        return float(np.clip(contrast, 0.0, 1.0).mean() * valid.mean())
