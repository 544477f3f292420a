"""Silhouette (contour) matcher: template contour points -> the image edge along their normal."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from ..core.imgops import grey, sample_bilinear
from .base import Matcher, Matches, Template, make_params

# ksize-3 Sobel sums 8 x the gradient: x 1/8 gives grey levels / px.
SOBEL3_SCALE = 0.125
# the template edge is searched within +-2 px of the contour point (it lies on the mask boundary).
TEMPLATE_OFFSETS = np.arange(-2, 3, dtype=np.float32)
# uniqueness: peaks more than 2 px from the chosen one are "other" edges (closer ones are its flanks).
OTHER_PEAK_PX = 2
# colour region model: 3 bits per BGR channel (512 bins); grey images: 5 bits (32 bins);
# +0.5 per bin (Laplace smoothing) so unseen colours get P = 0.5.
COLOUR_SHIFT, GREY_SHIFT, HIST_PRIOR = 5, 3, 0.5


@dataclass
class ContourResult:
    """What :meth:`ContourMatcher.match_detailed` found.

    ``matches``; ``points`` (N, 2) sampled template contour points, ``normals`` (N, 2) their
    outward unit normals, ``kept`` (N,) bool which of them gave a match (in order, so
    ``normals[kept]`` belong to ``matches``), ``foreground`` (H, W) float32 P(object | colour)
    of the crop (None without the region model).
    """

    matches: Matches
    points: np.ndarray
    normals: np.ndarray
    kept: np.ndarray
    foreground: np.ndarray | None = None


class ContourMatcher(Matcher):
    """Silhouette edges: template contour points -> the image edge found along their normal.

    The classical signal for poorly textured objects (RAPID / SRT3D style): every ``step`` px
    along the template's mask boundary (points just inside the mask, so the template depth is
    valid) the outward normal is taken from the gradient of the blurred mask, and the crop is
    searched along +-``search_px`` px of that normal for edges of the colour image (Di Zenzo:
    the per-channel gradient projected on the normal, root of the sum of squares, so an edge
    between equally bright but differently coloured regions counts).  Candidates are local
    maxima that are strong enough and, with ``region``, separate object-like colour inside from
    background-like colour outside (:meth:`foreground_probability`).  ``select="nearest"``: the
    candidate nearest the template edge (RAPID); ``"score"``: strength x region contrast x a
    Gaussian prior on the distance.  Sub-pixel by a parabola.  The template's own edge position
    is found with the same detector on the mask, so the detector's offset cancels.  Match:
    template point -> template point + (d_crop - d_template) * normal.

    Weight = ``weight`` x saturation(response / ``edge_sat``) x region contrast / ``region_sat``
    (capped at 1) x uniqueness (an edge beside a stronger one is not trusted).  Contour points
    without an edge (or next to the crop border) are rejected candidates: ``n_candidates`` is the
    number of contour points sampled, so a silhouette that is not in the image scores low.  About
    1.5 ms at 224 x 224.  docs/METHOD.md, section Matchers.
    """

    name = "contour"

    @dataclass
    class Params:
        step: int = 3  # px between sampled contour points
        search_px: int = 12  # px searched either side of the contour along its normal
        sigma: float = 1.0  # px: Gaussian blur of the crop before its gradients
        mask_sigma: float = 2.0  # px: Gaussian blur of the mask for the normals and the template edge
        min_edge: float = 4.0  # grey levels / px: weakest edge response that is a candidate
        rel_strong: float = 0.1  # a candidate is at least this share of the line's strongest peak
        edge_sat: float = 12.0  # grey levels / px: response at which the strength factor saturates at 1
        ambiguity: tuple = (0.5, 1.5)  # other/chosen peak ratio: uniqueness 1 below [0], 0 above [1]
        weight: float = 1.0  # overall weight of the contour matches (relative to other matchers)
        colour: bool = True  # edges of the colour image (Di Zenzo) instead of the grey one
        min_length: int = 12  # px: shorter contours (specks of the mask) are ignored
        region: bool = True  # edges must separate object-like from background-like colour
        region_margin: int = 4  # px: inner region / outer band start this far from the template contour
        region_band: int = 16  # px: width of the background band outside the contour
        region_window: int = 4  # px: foreground means are taken over this many px either side of an edge
        min_region: float = 0.1  # minimum foreground-probability difference inside - outside
        region_sat: float = 0.4  # region contrast at which the region factor saturates at 1
        select: str = "nearest"  # "nearest" (RAPID) or "score" (strength x contrast x distance prior)
        prior: float = 0.5  # "score": sigma of the distance prior as a share of search_px
        tau_v: float = 0.0  # matches with weight <= tau_v are dropped

    def __init__(self, params: "ContourMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "contour")
        if p.step < 1 or p.search_px < 1:
            raise InvalidInputError(f"contour: step and search_px must be >= 1, got {p.step}, {p.search_px}")
        if p.select not in ("score", "nearest"):
            raise InvalidInputError(f"contour: select must be 'score' or 'nearest', got {p.select!r}")

    # -- pieces, public for tests and visualisation ----------------------------------------------
    def contour_points(self, mask: np.ndarray):
        """(N, 2) float32 contour pixels (inside ``mask``) every ``step`` px, and (N, 2) outward
        unit normals."""
        p, n, _ = self._contour(mask)
        return p, n

    def _contour(self, mask):
        """Contour points, outward normals and the mask's gradients (for the template edge)."""
        m = np.ascontiguousarray(mask, np.uint8)
        H, W = m.shape
        cs, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cs = [c[::self.params.step, 0] for c in cs if len(c) >= self.params.min_length]
        if not cs:
            z = np.zeros((0, 2), np.float32)
            return z, z.copy(), None
        p = np.concatenate(cs).astype(np.float32)
        grads = self._gradients(m * np.uint8(255), self.params.mask_sigma)
        g = sample_bilinear(grads, p[:, 0], p[:, 1])
        nrm = np.linalg.norm(g, axis=1)
        keep = (nrm > 1e-3) & (p[:, 0] >= 2) & (p[:, 1] >= 2) & (p[:, 0] <= W - 3) & (p[:, 1] <= H - 3)
        return p[keep], (-g[keep] / nrm[keep, None]).astype(np.float32), grads

    def foreground_probability(self, crop_bgr: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(H, W) float32 P(object | colour): colour histograms (8 levels per channel; grey: 32)
        of the crop inside the template mask (``region_margin`` px in) against a band outside it
        (``region_margin`` to ``region_margin + region_band`` px out), region-based tracking style."""
        p = self.params
        m8 = np.ascontiguousarray(mask, np.uint8)
        d_in = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
        d_out = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 3)
        inner = d_in > p.region_margin
        band = (d_out > p.region_margin) & (d_out <= p.region_margin + p.region_band)
        if crop_bgr.ndim == 3:
            c = (crop_bgr >> COLOUR_SHIFT).astype(np.int32)
            q = (c[..., 0] << 6) | (c[..., 1] << 3) | c[..., 2]
            bins = 512
        else:
            q, bins = (crop_bgr >> GREY_SHIFT).astype(np.int32), 32
        hf = np.bincount(q[inner], minlength=bins).astype(np.float32)
        hb = np.bincount(q[band], minlength=bins).astype(np.float32)
        pf = (hf + HIST_PRIOR) / (hf.sum() + HIST_PRIOR * bins)
        pb = (hb + HIST_PRIOR) / (hb.sum() + HIST_PRIOR * bins)
        return (pf / (pf + pb))[q].astype(np.float32)

    @staticmethod
    def _gradients(img: np.ndarray, sigma: float) -> np.ndarray:
        """(H, W, 2C) int16: 8 x d/dx and 8 x d/dy (Sobel) of the blurred uint8 image's channels."""
        f = cv2.GaussianBlur(img, (0, 0), sigma) if sigma > 0 else img
        return cv2.merge([*cv2.split(cv2.Sobel(f, cv2.CV_16S, 1, 0, ksize=3)),
                          *cv2.split(cv2.Sobel(f, cv2.CV_16S, 0, 1, ksize=3))])

    @staticmethod
    def _profiles(grads, p, n, offsets):
        """Edge response |grad . n| (grey levels / px; colour: root sum of squares over the
        channels) at p + d * n, (N, len(offsets))."""
        N, K = len(p), len(offsets)
        q = p[:, None, :] + offsets[None, :, None] * n[:, None, :]
        s = sample_bilinear(grads, q[..., 0].ravel(), q[..., 1].ravel()).reshape(N, K, -1) * SOBEL3_SCALE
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

    def _region_score(self, fg, p, n, offs):
        """Foreground-probability contrast inside - outside of each candidate edge, (N, K)."""
        q = p[:, None, :] + offs[None, :, None] * n[:, None, :]
        pf = sample_bilinear(fg, q[..., 0].ravel(), q[..., 1].ravel()).reshape(len(p), len(offs))
        rw = self.params.region_window
        pp = np.pad(pf, ((0, 0), (rw, rw + 1)), mode="edge")
        cs = np.concatenate([np.zeros((len(p), 1), np.float32), np.cumsum(pp, axis=1)], axis=1)
        k_ = np.arange(len(offs))
        inside = (cs[:, k_ + rw] - cs[:, k_]) / rw
        outside = (cs[:, k_ + 2 * rw + 1] - cs[:, k_ + rw + 1]) / rw
        return inside - outside

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        return self.match_detailed(template, crop_bgr).matches

    def match_detailed(self, template: Template, crop_bgr: np.ndarray) -> ContourResult:
        """:meth:`match` with the contour points, normals and region model it used."""
        P = self.params
        p, n, mask_grads = self._contour(template.mask)
        if not len(p):
            return ContourResult(Matches.empty(), p, n, np.zeros(0, bool))
        S = P.search_px
        # template edge position along the normal: the same (symmetric) detector on the mask, so
        # that the detector's own offset cancels
        et = self._profiles(mask_grads, p, n, TEMPLATE_OFFSETS)
        kt = np.argmax(et, axis=1)
        d_t = TEMPLATE_OFFSETS[kt] + self._subpixel(et, kt)
        # crop edges along the normal
        img = crop_bgr if (P.colour and crop_bgr.ndim == 3) else grey(crop_bgr)
        offs = np.arange(-S, S + 1, dtype=np.float32)
        e = self._profiles(self._gradients(img, P.sigma), p, n, offs)
        peak = np.zeros_like(e, bool)
        peak[:, 1:-1] = (e[:, 1:-1] >= e[:, :-2]) & (e[:, 1:-1] > e[:, 2:])
        emax = np.where(peak, e, 0.0).max(axis=1)
        strong = peak & (e >= np.maximum(P.min_edge, P.rel_strong * emax)[:, None])
        rscore = fg = None
        if P.region:  # the edge must separate object-like colour (inside) from background
            fg = self.foreground_probability(crop_bgr, template.mask)
            rscore = self._region_score(fg, p, n, offs)
            strong &= rscore >= P.min_region
        dist = np.abs(offs[None, :] - d_t[:, None])
        if P.select == "nearest":  # RAPID: the strong edge nearest the template's
            cost = np.where(strong, dist, np.inf)
        else:  # strength x region contrast x a Gaussian prior on the distance
            sc = e * (np.clip(rscore / P.region_sat, 0.0, 1.0) if rscore is not None else 1.0)
            cost = np.where(strong, -sc * np.exp(-0.5 * (dist / (P.prior * S)) ** 2), np.inf)
        k = np.argmin(cost, axis=1)
        rows = np.arange(len(k))
        found = np.isfinite(cost[rows, k])
        s = e[rows, k]
        # uniqueness: the strongest other peak against the chosen one
        far = np.abs(offs[None, :] - offs[k][:, None]) > OTHER_PEAK_PX
        other = np.where(peak & far & (e >= P.min_edge), e, 0.0).max(axis=1)
        ratio = other / np.maximum(s, 1e-6)
        lo, hi = P.ambiguity
        w = np.minimum(s / P.edge_sat, 1.0) * np.clip((hi - ratio) / (hi - lo), 0.0, 1.0)
        if rscore is not None:
            w = w * np.clip(rscore[rows, k] / P.region_sat, 0.0, 1.0)
        w = (P.weight * w).astype(np.float32)
        d = offs[k] + self._subpixel(e, k) - d_t
        keep = found & (w > P.tau_v) & (w > 0)
        m = Matches(p[keep], (p[keep] + d[keep, None] * n[keep]).astype(np.float32), w[keep], len(p))
        return ContourResult(m, p, n, keep, fg)
