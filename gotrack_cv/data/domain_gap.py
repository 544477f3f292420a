"""Synthetic test images drawn DIFFERENTLY from the refiner's templates (issue 9: a render-to-photo
gap), so that synthetic benchmarks stop flattering appearance matchers.

The templates are Lambert + ambient renders of the model's albedo under a white light
(:class:`gotrack_cv.core.render.RaycastRenderer`).  A gap frame instead

- jitters the albedo (per-channel gain and an HSV hue / saturation shift: the real object is not
  coloured like its model),
- shades it Blinn-Phong with a coloured ambient and a coloured key light from a random direction,
  with specular highlights (smoothly interpolated normals),
- applies a white-balance shift to the whole image,
- pastes clutter that resembles the object behind it: renders of the same mesh at other poses and of
  other meshes, with their own colour jitter, and photo crops,
- and blurs and adds noise.

Everything is deterministic per seed; units follow the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.geometry import transform_points
from ..core.render import Light, RaycastRenderer
from .images import PHOTOS, background, photo
from .synthetic import Frame, random_pose, rbot_camera

ALBEDO = Light(direction=(0.0, 0.0, -1.0), ambient=1.0, diffuse=0.0)  # unshaded: the albedo itself


@dataclass
class Gap:
    """How far the test images depart from the templates (0 for any field: that effect off)."""

    hue_deg: float = 12.0        # albedo hue shift, uniform in +-this (degrees)
    saturation: float = 0.3      # albedo saturation scale, uniform in 1 +- this
    albedo_gain: float = 0.25    # per-channel albedo gain, uniform in 1 +- this
    specular: float = 0.6        # Blinn-Phong specular strength (share of white) ...
    shininess: float = 30.0      # ... and exponent
    light_color: float = 0.3     # key / ambient light colour: per-channel gain uniform in 1 +- this
    white_balance: float = 0.15  # whole-image per-channel gain, uniform in 1 +- this
    clutter: int = 4             # pasted clutter items (renders of this and other meshes, photo crops)
    blur: float = 0.8            # Gaussian blur sigma (px)
    noise: float = 4.0           # Gaussian noise sigma (grey levels)


def _jitter_albedo(bgr: np.ndarray, mask: np.ndarray, gap: Gap, rng) -> np.ndarray:
    out = bgr.astype(np.float32)
    if gap.hue_deg or gap.saturation:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-gap.hue_deg, gap.hue_deg) / 2.0) % 180.0
        hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(1 - gap.saturation, 1 + gap.saturation), 0, 255)
        out = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR).astype(np.float32)
    out *= rng.uniform(1 - gap.albedo_gain, 1 + gap.albedo_gain, 3)[None, None]
    return np.where(mask[..., None], out, 0.0)


def _phong(albedo: np.ndarray, normals: np.ndarray, mask: np.ndarray, gap: Gap, rng) -> np.ndarray:
    """Blinn-Phong with a coloured ambient and key light (camera frame, viewer along -z)."""
    ldir = np.r_[rng.normal(size=2) * 0.8, -1.0]
    ldir /= np.linalg.norm(ldir)
    n = normals / np.maximum(np.linalg.norm(normals, axis=2, keepdims=True), 1e-9)
    view = np.array([0.0, 0.0, -1.0])
    h = (ldir + view) / np.linalg.norm(ldir + view)
    nl = np.clip(n @ ldir, 0, None)[..., None]
    spec = np.clip(n @ h, 0, None)[..., None] ** gap.shininess * (nl > 0)
    key = rng.uniform(1 - gap.light_color, 1 + gap.light_color, 3)
    amb = rng.uniform(1 - gap.light_color, 1 + gap.light_color, 3) * rng.uniform(0.25, 0.4)
    img = albedo * (amb + rng.uniform(0.6, 0.8) * key * nl) + 255.0 * gap.specular * key * spec
    return np.where(mask[..., None], img, 0.0)


class GapRenderer:
    """Draws ``model`` at a pose over a cluttered photo with the gap effects of :class:`Gap`."""

    def __init__(self, model, camera: Camera, gap: Gap | None = None, others=(), seed: int = 0):
        self.model, self.camera, self.gap = model, camera, gap or Gap()
        self.rng = np.random.default_rng(seed)
        self.renderers = [RaycastRenderer(m, light=ALBEDO, smooth=True) for m in (model, *others)]

    def _object(self, k: int, pose):
        """(image float32, mask) of mesh ``k`` at ``pose`` drawn with the gap's shading."""
        r = self.renderers[k].render(pose, self.camera, normals=True, roi=True)
        alb = _jitter_albedo(r.bgr, r.mask, self.gap, self.rng)
        return _phong(alb, r.normals, r.mask, self.gap, self.rng), r

    def _clutter(self, img: np.ndarray, avoid: np.ndarray) -> np.ndarray:
        """Paste clutter items next to (not over) the object's box ``avoid`` (x0, y0, x1, y1)."""
        W, H = self.camera.width, self.camera.height
        for i in range(self.gap.clutter):
            k = i % (len(self.renderers) + 1)
            if k == len(self.renderers):  # a photo crop the object's size
                w = int(avoid[2] - avoid[0]) + 2
                h = int(avoid[3] - avoid[1]) + 2
                src = cv2.resize(photo(PHOTOS[int(self.rng.integers(len(PHOTOS)))]), (max(w, 8), max(h, 8)))
                x, y = int(self.rng.uniform(0, max(W - w, 1))), int(self.rng.uniform(0, max(H - h, 1)))
                if not (x < avoid[2] and x + w > avoid[0] and y < avoid[3] and y + h > avoid[1]):
                    img[y:y + h, x:x + w] = src[:min(h, H - y), :min(w, W - x)]
                continue
            m = self.renderers[k].model
            for _ in range(5):
                T = random_pose(m, self.camera, self.rng)
                uv = self.camera.project(transform_points(T, m.center))[0]
                r_px = m.radius * self.camera.K[0, 0] / T[2, 3]
                if not (avoid[0] - r_px < uv[0] < avoid[2] + r_px and avoid[1] - r_px < uv[1] < avoid[3] + r_px):
                    obj, r = self._object(k, T)
                    img = np.where(r.mask[..., None], obj, img)
                    break
        return img

    def frame(self, pose, bg: np.ndarray, index: int = 0, occluder=None) -> Frame:
        """The object at ``pose`` over ``bg`` with the gap's effects; ``occluder``: a callable
        ``(image, mask) -> (image, visible mask)`` drawing something in front of the object (as
        :meth:`gotrack_cv.data.synthetic.SceneRenderer.frame` takes), before the camera effects."""
        obj, r = self._object(0, pose)
        ys, xs = np.nonzero(r.mask)
        box = (xs.min(), ys.min(), xs.max(), ys.max()) if len(xs) else (0, 0, 0, 0)
        img = self._clutter(bg.astype(np.float32), box)
        img = np.where(r.mask[..., None], obj, img)
        visible = r.mask.copy()
        if occluder is not None:
            drawn, visible = occluder(np.clip(img, 0, 255).astype(np.uint8), visible)
            img = drawn.astype(np.float32)
        img *= self.rng.uniform(1 - self.gap.white_balance, 1 + self.gap.white_balance, 3)[None, None]
        if self.gap.blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.gap.blur)
        if self.gap.noise > 0:
            img = img + self.rng.normal(0, self.gap.noise, img.shape)
        out = np.clip(img, 0, 255).astype(np.uint8)
        return Frame(out, np.asarray(pose, np.float64), r.mask, visible, r.depth,
                     float(visible.sum() / max(r.mask.sum(), 1)), index)


def make_gap_samples(model, camera: Camera | None = None, n: int = 20, seed: int = 0, gap: Gap | None = None,
                     others=()):
    """Yield ``n`` independent frames (random pose, random photo background) drawn with a domain
    gap; ``others``: extra meshes used as clutter (the model itself always is)."""
    camera = camera or rbot_camera()
    rng = np.random.default_rng(seed)
    scene = GapRenderer(model, camera, gap, others, seed)
    for i in range(n):
        T = random_pose(model, camera, rng)
        bg = background(camera.width, camera.height, seed=int(rng.integers(1 << 30)), name=PHOTOS[i % 9])
        yield scene.frame(T, bg, index=i)
