"""Image operations shared by the matchers, the tracker and the renderer.

Grey conversion, appearance normalisation before flow (:func:`preprocess`), the texture map,
local (masked) normalised cross-correlation and bilinear sampling.  Inputs are assumed valid
(callers validate user images with :func:`gotrack_cv.core.camera.as_bgr`).
"""
from __future__ import annotations

import cv2
import numpy as np

from .errors import InvalidInputError

PREPROCESS = ("gray", "clahe", "lcn", "gradient")

# CLAHE: clip 2 and 4 x 4 tiles suit the ~160-224 px crops (tiles of ~50 px; larger clips
# amplify render noise on flat surfaces).
CLAHE_CLIP, CLAHE_TILES = 2.0, (4, 4)
# LCN: Gaussian local mean / std over 5 px; +4 grey levels on the std keeps flat regions from
# being amplified to noise; the result is re-centred at 128 with 48 grey levels per std.
LCN_SIGMA, LCN_STD_FLOOR, LCN_GAIN = 5.0, 4.0, 48.0
# gradient: Sobel magnitude halved so that typical edges (< 510 grey levels / px) fit uint8.
GRADIENT_SCALE = 0.5
# local NCC: variance floor (grey levels^2) so that flat windows score ~0 instead of noise.
NCC_VAR_FLOOR = 4.0
# bilinear sampling: cv2.remap maps must stay below 32767 rows, so lookups go in rows of 1024.
SAMPLE_ROW = 1024

_CLAHE = cv2.createCLAHE(clipLimit=CLAHE_CLIP, tileGridSize=CLAHE_TILES)


def grey(image: np.ndarray) -> np.ndarray:
    """(H, W) grey of a BGR (H, W, 3) image; a 2-D image is returned as is."""
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def preprocess(bgr: np.ndarray, mode: str) -> np.ndarray:
    """Reduce the rendered-vs-real appearance gap before flow; returns (H, W) uint8.

    ``gray``: plain grayscale. ``clahe``: contrast-limited histogram equalisation.
    ``lcn``: local contrast normalisation (subtract a Gaussian local mean, divide by the local
    standard deviation, sigma :data:`LCN_SIGMA` px) which removes smooth lighting differences.
    ``gradient``: Sobel gradient magnitude.
    """
    g = grey(bgr)
    if mode == "gray":
        return g
    if mode == "clahe":
        return _CLAHE.apply(g)
    f = g.astype(np.float32)
    if mode == "lcn":
        mu = cv2.GaussianBlur(f, (0, 0), LCN_SIGMA)
        sd = np.sqrt(np.maximum(cv2.GaussianBlur((f - mu) ** 2, (0, 0), LCN_SIGMA), 1.0))
        return np.clip((f - mu) / (sd + LCN_STD_FLOOR) * LCN_GAIN + 128.0, 0, 255).astype(np.uint8)
    if mode == "gradient":
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
        # not cv2.magnitude: in OpenCV 5.1 its result depends on the output buffer's alignment
        # (SIMD vs scalar path), which made identical refinements differ between calls
        return np.clip(np.sqrt(gx * gx + gy * gy) * GRADIENT_SCALE, 0, 255).astype(np.uint8)
    raise InvalidInputError(f"preprocess: expected one of {PREPROCESS}, got {mode!r}")


def texture_map(grey_img: np.ndarray, mask: np.ndarray, sigma: float = 2.0, win: int = 7) -> np.ndarray:
    """Local texture strength (grey levels): the std over ``win`` x ``win`` windows of the detail
    above a Gaussian of ``sigma`` px, both taken over ``mask`` pixels only, so that smooth shading
    and the silhouette against the background do not count as texture."""
    m = mask.astype(np.float32)
    a = grey_img.astype(np.float32) * m
    low = cv2.GaussianBlur(a, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma), 1e-6)
    hp = (a - low) * m
    k = (win, win)
    cnt = np.maximum(cv2.blur(m, k), 1e-6)
    mu = cv2.blur(hp, k) / cnt
    return np.sqrt(np.maximum(cv2.blur(hp * hp, k) / cnt - mu * mu, 0.0))


def local_ncc(a: np.ndarray, b: np.ndarray, win: int):
    """Normalised cross-correlation of two float images over ``win`` x ``win`` windows
    (box filters), and the local std of ``a``.  The floor :data:`NCC_VAR_FLOOR` keeps flat
    regions at ~0."""
    k = (win, win)
    ma, mb = cv2.blur(a, k), cv2.blur(b, k)
    va = np.maximum(cv2.blur(a * a, k) - ma * ma, 0.0)
    vb = np.maximum(cv2.blur(b * b, k) - mb * mb, 0.0)
    cov = cv2.blur(a * b, k) - ma * mb
    return cov / np.sqrt((va + NCC_VAR_FLOOR) * (vb + NCC_VAR_FLOOR)), np.sqrt(va)


def masked_ncc(a: np.ndarray, b: np.ndarray, m: np.ndarray, win: int, eps: float = 1.0):
    """Local NCC of ``a`` and ``b`` over the pixels of ``m`` (float 0/1) in ``win`` windows, and
    the local std of ``a`` there; ``eps`` is the variance floor."""
    k = (win, win)
    cnt = np.maximum(cv2.blur(m, k), 1e-6)
    ma, mb = cv2.blur(a * m, k) / cnt, cv2.blur(b * m, k) / cnt
    va = np.maximum(cv2.blur(a * a * m, k) / cnt - ma * ma, 0.0)
    vb = np.maximum(cv2.blur(b * b * m, k) / cnt - mb * mb, 0.0)
    cov = cv2.blur(a * b * m, k) / cnt - ma * mb
    return cov / np.sqrt((va + eps) * (vb + eps)), np.sqrt(va)


def sample_bilinear(img: np.ndarray, x, y, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """Bilinear samples of a (H, W[, C]) image at N float pixel coordinates -> (N, C) float32."""
    img = np.asarray(img)
    c = 1 if img.ndim == 2 else img.shape[2]
    n = len(x)
    if n == 0:
        return np.zeros((0, c), np.float32)
    rows = -(-n // SAMPLE_ROW)
    m = np.zeros((rows * SAMPLE_ROW, 2), np.float32)
    m[:n, 0], m[:n, 1] = x, y
    m = m.reshape(rows, SAMPLE_ROW, 2)
    out = cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(-1, c)[:n].astype(np.float32)
