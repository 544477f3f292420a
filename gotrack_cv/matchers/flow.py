"""Classical flow matcher: dense flow template -> crop with a classical visibility estimate."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from ..core.flow import create_flow
from ..core.imgops import PREPROCESS, grey, local_ncc, preprocess, texture_map
from .base import Matcher, Matches, Template, make_params
from .shading import PlainParams, ShadingMatcher, ShadingResult

# texture_sigma = 0 switches the texture map off, but the shading part still needs a high-pass
# sigma to tell textured from plain pixels: it then uses the default 2 px.
SHADING_TEXTURE_SIGMA = 2.0


@dataclass
class FlowResult:
    """What :meth:`FlowMatcher.match_detailed` found: ``matches`` (flow and shading parts, with
    the dense ``flow`` / ``visibility`` maps), ``flow_matches`` (the flow part alone) and
    ``shading`` (the shading part's result; None when it is switched off)."""

    matches: Matches
    flow_matches: Matches
    shading: ShadingResult | None = None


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
    Pixels below ``tau_v`` are dropped.  Template pixels without texture carry no appearance
    evidence and are not flow candidates: texture is the local std (``ncc_window``) of the detail
    above a ``texture_sigma`` Gaussian, inside the mask only (:func:`~gotrack_cv.core.imgops.texture_map`;
    smooth shading and the rim do not count), below ``min_std`` grey levels (``texture_sigma=0``:
    plain local std).  Pixels are taken on a ``stride`` grid, at most ``max_matches``.

    ``shading`` (default on; a dict = :class:`ShadingMatcher` options): the untextured part of the
    template is handed to a :class:`ShadingMatcher` (silhouette + shading alignment), which adds
    matches for the untextured pixels and silhouette stretches only, so that poorly textured
    objects converge while textured ones are left to the flow (it does nothing when less than
    ``plain.min_share`` of the object is untextured).  ``shading=False``: flow only.
    docs/METHOD.md, section Matchers.
    """

    name = "flow"

    @dataclass
    class Params:
        flow: object = "dis_medium"  # flow backend: a name in available_flows() or an object with calc()
        preprocess: str = "gradient"  # appearance normalisation before flow, one of imgops.PREPROCESS
        fb_sigma: float = 2.0  # px: forward-backward error scale of the weight
        ncc_window: int = 7  # px: window of the appearance NCC and of the texture map
        min_std: float = 3.0  # grey levels: template pixels with less texture are not flow candidates
        tau_v: float = 0.3  # matches with a lower weight are dropped (the paper's visibility threshold)
        stride: int = 2  # px: grid of template pixels considered
        max_matches: int = 10000  # random subsample above this many matches
        erode: int = 1  # 3 x 3 erosions of the mask before sampling (drops the rim)
        texture_sigma: float = 2.0  # px: high-pass sigma of the texture map (0: plain local std)
        shading: object = True  # untextured pixels to a ShadingMatcher (dict: its options; False: off)
        seed: int = 0  # random generator seed of the subsample

    def __init__(self, params: "FlowMatcher.Params | None" = None, **overrides):
        p = self.params = make_params(self.Params, params, overrides, "flow")
        if p.preprocess not in PREPROCESS:
            raise InvalidInputError(f"preprocess: expected one of {PREPROCESS}, got {p.preprocess!r}")
        self.flow = create_flow(p.flow)
        self.shading = None
        if p.shading:
            plain = PlainParams(max_texture=float(p.min_std),
                                texture_sigma=p.texture_sigma if p.texture_sigma > 0 else SHADING_TEXTURE_SIGMA,
                                texture_window=int(p.ncc_window))
            self.shading = ShadingMatcher(**{"plain": plain, **(p.shading if isinstance(p.shading, dict) else {})})
        self.rng = np.random.default_rng(p.seed)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        return self.match_detailed(template, crop_bgr).matches

    def dense_flow(self, template: Template, crop_bgr: np.ndarray, a: np.ndarray, b: np.ndarray):
        """(forward flow template -> crop, its dense weight) of the preprocessed pair ``a``, ``b``:
        here the backend's flow both ways, weighed by :meth:`consistency`; a subclass may start
        the flow elsewhere and weigh pixels by its own evidence
        (:class:`~gotrack_cv.matchers.gotrack.GoTrackMatcher`)."""
        fwd = self.flow.calc(a, b)
        return fwd, self.consistency(template, crop_bgr, fwd, self.flow.calc(b, a))

    def consistency(self, template: Template, crop_bgr: np.ndarray, fwd: np.ndarray, bwd: np.ndarray) -> np.ndarray:
        """(H, W) weight of the forward flow ``fwd`` given the backward flow ``bwd``: forward-backward
        consistency x NCC of the grey template and the crop pulled back along ``fwd`` (class docstring)."""
        p = self.params
        H, W = template.mask.shape
        gy, gx = np.mgrid[0:H, 0:W].astype(np.float32)
        map_x, map_y = gx + fwd[..., 0], gy + fwd[..., 1]
        bw = cv2.remap(bwd, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        fb = np.linalg.norm(fwd + bw, axis=2)
        cb = cv2.remap(grey(crop_bgr).astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        ncc, _ = local_ncc(grey(template.bgr).astype(np.float32), cb, p.ncc_window)
        return np.exp(-(fb / p.fb_sigma) ** 2) * np.clip(ncc, 0.0, 1.0)

    def match_detailed(self, template: Template, crop_bgr: np.ndarray) -> FlowResult:
        """:meth:`match` with the flow part alone and the shading part's result."""
        p = self.params
        fwd, weight = self.dense_flow(template, crop_bgr, preprocess(template.bgr, p.preprocess),
                                      preprocess(crop_bgr, p.preprocess))
        H, W = template.mask.shape
        gy, gx = np.mgrid[0:H, 0:W].astype(np.float32)
        map_x, map_y = gx + fwd[..., 0], gy + fwd[..., 1]
        ta = grey(template.bgr).astype(np.float32)
        if p.texture_sigma > 0:  # texture = high-pass detail inside the mask (not shading, not the rim)
            std_a = texture_map(ta, template.mask, p.texture_sigma, p.ncc_window)
        else:
            std_a = local_ncc(ta, ta, p.ncc_window)[1]

        mask = template.mask
        if p.erode:
            mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=p.erode) > 0
        grid = np.zeros_like(mask)
        grid[::p.stride, ::p.stride] = True
        v, u = np.nonzero(mask & grid & (std_a >= p.min_std))
        x2, y2, w = map_x[v, u], map_y[v, u], weight[v, u].astype(np.float32)
        keep = (w >= p.tau_v) & (x2 >= 0) & (y2 >= 0) & (x2 <= W - 1) & (y2 <= H - 1)
        vis = np.zeros(mask.shape, np.float32)
        vis[v, u] = np.where(keep, w, 0.0)
        idx = np.flatnonzero(keep)
        n_cand = len(u)
        if len(idx) > p.max_matches:
            n_cand = int(round(n_cand * p.max_matches / len(idx)))  # scaled like the subsample
            idx = self.rng.choice(idx, p.max_matches, replace=False)
        out = Matches(np.c_[u[idx], v[idx]].astype(np.float32), np.c_[x2[idx], y2[idx]], w[idx], n_cand,
                      flow=fwd, visibility=vis)
        if self.shading is None:
            return FlowResult(out, out)
        sr = self.shading.match_detailed(template, crop_bgr)
        return FlowResult(Matches.concat([out, sr.matches]), out, sr)
