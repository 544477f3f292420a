"""Silhouette + shading: direct alignment for poorly textured objects."""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from ..core.imgops import grey, masked_ncc, sample_bilinear, texture_map
from .base import Matcher, Matches, Template, make_params, quality
from .contour import SOBEL3_SCALE, ContourMatcher, ContourResult

# fewer grid pixels than this inside the mask: no dense fit, only the contour matches.
MIN_GRID_POINTS = 20
# a blur level uses only pixels deep enough inside the mask; with fewer than this it uses all.
MIN_LEVEL_POINTS = 50
# robust scale: 1.4826 x median |r| estimates sigma for Gaussian residuals; never below 1 grey level.
MAD_TO_SIGMA, MIN_SCALE = 1.4826, 1.0
# Huber thresholds in scales: photometric residuals 1.5 sigma, contour residuals 2 sigma_px.
HUBER_PHOTO, HUBER_CONTOUR = 1.5, 2.0
# Levenberg damping (relative to the Hessian diagonal) and a tiny ridge (relative to its trace).
LM_DAMPING, RIDGE = 1e-3, 1e-9
# converged when the rotation step is below 2e-5 rad and the translation step below 2e-5 x depth.
STEP_TOL = 2e-5
# the dense matches are weighted on a crop blurred by 1 px (render anti-aliasing vs camera blur).
WEIGHT_BLUR = 1.0


@dataclass
class Motion:
    """A small rigid motion of the template surface in the crop camera frame, and the light.

    x -> R (x - c) + c + t; ``light`` (a, kx, ky, kz): ambient + clamped Lambert with direction
    and strength k.
    """

    R: np.ndarray
    t: np.ndarray
    c: np.ndarray
    light: np.ndarray

    def apply(self, X: np.ndarray) -> np.ndarray:
        return (X - self.c) @ self.R.T + self.c + self.t


@dataclass
class ShadingResult:
    """What :meth:`ShadingMatcher.match_detailed` found.

    ``matches``; ``motion`` the fitted :class:`Motion` (None when no fit was made: no depth or
    camera, a fully textured template, too few pixels, or the solver failed); ``support`` the
    silhouette's confirmation of the motion in [0, 1]; ``candidates`` dense candidate pixels;
    ``contour`` the :class:`~gotrack_cv.matchers.contour.ContourResult` it used.
    """

    matches: Matches
    motion: Motion | None = None
    support: float = 0.0
    candidates: int = 0
    contour: ContourResult | None = None


@dataclass
class _Surface:
    """Template surface samples on the stride grid (camera frame): pixels ``xs``, ``ys`` (grid
    indices ``gyi``, ``gxi``, distance inside the mask ``depth_in``), points ``X``, normals ``N``,
    albedo proxy ``rho``, the shading basis ``B`` = [1, N] and the dense point map ``Xmap``."""

    xs: np.ndarray
    ys: np.ndarray
    gyi: np.ndarray
    gxi: np.ndarray
    depth_in: np.ndarray
    X: np.ndarray
    N: np.ndarray
    rho: np.ndarray
    B: np.ndarray
    Xmap: np.ndarray


@dataclass
class _ContourTerms:
    """Point-to-line terms: camera-frame points ``X``, image normals ``n``, image edges ``e``,
    weights ``w`` (already divided by sigma_px^2)."""

    X: np.ndarray
    n: np.ndarray
    e: np.ndarray
    w: np.ndarray


@dataclass
class PlainParams:
    """Which template pixels the shading matcher takes (the untextured ones; textured pixels and
    contour stretches are the flow's): texture map = local std of a high-pass of the template grey."""

    max_texture: float | None = None  # grey levels: only pixels with less texture take part (None: all, no texture map)
    texture_sigma: float = 2.0  # px: high-pass sigma of the texture map
    texture_window: int = 7  # px: window of the texture map
    min_count: int = 30  # fewer untextured grid pixels than this: do nothing
    min_share: float = 0.1  # ... or than this share of the grid pixels


class ShadingMatcher(Matcher):
    """Silhouette + shading alignment: the matcher for poorly textured objects.

    Flow assumes brightness constancy, but shading is not attached to the surface: a 5 degree
    rotation under an off-axis light changes a point's brightness about as much as moving it by
    several pixels, so flow on shading (or on its gradients) points the wrong way.  This matcher
    instead fits, by Gauss-Newton, one small rigid motion of the template's surface (6 DoF,
    camera frame, about the object's centroid) together with the scene light (ambient + clamped
    Lambert, direction and strength free) so that
      * the relit template ``albedo(u) * (a + max(0, k . R n(u)))`` matches the grey crop at
        the moved pixels (``albedo`` = template grey / a linear shading fit of the template, so
        texture is kept and a uniformly coloured object has constant albedo), and
      * the template's contour points land on the image edges found by :class:`ContourMatcher`
        (point-to-line, ``sigma_px``, relative weight ``contour_weight``),
    coarse to fine over ``blur`` (at each level only pixels more than ``erode`` + 2 sigma px
    inside the mask take part, so the blurred background does not bias the fit), with Huber
    weights.  Normals come from the template depth.

    The fitted motion moves every template pixel more than ``erode`` px inside the mask
    (``stride`` grid) to its match.  Its weight is the local normalised cross-correlation
    (inside the mask) between the relit template and the crop pulled back along that motion,
    times ``exp(-(residual / sigma_grey)^2)``; pixels where the relit template is flat carry no
    evidence and are not candidates, so a blank image scores low.  These dense matches are
    derived from the fit, not measured, so their PnP inlier ratio would confirm nothing: the
    matcher emits them only for the best ``support`` share of the kept pixels, where ``support``
    is the silhouette's confirmation of the fitted motion (contour inlier weight within
    ``support_px`` over all contour candidates, as in :func:`quality`), so that q follows the
    silhouette.  The contour matches are returned too; ``n_candidates`` sums both.

    ``plain.max_texture`` (set by :class:`~gotrack_cv.matchers.flow.FlowMatcher`): only template pixels
    and contour points whose texture map is below it are emitted (textured ones are the flow's),
    and nothing is done when too few grid pixels are untextured.  docs/METHOD.md, section Matchers.
    """

    name = "shading"

    @dataclass
    class Params:
        stride: int = 3  # px: grid of template pixels fitted and matched
        erode: int = 2  # px: only pixels further inside the mask than this take part
        blur: tuple = (3.0, 1.0)  # px: Gaussian sigmas of the crop, coarse to fine
        iterations: int = 4  # Gauss-Newton iterations per blur level (at most)
        contour: dict | None = None  # ContourMatcher.Params overrides for the silhouette part
        contour_weight: float = 10.0  # weight of a contour term relative to a photometric one
        sigma_px: float = 1.0  # px: scale of the contour point-to-line residuals
        ncc_window: int = 11  # px: window of the NCC weighting the dense matches
        min_std: float = 1.0  # grey levels: flatter relit template windows are not candidates
        sigma_grey: float = 12.0  # grey levels: residual scale of the weight exp(-(r/sigma_grey)^2)
        tau_v: float = 0.3  # dense matches below tau_v x weight are dropped
        max_motion_px: float = 40.0  # px: dense matches moved further than this are dropped
        weight: float = 1.0  # overall weight of the dense matches
        support_px: float = 1.0  # px: contour residual below which a contour match confirms the motion
        use_support: bool = True  # emit only the best `support` share of the dense matches
        plain: PlainParams = field(default_factory=PlainParams)  # which pixels are untextured enough for it (set by FlowMatcher)
        max_matches: int = 4000  # random subsample of the dense matches above this
        seed: int = 0  # random generator seed of the subsample

    def __init__(self, params: "ShadingMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "shading")
        self.blur = tuple(float(b) for b in np.atleast_1d(p.blur))
        if not self.blur or p.iterations < 1:
            raise InvalidInputError(f"shading: need at least one blur level and iteration, got {p.blur}, "
                                    f"{p.iterations}")
        self.contour = ContourMatcher(**(p.contour or {}))
        self.rng = np.random.default_rng(p.seed)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        return self.match_detailed(template, crop_bgr).matches

    def match_detailed(self, template: Template, crop_bgr: np.ndarray) -> ShadingResult:
        """:meth:`match` with the fitted motion, its silhouette support and the contour result."""
        p = self.params
        if template.camera is None or template.depth is None:
            return ShadingResult(Matches.empty())  # needs the template's depth and camera
        dist = cv2.distanceTransform(np.ascontiguousarray(template.mask, np.uint8), cv2.DIST_L2, 3)
        dg = dist[::p.stride, ::p.stride]  # everything below lives on the stride grid
        gyi, gxi = np.nonzero(dg > p.erode)
        ys, xs = gyi * p.stride, gxi * p.stride
        tex = None
        pl = p.plain
        if pl.max_texture is not None:  # textured pixels and contour stretches are left to flow
            tex = texture_map(grey(template.bgr), template.mask, pl.texture_sigma, pl.texture_window)
            n_plain = int((tex[ys, xs] < pl.max_texture).sum())
            if n_plain < max(pl.min_count, pl.min_share * len(ys)):
                return ShadingResult(Matches.empty())  # (almost) fully textured: the flow has it
        cr = self.contour.match_detailed(template, crop_bgr)
        cm = emitted = cr.matches
        if tex is not None:
            pts = cr.points.astype(int)
            plain = tex[pts[:, 1], pts[:, 0]] < pl.max_texture
            emitted = cm.subset(plain[cr.kept])
            emitted.n_candidates = int(plain.sum())
        if len(gyi) < MIN_GRID_POINTS:
            return ShadingResult(emitted, contour=cr)
        K = np.asarray(template.camera.K, np.float64)
        surf = self._surface(template, xs, ys, gyi, gxi, dg[gyi, gxi])
        terms = self._contour_terms(cr, surf.Xmap) if len(cm) else None
        crop_grey = grey(crop_bgr).astype(np.float32)
        fit = self._fit(surf, terms, crop_grey, K)
        if fit is None:
            return ShadingResult(emitted, contour=cr)
        motion, last_img = fit
        pulled_img = last_img if self.blur[-1] == WEIGHT_BLUR else cv2.GaussianBlur(crop_grey, (0, 0), WEIGHT_BLUR)
        support = 1.0
        if len(cr.points):
            support = self._support(motion, terms, cm, K) if terms is not None else 0.0
        dense, n_cand = self._dense_matches(surf, motion, K, pulled_img, dg.shape, tex, template.mask.shape, support)
        out = Matches.concat([dense, emitted])
        out.n_candidates = n_cand + max(emitted.n_candidates, len(emitted))
        return ShadingResult(out, motion, support, n_cand, cr)

    # -- pieces of match_detailed -----------------------------------------------------------------
    @staticmethod
    def _surface(template, xs, ys, gyi, gxi, depth_in) -> _Surface:
        """Surface points, normals (from the depth, facing the camera) and albedo at the grid pixels."""
        K = np.asarray(template.camera.K, np.float64)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        H, W = template.mask.shape
        z = template.depth.astype(np.float32)
        gy, gx = np.mgrid[0:H, 0:W].astype(np.float32)
        Xmap = cv2.merge([(gx - np.float32(cx)) / np.float32(fx) * z, (gy - np.float32(cy)) / np.float32(fy) * z, z])
        du = cv2.Sobel(Xmap, cv2.CV_32F, 1, 0, ksize=3)[ys, xs].astype(np.float64)
        dv = cv2.Sobel(Xmap, cv2.CV_32F, 0, 1, ksize=3)[ys, xs].astype(np.float64)
        X = Xmap[ys, xs].astype(np.float64)
        N = _cross(du, dv)
        N /= np.linalg.norm(N, axis=1, keepdims=True) + 1e-12
        N *= -np.sign((N * X).sum(1) + 1e-12)[:, None]
        # albedo proxy: template grey over its own (linear in the normal) shading fit
        tg = grey(template.bgr)[ys, xs].astype(np.float64)
        B = np.c_[np.ones(len(N)), N]
        ct = np.linalg.lstsq(B, tg, rcond=None)[0]
        rho = tg / np.maximum(B @ ct, 1.0)
        return _Surface(xs, ys, gyi, gxi, depth_in, X, N, rho, B, Xmap)

    def _contour_terms(self, cr: ContourResult, Xmap) -> _ContourTerms:
        cm = cr.matches
        ci = np.round(cm.template_xy).astype(int)
        X = Xmap[ci[:, 1], ci[:, 0]].astype(np.float64)
        w = cm.weights.astype(np.float64) * self.params.contour_weight / self.params.sigma_px ** 2
        return _ContourTerms(X, cr.normals[cr.kept].astype(np.float64), cm.crop_xy.astype(np.float64), w)

    def _fit(self, s: _Surface, terms: _ContourTerms | None, crop_grey, K):
        """Gauss-Newton over the blur levels -> (Motion, the last blurred crop), None on failure."""
        c0 = s.X.mean(0)
        R, t, light, img = np.eye(3), np.zeros(3), None, crop_grey
        for sigma in self.blur:
            sel = s.depth_in > self.params.erode + 2.0 * sigma
            if sel.sum() < MIN_LEVEL_POINTS:
                sel = np.ones(len(s.depth_in), bool)
            img = cv2.GaussianBlur(crop_grey, (0, 0), sigma) if sigma > 0 else crop_grey
            stack = cv2.merge([img, cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=SOBEL3_SCALE),
                               cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=SOBEL3_SCALE)])
            if light is None:  # linear light fit at the current pose
                y = sample_bilinear(img, s.xs[sel], s.ys[sel])[:, 0].astype(np.float64)
                light = np.linalg.lstsq(s.B[sel] * s.rho[sel][:, None], y, rcond=None)[0]
            for _ in range(self.params.iterations):
                c = c0 + t
                eq = _photometric_equations(s.X[sel], s.N[sel], s.rho[sel], R, c0, c, light, stack, K)
                if eq is None:
                    return None
                Hm, g = eq
                if terms is not None:
                    ceq = self._contour_equations(terms, R, c0, c, K)
                    if ceq is None:
                        return None
                    Hm[:6, :6] += ceq[0]
                    g[:6] += ceq[1]
                Hm += np.diag(np.diag(Hm)) * LM_DAMPING + np.eye(10) * RIDGE * np.trace(Hm)
                try:
                    d = -np.linalg.solve(Hm, g)
                except np.linalg.LinAlgError:
                    return None
                if not np.isfinite(d).all():
                    return None
                R = cv2.Rodrigues(d[:3])[0] @ R
                t = t + d[3:6]
                light = light + d[6:]
                if np.abs(d[:3]).max() < STEP_TOL and np.abs(d[3:6]).max() < STEP_TOL * abs(c[2]):
                    break
        return Motion(R, t, c0, light), img

    def _contour_equations(self, terms: _ContourTerms, R, c0, c, K):
        """Normal equations (6 x 6, 6) of the point-to-line contour terms; None behind the camera."""
        fx, fy = K[0, 0], K[1, 1]
        Xq = (terms.X - c0) @ R.T + c
        if not (Xq[:, 2] > 1e-9).all():
            return None
        jz = 1.0 / Xq[:, 2]
        nc = terms.n
        rc = _line_residual(Xq, nc, terms.e, K)
        Gc = np.stack([nc[:, 0] * fx * jz, nc[:, 1] * fy * jz,
                       -(nc[:, 0] * fx * Xq[:, 0] + nc[:, 1] * fy * Xq[:, 1]) * jz * jz], axis=1)
        Jc = np.concatenate([_cross(Xq - c, Gc), Gc], axis=1)
        wcr = terms.w / np.maximum(1.0, np.abs(rc) / (HUBER_CONTOUR * self.params.sigma_px))
        Jcw = Jc * wcr[:, None]
        return Jcw.T @ Jc, Jcw.T @ rc

    def _support(self, motion: Motion, terms: _ContourTerms, cm: Matches, K) -> float:
        """Silhouette support of the motion: contour inlier weight over all contour candidates."""
        rc = _line_residual(motion.apply(terms.X), terms.n, terms.e, K)
        return quality(cm.weights, np.abs(rc) < self.params.support_px, cm.n_candidates)

    def _dense_matches(self, s: _Surface, motion: Motion, K, pulled_img, shape, tex, hw, support):
        """The motion applied to every grid pixel, weighted by the local photometric agreement;
        -> (Matches, number of candidates)."""
        p = self.params
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        H, W = hw
        gyi, gxi = s.gyi, s.gxi
        Xa = motion.apply(s.X)
        x2 = (fx * Xa[:, 0] / Xa[:, 2] + cx).astype(np.float32)
        y2 = (fy * Xa[:, 1] / Xa[:, 2] + cy).astype(np.float32)
        relit = np.zeros(shape, np.float32)
        relit[gyi, gxi] = s.rho * (motion.light[0] + np.maximum((s.N @ motion.R.T) @ motion.light[1:], 0.0))
        pulled = np.zeros(shape, np.float32)
        pulled[gyi, gxi] = sample_bilinear(pulled_img, x2, y2)[:, 0]
        inner = np.zeros(shape, np.float32)
        inner[gyi, gxi] = 1.0
        win = max(3, int(round(p.ncc_window / p.stride)) | 1)
        ncc, std = masked_ncc(relit, pulled, inner, win)
        wg = np.clip(ncc, 0.0, 1.0) * np.exp(-(np.abs(pulled - relit) / p.sigma_grey) ** 2)
        u, v = s.xs, s.ys
        cand = std[gyi, gxi] >= p.min_std
        if tex is not None:
            cand &= tex[s.ys, s.xs] < p.plain.max_texture
        w = (wg[gyi, gxi] * p.weight).astype(np.float32)
        inside = (x2 >= 0) & (y2 >= 0) & (x2 <= W - 1) & (y2 <= H - 1)
        keep = cand & (w >= p.tau_v * p.weight) & inside & (np.hypot(x2 - u, y2 - v) <= p.max_motion_px)
        n_cand = int(cand.sum())
        # the dense matches are derived from the fit, not measured: emit them for the best
        # `support` share of the kept pixels only, so that q follows the silhouette's confirmation
        idx = np.flatnonzero(keep)
        if p.use_support and len(idx):
            idx = idx[np.argsort(-w[idx], kind="stable")[:int(round(support * len(idx)))]]
        if len(idx) > p.max_matches:
            n_cand = int(round(n_cand * p.max_matches / len(idx)))
            idx = self.rng.choice(idx, p.max_matches, replace=False)
        m = Matches(np.c_[u[idx], v[idx]].astype(np.float32), np.c_[x2[idx], y2[idx]].astype(np.float32),
                    w[idx], n_cand)
        return m, n_cand


def _photometric_equations(Xs, Ns, rs, R, c0, c, light, stack, K):
    """Huber-weighted normal equations (10 x 10, 10) of the relit-template-vs-crop residuals in
    (rotation, translation, light); None when a point falls behind the camera."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    Xp = (Xs - c0) @ R.T + c
    if not (Xp[:, 2] > 1e-9).all():
        return None
    Np = Ns @ R.T
    iz = 1.0 / Xp[:, 2]
    px, py = fx * Xp[:, 0] * iz + cx, fy * Xp[:, 1] * iz + cy
    smp = sample_bilinear(stack, px, py).astype(np.float64)
    kn = Np @ light[1:]
    lit = (kn > 0).astype(np.float64)
    r = smp[:, 0] - rs * (light[0] + lit * kn)
    sc = max(MAD_TO_SIGMA * np.median(np.abs(r)), MIN_SCALE)
    wr = 1.0 / np.maximum(1.0, np.abs(r) / (HUBER_PHOTO * sc)) / sc ** 2
    # d(pixel)/d(point) rows, then image gradient times them: G = dI/dX
    G = np.stack([smp[:, 1] * fx * iz, smp[:, 2] * fy * iz,
                  -(smp[:, 1] * fx * Xp[:, 0] + smp[:, 2] * fy * Xp[:, 1]) * iz * iz], axis=1)
    J = np.empty((len(r), 10))
    kx, ky, kz = light[1:]
    n_x_k = Np @ np.array([[0, -kz, ky], [kz, 0, -kx], [-ky, kx, 0]])  # rows: n x k
    J[:, :3] = _cross(Xp - c, G) - (rs * lit)[:, None] * n_x_k
    J[:, 3:6] = G
    J[:, 6] = -rs
    J[:, 7:] = -(rs * lit)[:, None] * Np
    Jw = J * wr[:, None]
    return Jw.T @ J, Jw.T @ r


def _line_residual(X, normals, edges, K):
    """Signed distance along ``normals`` from the projections of camera-frame points ``X`` to
    the image ``edges`` (point-to-line residuals of the contour terms)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return (normals[:, 0] * (fx * X[:, 0] / X[:, 2] + cx - edges[:, 0])
            + normals[:, 1] * (fy * X[:, 1] / X[:, 2] + cy - edges[:, 1]))


def _cross(a, b):
    """Row-wise cross product of (N, 3) arrays (cheaper than np.cross for small N)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
