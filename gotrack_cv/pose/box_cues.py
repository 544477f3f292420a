"""The classical coarse stage's image cues (:mod:`gotrack_cv.pose.estimate`, steps 2-3; docs/METHOD.md,
section "Pose from a box"): LINE-2D-style orientation response maps of a crop, and the box-level
colour cues of every template against the query's box (:class:`BoxCues`).  A grey query (single
channel, or grey converted to BGR: :func:`is_grey`) is compared with the templates' grey versions.
"""
from __future__ import annotations

import cv2
import numpy as np

from .onboarding import N_BINS, Templates, gradients

GREY_WEIGHTS = np.array([0.114, 0.587, 0.299], np.float32)  # B, G, R weights of cv2's BGR -> grey


def is_grey(bgr: np.ndarray, tol: float = 2.0) -> bool:
    """A grey image: single-channel, or BGR whose channels agree within ``tol`` grey levels on 99 % of
    its pixels (a grey frame converted to BGR, a mono camera): colour cues then compare grey with grey."""
    if bgr.ndim == 2 or bgr.shape[2] == 1:
        return True
    b = bgr.astype(np.int16)
    d = np.maximum(np.abs(b[..., 0] - b[..., 1]), np.abs(b[..., 1] - b[..., 2]))
    return float(np.mean(d <= tol)) >= 0.99


def grey_bgr(bgr: np.ndarray) -> np.ndarray:
    """``bgr``'s grey version, as three equal channels."""
    return cv2.cvtColor(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)


def response_maps(bgr: np.ndarray, radius: int, min_gradient: float, sharpness: float = 4.0) -> np.ndarray:
    """(8, H, W) float32 LINE-2D responses: for orientation bin i, the best |cos|^``sharpness`` similarity of a
    gradient (magnitude >= ``min_gradient``) within ``radius`` px."""
    mag, ang = gradients(bgr)
    b = np.floor(ang / np.pi * N_BINS + 0.5).astype(np.int64) % N_BINS
    ok = mag >= min_gradient
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    spread = np.stack([cv2.dilate(((b == i) & ok).astype(np.uint8), k) for i in range(N_BINS)]).astype(np.float32)
    d = np.arange(N_BINS)
    lut = np.abs(np.cos((d[:, None] - d[None]) * np.pi / N_BINS)) ** sharpness  # (i, j)
    lut[lut < 0.3] = 0.0
    return np.max(lut[:, :, None, None] * spread[None], axis=1).astype(np.float32)


class BoxCues:
    """Box-level cues of every (view, in-plane) template of ``templates`` in a ``grid`` x ``grid``
    box-normalised image (the box's larger side spans ``fill`` of it): ``cues(crop_img, boxes)``."""

    def __init__(self, templates: Templates, grid: int, fill: float):
        """Per template and channel: mask-weighted, zero-mean, unit-variance colour in the box grid
        (so that masked NCC with a query is one matrix product), of the colour templates and of their
        grey versions (for a grey query: :func:`is_grey`), and the masks."""
        self.grid, self.fill = grid, fill
        G = grid
        imgs, masks = templates.box_images(grid, fill)
        T = imgs.shape[0] * imgs.shape[1]
        w = masks.reshape(T, G * G)
        sw = np.maximum(w.sum(1, keepdims=True), 1e-6)

        def normalised(x):
            mu = (w[..., None] * x).sum(1, keepdims=True) / sw[..., None]
            d = w[..., None] * (x - mu)
            var = (d * (x - mu)).sum(1, keepdims=True)
            return np.ascontiguousarray((d / np.sqrt(np.maximum(var, 25.0 * sw[..., None]))).transpose(2, 0, 1))
        x = imgs.reshape(T, G * G, 3)
        self._desc, self._desc_grey = normalised(x), normalised(np.repeat(x @ GREY_WEIGHTS[:, None], 3, 2))
        self._desc_w, self._desc_sw = w, sw[:, 0]

    def __call__(self, crop_img: np.ndarray, boxes: np.ndarray) -> dict:
        """Cues of every template (J, V*P) from the query's box grid (docs/METHOD.md, section "Pose
        from a box") of each square box (J, 3) = (centre x, centre y, side) px in the crop: ``ncc``
        masked colour NCC (mean over channels; grey templates for a grey query, :func:`is_grey`),
        ``separation`` how well the template's mask splits the grid's pixels into two colour
        populations (1 - within-class / total variance, mean over the HSV and Lab channels; needs no
        appearance model).  All boxes in one matrix product per cue."""
        G, J = self.grid, len(boxes)
        D = G * G
        grids = []
        for cx, cy, side in boxes:
            k = G * self.fill / side
            A = np.array([[k, 0, (G - 1) / 2.0 - k * cx], [0, k, (G - 1) / 2.0 - k * cy]])
            grids.append(cv2.warpAffine(crop_img, A, (G, G), flags=cv2.INTER_AREA))
        grids = np.stack(grids)                                            # (J, G, G, 3)
        spaces = [grids.reshape(J, D, 3).astype(np.float32)]
        spaces += [np.stack([cv2.cvtColor(g, code) for g in grids]).reshape(J, D, 3).astype(np.float32)
                   for code in (cv2.COLOR_BGR2HSV, cv2.COLOR_BGR2Lab)]
        cols = np.concatenate([np.concatenate([q, q * q], 2) for q in spaces], 2)  # (J, D, 18)
        W, sw = self._desc_w, self._desc_sw[:, None, None]
        m = (W @ cols.transpose(1, 0, 2).reshape(D, J * 18)).reshape(-1, J, 18)  # (T, J, 18)
        desc = self._desc_grey if is_grey(crop_img) else self._desc
        q = spaces[0]
        num = np.stack([desc[c] @ q[:, :, c].T for c in range(3)], 2)          # (T, J, 3)
        qvar = np.maximum(m[..., 3:6] - m[..., 0:3] ** 2 / sw, 1e-3)
        ncc = (num / np.sqrt(qvar)).mean(2)
        sep = []
        for i, q in enumerate(spaces[1:], 1):
            s1, s2 = m[..., 6 * i:6 * i + 3], m[..., 6 * i + 3:6 * i + 6]
            t1, t2 = q.sum(1)[None], (q * q).sum(1)[None]                      # (1, J, 3)
            m_in, m_out = s1 / sw, (t1 - s1) / np.maximum(D - sw, 1e-6)
            within = (s2 - sw * m_in ** 2) + (t2 - s2) - (D - sw) * m_out ** 2
            sep.append(1.0 - within / np.maximum(t2 - t1 * t1 / D, 1e-6))
        return dict(ncc=ncc.T, separation=np.concatenate(sep, 2).mean(2).T)
