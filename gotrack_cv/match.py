"""Matchers: template (rendered at the current pose) + image crop -> weighted 2D-2D matches.

A matcher implements METHOD.md section 1 step 3: for template pixels inside the mask it
predicts where the same surface point is in the crop and how likely it is visible there.
All coordinates are pixels of the crop camera (template and crop share it).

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
    texture (local std < ``min_std`` grey levels) carry no appearance evidence: they are not
    candidates (the silhouette and shading still carry signal through their neighbours).
    Pixels are taken on a ``stride`` grid, at most ``max_matches``.
    """

    name = "flow"

    def __init__(self, flow="dis_medium", preprocess: str = "gradient", fb_sigma: float = 2.0,
                 ncc_window: int = 7, min_std: float = 2.0, tau_v: float = 0.3, stride: int = 2,
                 max_matches: int = 10000, erode: int = 1, seed: int = 0):
        from .flow import create_flow

        if preprocess not in PREPROCESS:
            raise InvalidInputError(f"preprocess: expected one of {PREPROCESS}, got {preprocess!r}")
        self.flow = create_flow(flow)
        self.mode, self.fb_sigma, self.tau_v = preprocess, float(fb_sigma), float(tau_v)
        self.ncc_window, self.min_std = int(ncc_window), float(min_std)
        self.stride, self.max_matches, self.erode = int(stride), int(max_matches), int(erode)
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
        ncc, std_a = _local_ncc(ta, cb, self.ncc_window)
        weight = np.exp(-(fb / self.fb_sigma) ** 2) * np.clip(ncc, 0.0, 1.0)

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
        if len(idx) > self.max_matches:
            idx = self.rng.choice(idx, self.max_matches, replace=False)
        n_cand = int(round(len(u) * len(idx) / max(keep.sum(), 1)))  # scaled like the subsample
        return Matches(np.c_[u[idx], v[idx]].astype(np.float32), np.c_[x2[idx], y2[idx]], w[idx], n_cand)


def _local_ncc(a: np.ndarray, b: np.ndarray, win: int):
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
