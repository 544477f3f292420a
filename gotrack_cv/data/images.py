"""Background photos and procedural textures, all available offline.

Photos come from scikit-image's bundled samples (``skimage.data``), which ship inside the wheel.
"""
from __future__ import annotations

import cv2
import numpy as np

# skimage.data samples that ship inside the wheel (no download)
PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "stereo_motorcycle", "hubble_deep_field", "immunohistochemistry",
          "retina", "brick", "grass", "gravel", "camera", "coins", "moon")


def photo(name: str) -> np.ndarray:
    """A scikit-image sample photo as BGR uint8."""
    import skimage.data

    img = getattr(skimage.data, name)()
    if isinstance(img, tuple):  # stereo pairs: take the left view
        img = img[0]
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return cv2.cvtColor(img[:, :, :3], cv2.COLOR_RGB2BGR)


def background(width: int, height: int, seed: int = 0, name: str | None = None) -> np.ndarray:
    """A background of ``width`` x ``height``: a random crop of a real photo (resized to cover)."""
    rng = np.random.default_rng(seed)
    img = photo(name or PHOTOS[seed % 9])
    s = max(width / img.shape[1], height / img.shape[0]) * rng.uniform(1.0, 1.6)
    img = cv2.resize(img, (int(np.ceil(img.shape[1] * s)), int(np.ceil(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    y = rng.integers(0, img.shape[0] - height + 1)
    x = rng.integers(0, img.shape[1] - width + 1)
    return np.ascontiguousarray(img[y:y + height, x:x + width])


def procedural_texture(size: int = 512, seed: int = 0, photo_share: float = 0.4) -> np.ndarray:
    """A colourful ``size`` x ``size`` BGR texture with detail at several scales.

    Multi-scale colour noise plus random shapes and lines, blended with a photo crop
    (``photo_share`` of its weight), deterministic per ``seed``.
    """
    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size, 3), np.float32)
    for cells, wgt in ((4, 0.5), (16, 0.3), (64, 0.2)):
        noise = rng.random((cells, cells, 3)).astype(np.float32)
        acc += wgt * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    tex = np.clip(acc * 255, 0, 255).astype(np.uint8)
    for _ in range(40):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        p = tuple(int(v) for v in rng.integers(0, size, 2))
        kind = rng.integers(3)
        if kind == 0:
            cv2.circle(tex, p, int(rng.integers(size // 40, size // 8)), color, -1, cv2.LINE_AA)
        elif kind == 1:
            q = tuple(int(v) for v in rng.integers(0, size, 2))
            cv2.line(tex, p, q, color, int(rng.integers(2, max(3, size // 60))), cv2.LINE_AA)
        else:
            q = tuple(int(v + d) for v, d in zip(p, rng.integers(size // 30, size // 6, 2)))
            cv2.rectangle(tex, p, q, color, -1)
    if photo_share > 0:
        ph = background(size, size, seed=seed + 7, name=PHOTOS[seed % 4])
        tex = cv2.addWeighted(tex, 1.0 - photo_share, ph, photo_share, 0.0)
    return tex
