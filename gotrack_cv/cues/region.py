"""Region modality: colour statistics along lines normal to the projected contour
(docs/METHOD.md, section Region modality).

The classical answer to real photographs of objects whose CAD model has no usable appearance,
after RBOT (Tjaden et al., TPAMI 2019), SRT3D (Stoiber et al., IJCV 2022) and ICG (Stoiber et al.,
CVPR 2022): no template has to look like the photo; only the object's colours have to differ from
its surroundings.

Contours come from a sparse viewpoint model, as in ICG: once per object, the silhouette is rendered
from ``viewpoints`` directions on a Fibonacci sphere and ``n_lines`` contour points are stored per
view with their 3D model point, 3D outward normal and how far the object (and the background) extends
along that normal.  At run time the view closest to the current viewing direction gives the lines; no
rendering happens per frame.  Lines live in a virtual crop camera whose resolution follows the
object's size.  Along each normal (a *correspondence line*), pixels are classified with
foreground/background colour histograms; segments of ``scale`` pixels give a discrete posterior of
where the contour lies on the line (smoothed-step likelihood, as in SRT3D).  Its mean and variance
become one Gaussian residual per line: ``(n . (u(theta) - c) - mean) / sigma``, which
:func:`gotrack_cv.fit.optimize.fit` combines with any other cue.  Coarse scales give a wide basin, fine
scales precision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.camera import Camera
from ..core.crop import VirtualCrop, make_crop
from ..core.errors import InvalidInputError
from ..core.geometry import transform_points
from ..core.model import ObjectModel
from . import kernels
from .base import Frame, Modality, Residuals, as_frame, huber_weights, normal_jacobian
from .viewpoints import sparse_views

BINS_BITS = 4          # 16 bins per colour channel (ICG's default): 4096-bin joint BGR histograms


@dataclass
class RegionParams:
    """Settings of :class:`RegionModality`."""

    n_lines: int = 200                  # correspondence lines sampled along the contour
    viewpoints: int = 1000              # directions of the sparse viewpoint model (~6 deg apart)
    view_distance: float = 4.0          # distance of its views, in object radii (gotrack_cv/cues/viewpoints.py says why)
    crop_size: int = 192                # px of the virtual crop the lines live in
    margin: float = 1.4                 # crop padding around the bounding sphere (room for the lines)
    function_length: int = 8            # segments in the smoothed-step likelihood window (SRT3D)
    distribution_length: int = 11       # candidate contour positions per line (odd: one at the centre)
    function_amplitude: float = 0.43    # smoothed step: 0.5 +- amplitude far from the contour
    function_slope: float = 0.5         # smoothed step slope, in segments
    band_px: int = 16                   # crop px on each side of the contour that train the histograms
    fg_core: float = 0.0                # > 0: foreground statistics only from this share of the object's extent inwards on (a far start)
    bg_gap_px: int = 0                  # > 0: background statistics from this many crop px outside the contour on (a far start)
    min_sigma_px: float = 0.5           # floor on a line's standard deviation (crop px)
    huber: float = 1.5                  # Huber threshold on a line's residual (in its own sigmas)
    scales: tuple = (6, 4, 2, 1)        # segment lengths (crop px) of refine(), coarse to fine
    iterations_per_scale: int = 2       # Gauss-Newton steps per scale in refine()
    step_rot: float = 1000.0            # refine(): Tikhonov damping per step, rotation (1 / rad^2) ...
    step_trans: float = 2e4             # ... and translation (1 / diameter^2); ICG's regularisation
    score_px: int = 6                   # crop px on each side of the contour that score() compares
    reuse_crop: bool = False            # one crop per Frame, made at the first pose asked (a tracker: the poses of one frame's fit lie px apart)


@dataclass
class _Lines:
    """Correspondence lines at one pose, in the crop camera."""

    crop: VirtualCrop
    X: np.ndarray        # (N, 3) model points on the contour
    c: np.ndarray        # (N, 2) line centres (crop px)
    n: np.ndarray        # (N, 2) outward unit normals (crop px)
    fg: np.ndarray       # (N,) object extent inwards (crop px)
    bg: np.ndarray       # (N,) background extent outwards (crop px)
    mean: np.ndarray | None = None   # (N,) posterior mean of the contour offset along n (crop px)
    sigma: np.ndarray | None = None  # (N,) posterior standard deviation (crop px)


def _and(mask: np.ndarray | None, cond: np.ndarray) -> np.ndarray:
    """``mask & cond`` (``mask`` None: all True)."""
    return cond if mask is None else mask & cond


class RegionModality(Modality):
    """ICG-style region cue for one object (see the module docstring).

    >>> region = RegionModality(model, camera)
    >>> frame = Frame(image, camera)           # gotrack_cv.cues.base.Frame (a raw image works too)
    >>> region.start(frame, pose)              # learn colour statistics at a trusted pose
    >>> pose = fit_region(region, frame, pose0)  # gotrack_cv.fit.joint; or prepare() + fit([region, ...])
    >>> region.score(frame, pose)              # in [0, 1]: how well inside and outside differ
    """

    Params = RegionParams

    def __init__(self, model: ObjectModel, camera: Camera, params: RegionParams | None = None):
        if not isinstance(model, ObjectModel):
            raise InvalidInputError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        self.model, self.camera = model, camera
        self.params = p = params or RegionParams()
        if p.n_lines < 8:
            raise InvalidInputError(f"n_lines: expected >= 8, got {p.n_lines}")
        if p.distribution_length % 2 == 0 or p.function_length % 2:
            raise InvalidInputError("distribution_length must be odd and function_length even (so that one "
                                    f"candidate sits on the contour), got {p.distribution_length}, {p.function_length}")
        if p.viewpoints < 20:
            raise InvalidInputError(f"viewpoints: expected >= 20, got {p.viewpoints}")
        self.views = sparse_views(model, p.viewpoints, p.n_lines, p.view_distance)
        self.hist_f = self.hist_b = None
        self.lines: _Lines | None = None
        self._lut = None  # (hist_f, hist_b, pf LUT, log-odds LUT) of _luts
        self._views_used: dict = {}  # view -> its contour points in use (_view)
        self._last_lines = None  # (crop, pose, _Lines) of the last _lines_at
        self._step = 0.5 - p.function_amplitude * np.tanh(
            (np.arange(p.function_length) + 0.5 - p.function_length / 2) / (2 * p.function_slope))

    # -- geometry -------------------------------------------------------------------------------------
    def _binned(self, frame, pose):
        """(crop at ``pose``, colour bins of ``frame`` warped into it), or (None, None) out of view;
        with ``reuse_crop`` the first crop made for a :class:`~gotrack_cv.cues.base.Frame` serves
        every later pose in it (one warp per frame)."""
        fr = as_frame(frame, self.camera)
        key = ("region", id(self))
        if self.params.reuse_crop and key in fr.cache:
            return fr.cache[key]
        try:
            crop = make_crop(self.model, pose, self.camera, self.params.crop_size, self.params.margin)
        except InvalidInputError:
            return None, None
        out = crop, self._bins(crop.warp(fr.bgr))
        if self.params.reuse_crop:
            fr.cache[key] = out
        return out

    def _view(self, v: int):
        """(X, N, fg, bg) of the contour points of sparse view ``v`` in use (fg > 0), kept per view."""
        got = self._views_used.get(v)
        if got is None:
            used = self.views.fg[v] > 0
            got = self._views_used[v] = (self.views.X[v][used], self.views.N[v][used], self.views.fg[v][used],
                                         self.views.bg[v][used])
        return got

    def _lines_at(self, pose, crop) -> _Lines | None:
        """Lines of the nearest sparse view, placed at ``pose`` in ``crop``, but those ``cover`` hides
        (:func:`~gotrack_cv.cues.cover.uncovered_lines`); None when out of view (the last answer is
        kept: the score and the learning of one frame ask at the same pose)."""
        from .cover import uncovered_lines
        if crop is None:
            return None
        last = self._last_lines
        if last is not None and last[0] is crop and np.array_equal(last[1], pose):
            return uncovered_lines(self.cover, last[2], pose, self.params.band_px)
        v = self.views.nearest(pose, self.model.center)
        X, N, fg, bg = self._view(v)
        if len(X) < 8:
            return None
        T_c = crop.pose_to_crop(pose)
        P = X @ T_c[:3, :3].T + T_c[:3, 3]
        if (P[:, 2] <= 0).any():
            return None
        K = crop.camera.K
        c = P[:, :2] / P[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
        n3 = N @ T_c[:3, :3].T
        norm = np.sqrt((n3[:, :2] * n3[:, :2]).sum(1))
        ok = norm > 0.3  # normals nearly along the viewing ray give no usable 2D direction
        if ok.all():  # the usual case: no copies
            px = K[0, 0] / P[:, 2]
            out = _Lines(crop, X, c, n3[:, :2] / norm[:, None], fg * px, bg * px)
        else:
            px = K[0, 0] / P[ok, 2]
            out = _Lines(crop, X[ok], c[ok], n3[ok, :2] / norm[ok, None], fg[ok] * px, bg[ok] * px)
        self._last_lines = crop, np.array(pose, np.float64), out
        return uncovered_lines(self.cover, out, pose, self.params.band_px)

    @staticmethod
    def _sample(img, c, n, offsets):
        """``img`` at ``c + offsets * n`` (nearest pixel), (N, len(offsets)), and an in-crop mask
        (None: every sample is in the crop)."""
        H, W = img.shape[:2]
        x = np.rint(c[:, :1] + offsets[None] * n[:, :1]).astype(np.int32)
        y = np.rint(c[:, 1:] + offsets[None] * n[:, 1:]).astype(np.int32)
        # the rounded samples run monotonically along each line: when both ends of every line are
        # in the crop, so is every sample (the usual case)
        ends = np.concatenate([x[:, [0, -1]], y[:, [0, -1]]], 1)
        if ends.min() >= 0 and ends[:, :2].max() < W and ends[:, 2:].max() < H:
            inside = None
        else:
            inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
            np.minimum(np.maximum(x, 0, out=x), W - 1, out=x)
            np.minimum(np.maximum(y, 0, out=y), H - 1, out=y)
        y *= W
        y += x
        return np.take(img.reshape(H * W, *img.shape[2:]), y, axis=0), inside

    # -- colour statistics --------------------------------------------------------------------------
    @staticmethod
    def _bins(bgr: np.ndarray) -> np.ndarray:
        q = bgr >> (8 - BINS_BITS)
        out = q[..., 0].astype(np.int32) << (2 * BINS_BITS)
        out |= q[..., 1].astype(np.int32) << BINS_BITS
        out |= q[..., 2]
        return out

    def _histograms(self, bins, ln: _Lines):
        """Normalised foreground / background histograms from the pixels along the lines: up to
        ``band_px`` inwards (object side, no farther than the object extends) and outwards (no
        farther than the background extends).

        A start pose far from the truth (a retrieved template: tens of degrees) puts the
        contour's neighbourhood on the wrong side of the true contour, and the statistics learned
        there confuse object and background.  ``fg_core`` > 0 takes the foreground from that
        share of the object's extent along each line to its far side (the part of the projected
        object most likely still on the object), ``bg_gap_px`` > 0 the background from ``band_px``
        px beyond a gap of that many px outside the contour (regardless of where the background's
        own extent ends: a far pose does not know it).  Near the truth both cost precision, which
        is why they are off by default (docs/METHOD.md, section Refinement on real photographs)."""
        p = self.params
        n = 1 << (3 * BINS_BITS)
        out = []
        for sign, extent in ((-1.0, ln.fg), (1.0, ln.bg)):
            if sign < 0 and p.fg_core > 0:
                offs = np.arange(max(int(np.ceil(extent.max())), 1)) + 0.5
                v, inside = self._sample(bins, ln.c, ln.n, sign * offs)
                keep = _and(inside, (offs[None] < extent[:, None]) & (offs[None] >= p.fg_core * extent[:, None]))
            elif sign > 0 and p.bg_gap_px > 0:
                offs = np.arange(p.band_px) + 0.5 + p.bg_gap_px
                v, keep = self._sample(bins, ln.c, ln.n, offs)
                keep = np.ones(v.shape, bool) if keep is None else keep
            else:
                offs = np.arange(p.band_px) + 0.5
                v, inside = self._sample(bins, ln.c, ln.n, sign * offs)
                keep = _and(inside, offs[None] < np.maximum(extent[:, None], 1.0))
            h = np.bincount(v[keep], minlength=n).astype(np.float64)
            out.append(h / max(h.sum(), 1.0))
        return out

    def start(self, frame: Frame, pose) -> bool:
        """Learn the foreground/background histograms at ``pose`` in ``frame`` (a
        :class:`~gotrack_cv.cues.base.Frame` or an image; replaces any previous statistics);
        False when the object is out of view there."""
        crop, bins = self._binned(frame, pose)
        ln = self._lines_at(pose, crop)
        if ln is None:
            return False
        self.hist_f, self.hist_b = self._histograms(bins, ln)
        return True

    def learn(self, frame: Frame, pose, rate: float) -> bool:
        """Blend the statistics at ``pose`` in ``frame`` into the learned ones (ICG's online update:
        ``h <- (1 - rate) h + rate h_pose``, for the foreground and the background); ``start``
        when none are learned yet.  False when the object is out of view there."""
        if self.hist_f is None:
            return self.start(frame, pose)
        crop, bins = self._binned(frame, pose)
        ln = self._lines_at(pose, crop)
        if ln is None:
            return False
        hf, hb = self._histograms(bins, ln)
        self.hist_f = (1 - rate) * self.hist_f + rate * hf
        self.hist_b = (1 - rate) * self.hist_b + rate * hb
        return True

    @staticmethod
    def _pf_lut(hf, hb) -> np.ndarray:
        """Foreground probability of every colour bin."""
        return ((hf + 1e-6) / (hf + hb + 2e-6)).astype(np.float32)

    def _luts(self, hf, hb) -> tuple[np.ndarray, np.ndarray]:
        """(foreground probability, its log odds clipped to [1e-4, 1 - 1e-4]) of every colour bin,
        float32; computed once per pair of histograms (they change only in start and learn)."""
        got = self._lut
        if got is None or got[0] is not hf or got[1] is not hb:
            pf = self._pf_lut(hf, hb)
            q = np.clip(pf, 1e-4, 1 - 1e-4)
            got = self._lut = hf, hb, pf, np.log(q / (1 - q))
        return got[2], got[3]

    # -- correspondence lines -------------------------------------------------------------------------
    def prepare(self, frame: Frame, pose, scale: float = 1) -> int:
        """Correspondence lines at ``pose`` in ``frame`` with segments of ``scale`` crop px (rounded
        to an integer); returns the number of usable lines (0 when the object is out of view).
        Without learned statistics (``start``), they are learned at ``pose`` first."""
        p = self.params
        crop, bins = self._binned(frame, pose)
        self.lines = ln = self._lines_at(pose, crop)
        if ln is None:
            return 0
        if self.hist_f is None:
            self.hist_f, self.hist_b = self._histograms(bins, ln)
        F, D = p.function_length, p.distribution_length
        L = F + D - 1
        s = max(int(round(scale)), 1)
        lut = self._luts(self.hist_f, self.hist_b)[1]
        k = kernels.get()
        if k is not None:
            logit, valid = k.region_segments(bins, ln.c, ln.n, L, s, F, lut)
            keep = slice(None) if valid.all() else valid
            logit = logit[keep]
        else:
            logit, keep = self._segments(bins, ln, lut, L, s)
        # segment probability from the pixels' log odds (product of independent pixels)
        seg_f = 1.0 / (1.0 + np.exp(-np.minimum(np.maximum(logit, -30), 30)))
        post = k.region_posterior(seg_f, self._step, D) if k is not None else self._posterior(seg_f)
        pos = (np.arange(D) - (D - 1) / 2) * s
        mean = post @ pos
        var = post @ (pos ** 2) - mean ** 2
        sigma = np.sqrt(np.maximum(var, 0) + (p.min_sigma_px * s) ** 2)
        self.lines = ln = _Lines(ln.crop, ln.X[keep], ln.c[keep], ln.n[keep], ln.fg[keep], ln.bg[keep], mean, sigma)
        return len(mean)

    def _segments(self, bins, ln: _Lines, lut, L: int, s: int):
        """(segment log odds (M, L) of the lines to keep, which lines: a slice or (N,) bool) at
        segments of ``s`` samples (the NumPy formula of :func:`gotrack_cv.cues._numba_kernels.region_segments`)."""
        F = self.params.function_length
        v, inside = self._sample(bins, ln.c, ln.n, np.arange(L * s) + 0.5 - L * s / 2)
        # a line needs its central window in the crop; samples beyond the crop carry no information
        # (log odds 0: probability 0.5)
        mid = slice((L * s) // 2 - (F * s) // 2, (L * s) // 2 + (F * s) // 2)
        logit = lut.take(v)
        keep = slice(None)  # the usual case (every line in the crop): no copies
        if inside is not None:
            logit *= inside
            valid = inside[:, mid].all(1)
            keep = keep if valid.all() else valid
        return (logit.reshape(-1, L, s).sum(2) if s > 1 else logit)[keep], keep

    def _posterior(self, seg_f: np.ndarray) -> np.ndarray:
        """(M, D) posterior over the D contour positions from the (M, L) segment probabilities:
        product over the F segments around each (the NumPy formula of
        :func:`gotrack_cv.cues._numba_kernels.region_posterior`; in (position, line) layout every
        operation runs over all lines at once)."""
        F, D = self.params.function_length, self.params.distribution_length
        seg_t = np.ascontiguousarray(seg_f.T)
        log_post = np.zeros((D, len(seg_f)))
        for o in range(F):
            h = self._step[o]
            sf = seg_t[o:o + D]
            log_post += np.log(h * sf + (1 - h) * (1 - sf))
        log_post = np.ascontiguousarray(log_post.T)
        log_post -= log_post.max(1, keepdims=True)
        post = np.exp(log_post)
        post /= post.sum(1, keepdims=True)
        return post

    def residuals(self, pose) -> Residuals:
        ln = self.lines
        if ln is None or ln.mean is None or not len(ln.mean):
            return Residuals.empty()
        T_c = ln.crop.pose_to_crop(pose)
        P = transform_points(T_c, ln.X)
        K = ln.crop.camera.K
        uv = P[:, :2] / np.maximum(P[:, 2:], 1e-9) * K[[0, 1], [0, 1]] + K[:2, 2]
        delta = ((uv - ln.c) * ln.n).sum(1)
        c_v = transform_points(T_c, self.model.center)[0]
        J = normal_jacobian(P, c_v, K, ln.n)                     # d(n . (u, v))/d theta in crop axes
        Rv = ln.crop.R
        J = np.concatenate([J[:, :3] @ Rv, J[:, 3:] @ Rv], 1)    # to the original camera's axes
        r = (delta - ln.mean) / ln.sigma
        return Residuals(r, J / ln.sigma[:, None], huber_weights(r, self.params.huber))

    def score(self, frame: Frame, pose) -> float:
        """Mean over contour lines of (foreground probability inside - outside), ``score_px``
        crop px on each side, clipped to [0, 1]: 1 when the silhouette at ``pose`` separates two
        distinct colour populations exactly, ~0 when it cuts through one.  Uses the learned
        histograms, or the statistics at ``pose`` itself (not kept) when ``start`` has not run."""
        crop, bins = self._binned(frame, pose)
        ln = self._lines_at(pose, crop)
        if ln is None:
            return 0.0
        hf, hb = (self.hist_f, self.hist_b) if self.hist_f is not None else self._histograms(bins, ln)
        k = self.params.score_px
        offsets = np.r_[-np.arange(k, 0, -1) + 0.5, np.arange(k) + 0.5]
        v, inside = self._sample(bins, ln.c, ln.n, offsets)
        valid = np.ones(len(v), bool) if inside is None else inside.all(1)
        if not valid.any():
            return 0.0
        pf = self._luts(hf, hb)[0][v if inside is None else v[valid]]
        contrast = pf[:, :k].mean(1) - pf[:, k:].mean(1)
        return float(np.clip(contrast, 0.0, 1.0).mean() * valid.mean())
