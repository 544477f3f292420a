"""Matchers: template (rendered at the current pose) + image crop -> weighted 2D-2D matches.

A matcher implements METHOD.md section 1 step 3: for template pixels inside the mask it
predicts where the same surface point is in the crop and how likely it is visible there.
All coordinates are pixels of the crop camera (template and crop share it).

Built in: ``"flow"`` (:class:`FlowMatcher`: DIS flow on the textured pixels plus, for the
untextured rest, :class:`ShadingMatcher`'s silhouette + shading alignment), ``"contour"``
(:class:`ContourMatcher`, silhouette edges only), ``"shading"`` (silhouette + shading on all
pixels), ``"flow+contour"`` (flow without the shading part + contour) and ``"combined"``
(:class:`CombinedMatcher`); :mod:`.learned` adds
``"xfeat"``, ``"onnx"`` and ``"xfeat+flow"``.

Plug-in interface: subclass :class:`Matcher` and implement ``match``; register a factory with
:func:`register_matcher` to make it selectable by name.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .camera import sample_bilinear
from .errors import InvalidInputError


@dataclass
class Template:
    """A rendering of the model seen by the crop camera.

    ``bgr`` (H, W, 3) uint8, ``depth`` (H, W) float32 z in model units (0 off the object),
    ``mask`` (H, W) bool, ``camera`` the crop :class:`~gotrack_cv.camera.Camera`,
    ``pose`` the 4x4 model->crop-camera pose it was rendered at.
    """

    bgr: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    camera: object
    pose: np.ndarray


@dataclass
class Matches:
    """``template_xy`` (N, 2) and ``crop_xy`` (N, 2) float32 pixels, ``weights`` (N,) in (0, 1].

    ``n_candidates``: how many template pixels the matcher considered (0 = unknown).  Those it
    rejected count as full-weight outliers in the quality score (see :func:`quality`).
    """

    template_xy: np.ndarray
    crop_xy: np.ndarray
    weights: np.ndarray
    n_candidates: int = 0

    def __len__(self) -> int:
        return int(self.template_xy.shape[0])

    @staticmethod
    def empty() -> "Matches":
        z = np.zeros((0, 2), np.float32)
        return Matches(z, z.copy(), np.zeros(0, np.float32))

    def subset(self, idx) -> "Matches":
        return Matches(self.template_xy[idx], self.crop_xy[idx], self.weights[idx], self.n_candidates)

    @staticmethod
    def concat(parts) -> "Matches":
        parts = [p for p in parts if len(p)]
        if not parts:
            return Matches.empty()
        return Matches(np.concatenate([p.template_xy for p in parts]),
                       np.concatenate([p.crop_xy for p in parts]),
                       np.concatenate([p.weights for p in parts]))


def quality(weights: np.ndarray, inliers: np.ndarray, n_candidates: int = 0) -> float:
    """GoTrack's quality q = inlier weight / total weight, in [0, 1] (METHOD.md step 6).

    Deviation for matchers without a learned visibility prior: template pixels the matcher
    considered but rejected (``n_candidates - len(weights)``) count as outliers of weight 1,
    so a pose supported by a small, scattered set of matches scores low.
    """
    w = np.asarray(weights, np.float64)
    total = w.sum() + max(int(n_candidates) - len(w), 0)
    return float(w[inliers].sum() / total) if total > 0 else 0.0


class Matcher(ABC):
    """Template + crop -> :class:`Matches`."""

    name = "matcher"

    @abstractmethod
    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        """``crop_bgr`` is the (H, W, 3) uint8 image warped into ``template.camera``."""


_MATCHERS: dict[str, Callable[..., Matcher]] = {}


def register_matcher(name: str, factory: Callable[..., Matcher]) -> None:
    """Make ``factory(**kwargs)`` selectable as ``matcher=name``."""
    _MATCHERS[name.lower()] = factory


def available_matchers() -> list[str]:
    return sorted(_MATCHERS)


def create_matcher(spec="flow", **kwargs) -> Matcher:
    """A matcher from a name in :func:`available_matchers` or a :class:`Matcher` instance."""
    if isinstance(spec, Matcher):
        return spec
    if not isinstance(spec, str) or spec.lower() not in _MATCHERS:
        raise InvalidInputError(f"matcher: unknown matcher {spec!r}; available: {available_matchers()}")
    return _MATCHERS[spec.lower()](**kwargs)


# --------------------------------------------------------------------------------------------
# Classical flow matcher
# --------------------------------------------------------------------------------------------
PREPROCESS = ("gray", "clahe", "lcn", "gradient")


def preprocess(bgr: np.ndarray, mode: str, mask: np.ndarray | None = None) -> np.ndarray:
    """Reduce the rendered-vs-real appearance gap before flow; returns (H, W) uint8.

    ``gray``: plain grayscale. ``clahe``: contrast-limited histogram equalisation.
    ``lcn``: local contrast normalisation (subtract a Gaussian local mean, divide by the local
    standard deviation, sigma 5 px) which removes smooth lighting differences.
    ``gradient``: Sobel gradient magnitude.  ``mask`` (template only): statistics of the
    global normalisation are taken inside it.
    """
    import cv2

    g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
    if mode == "gray":
        return g
    if mode == "clahe":
        return _CLAHE.apply(g)
    f = g.astype(np.float32)
    if mode == "lcn":
        mu = cv2.GaussianBlur(f, (0, 0), 5.0)
        sd = np.sqrt(np.maximum(cv2.GaussianBlur((f - mu) ** 2, (0, 0), 5.0), 1.0))
        return np.clip((f - mu) / (sd + 4.0) * 48.0 + 128.0, 0, 255).astype(np.uint8)
    if mode == "gradient":
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
        return np.clip(cv2.magnitude(gx, gy) * 0.5, 0, 255).astype(np.uint8)
    raise InvalidInputError(f"preprocess: expected one of {PREPROCESS}, got {mode!r}")


def _make_clahe():
    import cv2

    return cv2.createCLAHE(clipLimit=2.0, tileGridSize=(4, 4))


_CLAHE = _make_clahe()


class FlowMatcher(Matcher):
    """Dense flow from the template to the crop, with a classical visibility estimate.

    For each template pixel ``u`` in the mask, ``f = flow(u)`` gives the match ``u + f``.  Its
    weight (our stand-in for the paper's learned visibility) multiplies
      * forward-backward consistency: ``exp(-(|f(u) + b(u + f(u))| / fb_sigma)^2)`` with the
        backward flow ``b`` (crop -> template), and
      * appearance agreement: normalised cross-correlation over ``ncc_window`` px between the
        grey template and the crop warped back along the flow, clipped to [0, 1]; it is
        invariant to gain and offset, so lighting differences do not hurt, and it rejects
        flow hallucinated over a blank or unrelated image.
    Pixels below ``tau_v`` (METHOD.md step 3: 0.3) are dropped.  Template pixels without
    texture carry no appearance evidence and are not flow candidates: texture is the local std
    (``ncc_window``) of the detail above a ``texture_sigma`` Gaussian, inside the mask only
    (:func:`texture_map`; smooth shading and the rim do not count), below ``min_std`` grey
    levels (``texture_sigma=0``: plain local std, as before).  Pixels are taken on a ``stride``
    grid, at most ``max_matches``.

    ``shading`` (default on; a dict = :class:`ShadingMatcher` kwargs): the untextured part of the
    template is handed to a :class:`ShadingMatcher` (silhouette + shading alignment), which adds
    matches for the untextured pixels and silhouette stretches only, so that poorly textured
    objects converge while textured ones are left to the flow (it does nothing when less than
    ``min_plain_share`` of the object is untextured).  ``shading=False``: flow only.
    """

    name = "flow"

    def __init__(self, flow="dis_medium", preprocess: str = "gradient", fb_sigma: float = 2.0,
                 ncc_window: int = 7, min_std: float = 3.0, tau_v: float = 0.3, stride: int = 2,
                 max_matches: int = 10000, erode: int = 1, texture_sigma: float = 2.0, shading=True,
                 seed: int = 0):
        from .flow import create_flow

        if preprocess not in PREPROCESS:
            raise InvalidInputError(f"preprocess: expected one of {PREPROCESS}, got {preprocess!r}")
        self.flow = create_flow(flow)
        self.mode, self.fb_sigma, self.tau_v = preprocess, float(fb_sigma), float(tau_v)
        self.ncc_window, self.min_std = int(ncc_window), float(min_std)
        self.stride, self.max_matches, self.erode = int(stride), int(max_matches), int(erode)
        self.texture_sigma = float(texture_sigma)
        self.shading = None
        if shading:
            kw = dict(max_texture=self.min_std, texture_sigma=self.texture_sigma if self.texture_sigma > 0 else 2.0,
                      texture_window=self.ncc_window)
            kw.update(shading if isinstance(shading, dict) else {})
            self.shading = ShadingMatcher(**kw)
        self.rng = np.random.default_rng(seed)
        self.last_flow = None  # (H, W, 2) template -> crop, for visualisation
        self.last_visibility = None  # (H, W) float32 weights

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        import cv2

        a = preprocess(template.bgr, self.mode)
        b = preprocess(crop_bgr, self.mode)
        fwd = self.flow.calc(a, b)
        bwd = self.flow.calc(b, a)
        H, W = template.mask.shape
        gy, gx = np.mgrid[0:H, 0:W].astype(np.float32)
        map_x, map_y = gx + fwd[..., 0], gy + fwd[..., 1]
        # forward-backward error, dense
        bw = cv2.remap(bwd, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        fb = np.linalg.norm(fwd + bw, axis=2)
        # NCC between the grey template and the crop pulled back along the flow
        ta = cv2.cvtColor(template.bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
        cb = cv2.remap(cv2.cvtColor(crop_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32), map_x, map_y,
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ncc, std_a = local_ncc(ta, cb, self.ncc_window)
        weight = np.exp(-(fb / self.fb_sigma) ** 2) * np.clip(ncc, 0.0, 1.0)
        if self.texture_sigma > 0:  # texture = high-pass detail inside the mask (not shading, not the rim)
            std_a = texture_map(ta, template.mask, self.texture_sigma, self.ncc_window)

        mask = template.mask
        if self.erode:
            mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=self.erode) > 0
        grid = np.zeros_like(mask)
        grid[::self.stride, ::self.stride] = True
        v, u = np.nonzero(mask & grid & (std_a >= self.min_std))
        x2, y2, w = map_x[v, u], map_y[v, u], weight[v, u].astype(np.float32)
        keep = (w >= self.tau_v) & (x2 >= 0) & (y2 >= 0) & (x2 <= W - 1) & (y2 <= H - 1)
        vis = np.zeros(mask.shape, np.float32)
        vis[v, u] = np.where(keep, w, 0.0)
        self.last_flow, self.last_visibility = fwd, vis
        idx = np.flatnonzero(keep)
        n_cand = len(u)
        if len(idx) > self.max_matches:
            n_cand = int(round(n_cand * self.max_matches / len(idx)))  # scaled like the subsample
            idx = self.rng.choice(idx, self.max_matches, replace=False)
        out = Matches(np.c_[u[idx], v[idx]].astype(np.float32), np.c_[x2[idx], y2[idx]], w[idx], n_cand)
        if self.shading is None:
            return out
        sm = self.shading.match(template, crop_bgr)
        both = Matches.concat([out, sm])
        both.n_candidates = n_cand + max(sm.n_candidates, len(sm))
        return both


def texture_map(grey: np.ndarray, mask: np.ndarray, sigma: float = 2.0, win: int = 7) -> np.ndarray:
    """Local texture strength (grey levels): the std over ``win`` x ``win`` windows of the detail
    above a Gaussian of ``sigma`` px, both taken over ``mask`` pixels only, so that smooth shading
    and the silhouette against the background do not count as texture."""
    import cv2

    m = mask.astype(np.float32)
    a = grey.astype(np.float32) * m
    low = cv2.GaussianBlur(a, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma), 1e-6)
    hp = (a - low) * m
    k = (win, win)
    cnt = np.maximum(cv2.blur(m, k), 1e-6)
    mu = cv2.blur(hp, k) / cnt
    return np.sqrt(np.maximum(cv2.blur(hp * hp, k) / cnt - mu * mu, 0.0))


def local_ncc(a: np.ndarray, b: np.ndarray, win: int):
    """Normalised cross-correlation of two float images over ``win`` x ``win`` windows
    (box filters), and the local std of ``a``.  A small floor keeps flat regions at ~0."""
    import cv2

    k = (win, win)
    ma, mb = cv2.blur(a, k), cv2.blur(b, k)
    va = np.maximum(cv2.blur(a * a, k) - ma * ma, 0.0)
    vb = np.maximum(cv2.blur(b * b, k) - mb * mb, 0.0)
    cov = cv2.blur(a * b, k) - ma * mb
    return cov / np.sqrt((va + 4.0) * (vb + 4.0)), np.sqrt(va)


register_matcher("flow", lambda **kw: FlowMatcher(**kw))


# --------------------------------------------------------------------------------------------
# Silhouette (contour) matcher
# --------------------------------------------------------------------------------------------
class ContourMatcher(Matcher):
    """Silhouette edges: template contour points -> the image edge found along their normal.

    The classical signal for poorly textured objects (RAPID / SRT3D style): every ``step`` px
    along the template's mask boundary (points just inside the mask, so the template depth is
    valid) the outward normal is taken from the gradient of the blurred mask, and the crop is
    searched along +-``search_px`` px of that normal for edges of the colour image (Di Zenzo:
    the per-channel gradient projected on the normal, root of the sum of squares, so an edge
    between equally bright but differently coloured regions counts).  Candidates are local
    maxima with a response of at least ``min_edge`` grey levels / px and ``rel_strong`` times the
    strongest one on the line; with ``region`` they must also separate object-like colour inside
    from background-like colour outside (:meth:`foreground_probability`, means over
    ``region_window`` px either side differing by ``min_region``).  ``select="nearest"``: the
    candidate nearest the template edge (RAPID); ``"score"``: strength x region contrast x a
    Gaussian prior of ``prior * search_px`` on the distance.  Sub-pixel by a parabola.  The
    template's own edge position is found with the same detector on the mask, so the detector's
    offset cancels.  Match: template point -> template point + (d_crop - d_template) * normal.

    Weight = ``weight`` x saturation(response / ``edge_sat``) x region contrast / ``region_sat``
    (capped at 1) x uniqueness: 1 while the strongest other peak (> 2 px away) is below
    ``ambiguity[0]`` times the chosen one, falling to 0 at ``ambiguity[1]`` times (an edge beside
    a stronger one is not trusted).  Contour points without an edge (or next to the crop border)
    are rejected candidates: ``n_candidates`` is the number of contour points sampled, so a
    silhouette that is not in the image scores low.  About 1.5 ms at 224 x 224.
    """

    name = "contour"

    def __init__(self, step: int = 3, search_px: int = 12, sigma: float = 1.0, mask_sigma: float = 2.0,
                 min_edge: float = 4.0, rel_strong: float = 0.1, edge_sat: float = 12.0,
                 ambiguity=(0.5, 1.5), weight: float = 1.0, colour: bool = True, min_length: int = 12,
                 region: bool = True, region_margin: int = 4, region_band: int = 16, region_window: int = 4,
                 min_region: float = 0.1, region_sat: float = 0.4, select: str = "nearest", prior: float = 0.5,
                 tau_v: float = 0.0):
        if step < 1 or search_px < 1:
            raise InvalidInputError(f"contour: step and search_px must be >= 1, got {step}, {search_px}")
        self.region, self.region_margin, self.region_band = bool(region), int(region_margin), int(region_band)
        self.region_window, self.min_region, self.region_sat = int(region_window), float(min_region), float(region_sat)
        if select not in ("score", "nearest"):
            raise InvalidInputError(f"contour: select must be 'score' or 'nearest', got {select!r}")
        self.select, self.prior = select, float(prior)
        self.step, self.search_px = int(step), int(search_px)
        self.sigma, self.mask_sigma = float(sigma), float(mask_sigma)
        self.min_edge, self.rel_strong, self.edge_sat = float(min_edge), float(rel_strong), float(edge_sat)
        self.ambiguity = (float(ambiguity[0]), float(ambiguity[1]))
        self.weight, self.colour = float(weight), bool(colour)
        self.min_length, self.tau_v = int(min_length), float(tau_v)
        self.last_points = None  # (N, 2) sampled template contour points
        self.last_normals = None  # (N, 2) outward unit normals
        self.last_kept = None  # (N,) bool: which of them gave a match (in order)
        self.last_foreground = None  # (H, W) float32 P(object | colour) of the crop (region model)

    # -- pieces, public for tests and visualisation ----------------------------------------------
    def contour_points(self, mask: np.ndarray):
        """(N, 2) float32 contour pixels (inside ``mask``) every ``step`` px, and (N, 2) outward
        unit normals."""
        import cv2

        m = np.ascontiguousarray(mask, np.uint8)
        H, W = m.shape
        cs, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cs = [c[::self.step, 0] for c in cs if len(c) >= self.min_length]
        if not cs:
            z = np.zeros((0, 2), np.float32)
            return z, z.copy()
        p = np.concatenate(cs).astype(np.float32)
        self._mask_grads = self._gradients(m * np.uint8(255), self.mask_sigma)
        g = sample_bilinear(self._mask_grads, p[:, 0], p[:, 1])
        nrm = np.linalg.norm(g, axis=1)
        keep = (nrm > 1e-3) & (p[:, 0] >= 2) & (p[:, 1] >= 2) & (p[:, 0] <= W - 3) & (p[:, 1] <= H - 3)
        return p[keep], (-g[keep] / nrm[keep, None]).astype(np.float32)

    def foreground_probability(self, crop_bgr: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(H, W) float32 P(object | colour): colour histograms (8 levels per channel; grey: 32)
        of the crop inside the template mask (``region_margin`` px in) against a band outside it
        (``region_margin`` to ``region_margin + region_band`` px out), region-based tracking style."""
        import cv2

        m8 = np.ascontiguousarray(mask, np.uint8)
        d_in = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
        d_out = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 3)
        inner = d_in > self.region_margin
        band = (d_out > self.region_margin) & (d_out <= self.region_margin + self.region_band)
        if crop_bgr.ndim == 3:
            c = (crop_bgr >> 5).astype(np.int32)
            q = (c[..., 0] << 6) | (c[..., 1] << 3) | c[..., 2]
            bins = 512
        else:
            q, bins = (crop_bgr >> 3).astype(np.int32), 32
        hf = np.bincount(q[inner], minlength=bins).astype(np.float32)
        hb = np.bincount(q[band], minlength=bins).astype(np.float32)
        pf = (hf + 0.5) / (hf.sum() + 0.5 * bins)
        pb = (hb + 0.5) / (hb.sum() + 0.5 * bins)
        return (pf / (pf + pb))[q].astype(np.float32)

    @staticmethod
    def _gradients(img: np.ndarray, sigma: float) -> np.ndarray:
        """(H, W, 2C) int16: 8 x d/dx and 8 x d/dy (Sobel) of the blurred uint8 image's channels."""
        import cv2

        f = cv2.GaussianBlur(img, (0, 0), sigma) if sigma > 0 else img
        return cv2.merge([*cv2.split(cv2.Sobel(f, cv2.CV_16S, 1, 0, ksize=3)),
                          *cv2.split(cv2.Sobel(f, cv2.CV_16S, 0, 1, ksize=3))])

    def _profiles(self, grads, p, n, offsets):
        """Edge response |grad . n| (grey levels / px; colour: root sum of squares over the
        channels) at p + d * n, (N, len(offsets))."""
        N, K = len(p), len(offsets)
        q = p[:, None, :] + offsets[None, :, None] * n[:, None, :]
        s = sample_bilinear(grads, q[..., 0].ravel(), q[..., 1].ravel()).reshape(N, K, -1) * 0.125
        c = s.shape[2] // 2
        proj = s[..., :c] * n[:, None, 0:1] + s[..., c:] * n[:, None, 1:2]
        return np.sqrt((proj * proj).sum(axis=2)) if c > 1 else np.abs(proj[..., 0])

    @staticmethod
    def _subpixel(e, k):
        """Parabola vertex offset around index ``k`` of each row of ``e`` (in [-0.5, 0.5])."""
        K = e.shape[1]
        r = np.arange(len(e))
        k0 = np.clip(k, 1, K - 2)
        a, b, c = e[r, k0 - 1], e[r, k0], e[r, k0 + 1]
        den = a - 2 * b + c
        off = np.where(den < -1e-6, 0.5 * (a - c) / np.where(den < -1e-6, den, -1.0), 0.0)
        return np.clip(off, -0.5, 0.5) + (k0 - k)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        p, n = self.contour_points(template.mask)
        self.last_points, self.last_normals, self.last_kept = p, n, np.zeros(len(p), bool)
        if not len(p):
            return Matches.empty()
        S = self.search_px
        # template edge position along the normal: the same (symmetric) detector on the mask, so
        # that the detector's own offset cancels
        offs_t = np.arange(-2, 3, dtype=np.float32)
        et = self._profiles(self._mask_grads, p, n, offs_t)
        kt = np.argmax(et, axis=1)
        d_t = offs_t[kt] + self._subpixel(et, kt)
        # crop edges along the normal
        img = crop_bgr if (self.colour and crop_bgr.ndim == 3) else _grey(crop_bgr)
        offs = np.arange(-S, S + 1, dtype=np.float32)
        e = self._profiles(self._gradients(img, self.sigma), p, n, offs)
        peak = np.zeros_like(e, bool)
        peak[:, 1:-1] = (e[:, 1:-1] >= e[:, :-2]) & (e[:, 1:-1] > e[:, 2:])
        emax = np.where(peak, e, 0.0).max(axis=1)
        strong = peak & (e >= np.maximum(self.min_edge, self.rel_strong * emax)[:, None])
        rscore = None
        if self.region:  # the edge must separate object-like colour (inside) from background
            fg = self.foreground_probability(crop_bgr, template.mask)
            self.last_foreground = fg
            q = p[:, None, :] + offs[None, :, None] * n[:, None, :]
            pf = sample_bilinear(fg, q[..., 0].ravel(), q[..., 1].ravel()).reshape(len(p), len(offs))
            rw = self.region_window
            pp = np.pad(pf, ((0, 0), (rw, rw + 1)), mode="edge")
            cs = np.concatenate([np.zeros((len(p), 1), np.float32), np.cumsum(pp, axis=1)], axis=1)
            k_ = np.arange(len(offs))
            inside = (cs[:, k_ + rw] - cs[:, k_]) / rw
            outside = (cs[:, k_ + 2 * rw + 1] - cs[:, k_ + rw + 1]) / rw
            rscore = inside - outside
            strong &= rscore >= self.min_region
        dist = np.abs(offs[None, :] - d_t[:, None])
        if self.select == "nearest":  # RAPID: the strong edge nearest the template's
            cost = np.where(strong, dist, np.inf)
        else:  # strength x region contrast x a Gaussian prior on the distance
            sc = e * (np.clip(rscore / self.region_sat, 0.0, 1.0) if rscore is not None else 1.0)
            cost = np.where(strong, -sc * np.exp(-0.5 * (dist / (self.prior * S)) ** 2), np.inf)
        k = np.argmin(cost, axis=1)
        found = np.isfinite(cost[np.arange(len(k)), k])
        s = e[np.arange(len(k)), k]
        # uniqueness: the strongest other peak (more than 2 px away) against the chosen one
        far = np.abs(offs[None, :] - offs[k][:, None]) > 2
        other = np.where(peak & far & (e >= self.min_edge), e, 0.0).max(axis=1)
        ratio = other / np.maximum(s, 1e-6)
        lo, hi = self.ambiguity
        w = np.minimum(s / self.edge_sat, 1.0) * np.clip((hi - ratio) / (hi - lo), 0.0, 1.0)
        if rscore is not None:
            w = w * np.clip(rscore[np.arange(len(k)), k] / self.region_sat, 0.0, 1.0)
        w = (self.weight * w).astype(np.float32)
        d = offs[k] + self._subpixel(e, k) - d_t
        keep = found & (w > self.tau_v) & (w > 0)
        self.last_kept = keep
        return Matches(p[keep], (p[keep] + d[keep, None] * n[keep]).astype(np.float32), w[keep], len(p))


def _grey(bgr):
    import cv2

    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr


# --------------------------------------------------------------------------------------------
# Silhouette + shading: direct alignment for poorly textured objects
# --------------------------------------------------------------------------------------------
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
    coarse to fine over ``blur`` (Gaussian sigmas of the crop; at each level only pixels more
    than ``erode`` + 2 sigma px inside the mask take part, so the blurred background does not
    bias the fit), with Huber weights.  Normals come from the template depth.

    The fitted motion moves every template pixel more than ``erode`` px inside the mask
    (``stride`` grid) to its match.  Its weight is the local normalised cross-correlation
    (``ncc_window`` px, inside the mask) between the relit template and the crop pulled back
    along that motion, times ``exp(-(residual / sigma_grey)^2)``; pixels where the relit template
    is flat (std < ``min_std``) carry no evidence and are not candidates, so a blank image scores
    low.  These dense matches are derived from the fit, not measured, so their PnP inlier ratio
    would confirm nothing: the matcher emits them only for the best ``support`` share of the
    kept pixels, where ``support`` is the silhouette's confirmation of the fitted motion (contour
    inlier weight within ``support_px`` over all contour candidates, as in :func:`quality`), so
    that q follows the silhouette (``use_support=False``: emit all).  The contour matches are
    returned too; ``n_candidates`` sums both.

    ``max_texture`` (set by :class:`FlowMatcher`): only template pixels and contour points whose
    :func:`texture_map` is below it are emitted (textured ones are the flow's), and nothing is
    done when fewer than ``min_plain`` / ``min_plain_share`` of the grid pixels are untextured.
    ``self.last`` holds the fit: ``R``, ``t`` (x -> R (x - c) + c + t, crop camera frame),
    ``light`` (a, kx, ky, kz), ``support``, ``candidates``.
    """

    name = "shading"

    def __init__(self, stride: int = 3, erode: int = 2, blur=(3.0, 1.0), iterations: int = 4,
                 contour: dict | None = None, contour_weight: float = 10.0, sigma_px: float = 1.0,
                 ncc_window: int = 11, min_std: float = 1.0, sigma_grey: float = 12.0,
                 tau_v: float = 0.3, max_motion_px: float = 40.0, weight: float = 1.0,
                 support_px: float = 1.0, use_support: bool = True, max_texture: float | None = None,
                 texture_sigma: float = 2.0, texture_window: int = 7, min_plain: int = 30,
                 min_plain_share: float = 0.1, max_matches: int = 4000, seed: int = 0):
        self.stride, self.erode, self.iterations = int(stride), int(erode), int(iterations)
        self.blur = tuple(float(b) for b in np.atleast_1d(blur))
        if not self.blur or self.iterations < 1:
            raise InvalidInputError(f"shading: need at least one blur level and iteration, got {blur}, {iterations}")
        self.contour = ContourMatcher(**(contour or {}))
        self.contour_weight, self.sigma_px = float(contour_weight), float(sigma_px)
        self.ncc_window, self.min_std, self.sigma_grey = int(ncc_window), float(min_std), float(sigma_grey)
        self.tau_v, self.max_motion_px, self.weight = float(tau_v), float(max_motion_px), float(weight)
        self.support_px, self.use_support = float(support_px), bool(use_support)
        self.max_texture = None if max_texture is None else float(max_texture)
        self.texture_sigma, self.texture_window = float(texture_sigma), int(texture_window)
        self.min_plain, self.min_plain_share = int(min_plain), float(min_plain_share)
        self.max_matches = int(max_matches)
        self.rng = np.random.default_rng(seed)
        self.last = None  # dict: R, t (rotation about centroid c, then translation), light, support...

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        import cv2

        self.last = None
        if template.camera is None or template.depth is None:
            return Matches.empty()  # needs the template's depth and camera
        H, W = template.mask.shape
        m8 = np.ascontiguousarray(template.mask, np.uint8)
        dist = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
        st = self.stride
        dg = dist[::st, ::st]  # everything below lives on the stride grid
        gyi, gxi = np.nonzero(dg > self.erode)
        ys, xs = gyi * st, gxi * st
        tex = None
        if self.max_texture is not None:  # textured pixels and contour stretches are left to flow
            tex = texture_map(cv2.cvtColor(template.bgr, cv2.COLOR_BGR2GRAY), template.mask, self.texture_sigma,
                              self.texture_window)
            n_plain = int((tex[ys, xs] < self.max_texture).sum())
            if n_plain < max(self.min_plain, self.min_plain_share * len(ys)):
                return Matches.empty()  # (almost) fully textured: the flow has it
        cm = self.contour.match(template, crop_bgr)
        emitted = cm
        if tex is not None:
            pts = self.contour.last_points.astype(int)
            plain = tex[pts[:, 1], pts[:, 0]] < self.max_texture
            emitted = cm.subset(plain[self.contour.last_kept])
            emitted.n_candidates = int(plain.sum())
        if len(gyi) < 20:
            return emitted
        K = np.asarray(template.camera.K, np.float64)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        # surface points and normals (camera frame) at the grid pixels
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
        tg = cv2.cvtColor(template.bgr, cv2.COLOR_BGR2GRAY)[ys, xs].astype(np.float64)
        B = np.c_[np.ones(len(N)), N]
        ct = np.linalg.lstsq(B, tg, rcond=None)[0]
        rho = tg / np.maximum(B @ ct, 1.0)
        # contour correspondences (point-to-line terms)
        if len(cm):
            ci = np.round(cm.template_xy).astype(int)
            Xc = Xmap[ci[:, 1], ci[:, 0]].astype(np.float64)
            nc = self.contour.last_normals[self.contour.last_kept].astype(np.float64)
            ec = cm.crop_xy.astype(np.float64)
            wc = cm.weights.astype(np.float64) * self.contour_weight / self.sigma_px ** 2
        grey = cv2.cvtColor(crop_bgr, cv2.COLOR_BGR2GRAY) if crop_bgr.ndim == 3 else crop_bgr
        grey = grey.astype(np.float32)
        dpts = dg[gyi, gxi]
        c0 = X.mean(0)
        R, t, light = np.eye(3), np.zeros(3), None
        for sigma in self.blur:
            sel = dpts > self.erode + 2.0 * sigma
            if sel.sum() < 50:
                sel = np.ones(len(dpts), bool)
            Xs, Ns, rs = X[sel], N[sel], rho[sel]
            img = cv2.GaussianBlur(grey, (0, 0), sigma) if sigma > 0 else grey
            stack = cv2.merge([img, cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125),
                               cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)])
            if light is None:  # linear light fit at the current pose
                y = sample_bilinear(img, xs[sel], ys[sel])[:, 0].astype(np.float64)
                light = np.linalg.lstsq(B[sel] * rs[:, None], y, rcond=None)[0]
            for _ in range(self.iterations):
                c = c0 + t
                Xp = (Xs - c0) @ R.T + c
                if not (Xp[:, 2] > 1e-9).all():
                    return emitted
                Np = Ns @ R.T
                iz = 1.0 / Xp[:, 2]
                px, py = fx * Xp[:, 0] * iz + cx, fy * Xp[:, 1] * iz + cy
                smp = sample_bilinear(stack, px, py).astype(np.float64)
                kn = Np @ light[1:]
                lit = (kn > 0).astype(np.float64)
                r = smp[:, 0] - rs * (light[0] + lit * kn)
                sc = max(1.4826 * np.median(np.abs(r)), 1.0)
                wr = 1.0 / np.maximum(1.0, np.abs(r) / (1.5 * sc)) / sc ** 2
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
                Hm, g = Jw.T @ J, Jw.T @ r
                if len(cm):
                    Xq = (Xc - c0) @ R.T + c
                    if not (Xq[:, 2] > 1e-9).all():
                        return emitted
                    jz = 1.0 / Xq[:, 2]
                    rc = _line_residual(Xq, nc, ec, fx, fy, cx, cy)
                    Gc = np.stack([nc[:, 0] * fx * jz, nc[:, 1] * fy * jz,
                                   -(nc[:, 0] * fx * Xq[:, 0] + nc[:, 1] * fy * Xq[:, 1]) * jz * jz], axis=1)
                    Jc = np.concatenate([_cross(Xq - c, Gc), Gc], axis=1)
                    wcr = wc / np.maximum(1.0, np.abs(rc) / (2.0 * self.sigma_px))
                    Jcw = Jc * wcr[:, None]
                    Hm[:6, :6] += Jcw.T @ Jc
                    g[:6] += Jcw.T @ rc
                Hm += np.diag(np.diag(Hm)) * 1e-3 + np.eye(10) * 1e-9 * np.trace(Hm)
                try:
                    d = -np.linalg.solve(Hm, g)
                except np.linalg.LinAlgError:
                    return emitted
                if not np.isfinite(d).all():
                    return emitted
                R = cv2.Rodrigues(d[:3])[0] @ R
                t = t + d[3:6]
                light = light + d[6:]
                if np.abs(d[:3]).max() < 2e-5 and np.abs(d[3:6]).max() < 2e-5 * abs(c[2]):
                    break
        # the fitted motion moves every grid pixel; weight it by the local photometric agreement
        Xa = (X - c0) @ R.T + c0 + t
        x2 = (fx * Xa[:, 0] / Xa[:, 2] + cx).astype(np.float32)
        y2 = (fy * Xa[:, 1] / Xa[:, 2] + cy).astype(np.float32)
        shape = dg.shape
        relit = np.zeros(shape, np.float32)
        relit[gyi, gxi] = rho * (light[0] + np.maximum((N @ R.T) @ light[1:], 0.0))
        pulled = np.zeros(shape, np.float32)
        pulled[gyi, gxi] = sample_bilinear(img if self.blur[-1] == 1.0 else cv2.GaussianBlur(grey, (0, 0), 1.0),
                                           x2, y2)[:, 0]
        inner = np.zeros(shape, np.float32)
        inner[gyi, gxi] = 1.0
        win = max(3, int(round(self.ncc_window / st)) | 1)
        ncc, std = _masked_ncc(relit, pulled, inner, win)
        wg = np.clip(ncc, 0.0, 1.0) * np.exp(-(np.abs(pulled - relit) / self.sigma_grey) ** 2)
        u, v = xs, ys
        cand = std[gyi, gxi] >= self.min_std
        if tex is not None:
            cand &= tex[ys, xs] < self.max_texture
        w = (wg[gyi, gxi] * self.weight).astype(np.float32)
        inside = (x2 >= 0) & (y2 >= 0) & (x2 <= W - 1) & (y2 <= H - 1)
        keep = cand & (w >= self.tau_v * self.weight) & inside & (np.hypot(x2 - u, y2 - v) <= self.max_motion_px)
        n_cand = int(cand.sum())
        # silhouette support of the fitted motion: contour inlier weight over all contour candidates
        support = 1.0
        if self.contour.last_points is not None and len(self.contour.last_points):
            if len(cm):
                rc = _line_residual((Xc - c0) @ R.T + c0 + t, nc, ec, fx, fy, cx, cy)
                support = quality(cm.weights, np.abs(rc) < self.support_px, cm.n_candidates)
            else:
                support = 0.0
        self.last = dict(R=R, t=t, c=c0, light=light, candidates=n_cand, support=support)
        # the dense matches are derived from the fit, not measured: emit them for the best
        # `support` share of the kept pixels only, so that q follows the silhouette's confirmation
        idx = np.flatnonzero(keep)
        if self.use_support and len(idx):
            idx = idx[np.argsort(-w[idx], kind="stable")[:int(round(support * len(idx)))]]
        if len(idx) > self.max_matches:
            n_cand = int(round(n_cand * self.max_matches / len(idx)))
            idx = self.rng.choice(idx, self.max_matches, replace=False)
        sm = Matches(np.c_[u[idx], v[idx]].astype(np.float32), np.c_[x2[idx], y2[idx]].astype(np.float32),
                     w[idx], n_cand)
        out = Matches.concat([sm, emitted])
        out.n_candidates = n_cand + max(emitted.n_candidates, len(emitted))
        return out


def _line_residual(X, normals, edges, fx, fy, cx, cy):
    """Signed distance along ``normals`` from the projections of camera-frame points ``X`` to
    the image ``edges`` (point-to-line residuals of the contour terms)."""
    return (normals[:, 0] * (fx * X[:, 0] / X[:, 2] + cx - edges[:, 0])
            + normals[:, 1] * (fy * X[:, 1] / X[:, 2] + cy - edges[:, 1]))


def _cross(a, b):
    """Row-wise cross product of (N, 3) arrays (cheaper than np.cross for small N)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _masked_ncc(a: np.ndarray, b: np.ndarray, m: np.ndarray, win: int, eps: float = 1.0):
    """Local NCC of ``a`` and ``b`` over the pixels of ``m`` (float 0/1) in ``win`` windows, and
    the local std of ``a`` there."""
    import cv2

    k = (win, win)
    cnt = np.maximum(cv2.blur(m, k), 1e-6)
    ma, mb = cv2.blur(a * m, k) / cnt, cv2.blur(b * m, k) / cnt
    va = np.maximum(cv2.blur(a * a * m, k) / cnt - ma * ma, 0.0)
    vb = np.maximum(cv2.blur(b * b * m, k) / cnt - mb * mb, 0.0)
    cov = cv2.blur(a * b * m, k) / cnt - ma * mb
    return cov / np.sqrt((va + eps) * (vb + eps)), np.sqrt(va)


class CombinedMatcher(Matcher):
    """Concatenated matches of several matchers, e.g. dense flow (texture) + contour (silhouette),
    or XFeat (large errors) + flow (precision).

    ``matchers``: names (resolved now with :func:`create_matcher`) or Matcher instances;
    ``kwargs[name]`` is the kwargs dict for the matcher called ``name``.
    ``n_candidates`` of the result: sum over the parts of max(n_candidates, matches).
    """

    def __init__(self, matchers=("xfeat", "flow"), **kwargs):
        names = [m.lower() for m in matchers if isinstance(m, str)]
        if set(kwargs) - set(names):
            raise InvalidInputError(f"matcher kwargs {sorted(set(kwargs) - set(names))} name no matcher in {names}")
        self.matchers = [create_matcher(m, **kwargs.get(m.lower(), {})) if isinstance(m, str) else create_matcher(m)
                         for m in matchers]
        self.name = "+".join(m.name for m in self.matchers)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        parts = [m.match(template, crop_bgr) for m in self.matchers]
        out = Matches.concat(parts)
        out.n_candidates = sum(max(p.n_candidates, len(p)) for p in parts)
        return out


register_matcher("contour", lambda **kw: ContourMatcher(**kw))
register_matcher("shading", lambda **kw: ShadingMatcher(**kw))
register_matcher("combined", CombinedMatcher)


def _flow_plus_contour(**kw):
    """Plain flow (``shading=False`` unless ``flow={...}`` says otherwise) + silhouette edges."""
    kw["flow"] = {"shading": False, **kw.get("flow", {})}
    return CombinedMatcher(("flow", "contour"), **kw)


register_matcher("flow+contour", _flow_plus_contour)
