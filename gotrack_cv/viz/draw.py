"""Pictures: pose overlays, flow colours, template panels, contact sheets, status lines.

Every function returns a new BGR uint8 image and never modifies its inputs.  Everything is
drawn with OpenCV (no matplotlib).  Pixel convention as in :mod:`gotrack_cv.core.camera`.
"""
from __future__ import annotations

import weakref
from collections.abc import Sequence

import cv2
import numpy as np

from ..core.camera import Camera, as_bgr
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.geometry import as_pose, transform_points
from ..core.model import ObjectModel
from ..core.render import RaycastRenderer

FONT = cv2.FONT_HERSHEY_SIMPLEX
AXIS_COLORS = ((0, 0, 255), (0, 255, 0), (255, 0, 0))  # x red, y green, z blue (BGR)
PALETTE = ((180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227), (127, 127, 127), (34, 189, 188), (207, 190, 23))


# --- helpers --------------------------------------------------------------------------------
def _canvas(image, name: str = "image", camera: Camera | None = None) -> np.ndarray:
    """Validated BGR uint8 copy of ``image`` to draw on."""
    return as_bgr(image, name, camera).copy()


def _color(color, name: str = "color") -> tuple[int, int, int]:
    try:
        c = tuple(int(v) for v in color)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected a BGR triple of ints, got {color!r}") from exc
    if len(c) != 3 or not all(0 <= v <= 255 for v in c):
        raise InvalidInputError(f"{name}: expected a BGR triple with values in [0, 255], got {color!r}")
    return c


def _positive_int(v, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
        raise InvalidInputError(f"{name}: expected a positive integer, got {v!r}")
    return int(v)


def _text(img, text, org, scale=0.5, color=(255, 255, 255), thickness=1) -> None:
    """Text with a dark outline, readable on any background (in place)."""
    org = (int(org[0]), int(org[1]))
    cv2.putText(img, text, org, FONT, scale, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, FONT, scale, color, thickness, cv2.LINE_AA)


def _ipts(uv) -> np.ndarray:
    """Float pixels -> int32 points safe for OpenCV drawing."""
    return np.round(np.clip(uv, -1e6, 1e6)).astype(np.int32).reshape(-1, 1, 2)


# --- overlays -------------------------------------------------------------------------------
def draw_contour(image, mask, color=(0, 255, 0), thickness: int = 2) -> np.ndarray:
    """Outline of the (H, W) boolean ``mask`` drawn on ``image`` (H, W[, C])."""
    img = _canvas(image)
    m = np.asarray(mask)
    if m.shape != img.shape[:2]:
        raise InvalidInputError(f"mask: expected shape {img.shape[:2]}, got {m.shape}")
    contours, _ = cv2.findContours(m.astype(bool).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, _color(color), _positive_int(thickness, "thickness"), cv2.LINE_AA)
    return img


def draw_axes(image, camera: Camera, pose, length: float, thickness: int = 2) -> np.ndarray:
    """Model frame axes (x red, y green, z blue), ``length`` in model units, at 4x4 ``pose``.

    Each axis is projected as a sampled polyline with ``camera.project`` (so distortion bends
    it correctly); the part behind the camera is left out.
    """
    img = _canvas(image, camera=camera)
    T = as_pose(pose)
    if not np.isfinite(length) or length <= 0:
        raise InvalidInputError(f"length: expected a positive axis length in model units, got {length!r}")
    thickness = _positive_int(thickness, "thickness")
    s = np.linspace(0.0, float(length), 33)[:, None]
    for i in (2, 1, 0):  # x drawn last, on top
        P = transform_points(T, s * np.eye(3)[i])
        P = P[P[:, 2] > 1e-9 * float(length)]
        if len(P) < 2:
            continue
        uv = camera.project(P)
        uv = uv[np.isfinite(uv).all(1)]
        if len(uv) < 2:
            continue
        cv2.polylines(img, [_ipts(uv)], False, AXIS_COLORS[i], thickness, cv2.LINE_AA)
        if len(P) == len(s):  # whole axis in front of the camera: label its tip
            _text(img, "xyz"[i], uv[-1] + 4, 0.45, AXIS_COLORS[i])
    return img


_RENDERERS: dict = {}  # id(model) -> (weakref to the model, its RaycastRenderer): one per model and process


def as_renderer(model_or_renderer):
    """A renderer for drawing: an :class:`~gotrack_cv.core.model.ObjectModel` gets a
    :class:`~gotrack_cv.core.render.RaycastRenderer`, built once per model and reused; a renderer
    (anything with ``.model`` and ``.render``) is returned as it is."""
    if isinstance(model_or_renderer, ObjectModel):
        hit = _RENDERERS.get(id(model_or_renderer))
        if hit is None or hit[0]() is not model_or_renderer:
            for key in [k for k, (ref, _) in _RENDERERS.items() if ref() is None]:
                del _RENDERERS[key]
            hit = (weakref.ref(model_or_renderer), RaycastRenderer(model_or_renderer))
            _RENDERERS[id(model_or_renderer)] = hit
        return hit[1]
    if callable(getattr(model_or_renderer, "render", None)) and hasattr(model_or_renderer, "model"):
        return model_or_renderer
    raise InvalidTypeError(f"model: expected a gotrack_cv.ObjectModel or a renderer (e.g. gotrack_cv.RaycastRenderer), "
                           f"got {type(model_or_renderer).__name__}")


def render_mask(model, camera: Camera, pose) -> np.ndarray:
    """(H, W) bool silhouette of ``model`` (an ObjectModel or a renderer) at ``pose``, full frame
    (only the object's image box is ray-cast)."""
    return as_renderer(model).render(as_pose(pose), camera, roi=True).mask


def draw_pose(image, model, camera: Camera, pose, color=(0, 255, 0), axes: bool = True,
              fill_alpha: float = 0.0, thickness: int = 2) -> np.ndarray:
    """Silhouette contour of ``model`` at 4x4 ``pose`` (+ axes of half the model diameter, + a
    translucent fill of opacity ``fill_alpha`` in [0, 1]).  ``model``: the
    :class:`~gotrack_cv.core.model.ObjectModel` (its ray-casting renderer is built on the first
    call and reused), or a renderer of it, e.g. :class:`~gotrack_cv.core.render.RaycastRenderer`.

    ``pose`` None, non-finite, or with the model centre behind the camera: the image is returned
    with a small red "no pose" note instead.
    """
    img = _canvas(image, camera=camera)
    renderer = as_renderer(model)
    color = _color(color)
    if not 0.0 <= fill_alpha <= 1.0:
        raise InvalidInputError(f"fill_alpha: expected a value in [0, 1], got {fill_alpha!r}")
    T = None
    if pose is not None:
        arr = np.asarray(pose)
        if arr.dtype.kind not in "fc" or np.isfinite(arr).all():
            T = as_pose(pose)
    if T is None or transform_points(T, renderer.model.center)[0, 2] <= 0:
        _text(img, "no pose", (8, img.shape[0] - 10), 0.5, (0, 0, 255))
        return img
    mask = render_mask(renderer, camera, T)
    if fill_alpha > 0:
        img[mask] = ((1 - fill_alpha) * img[mask] + fill_alpha * np.array(color)).round().astype(np.uint8)
    img = draw_contour(img, mask, color, thickness)
    if axes:
        img = draw_axes(img, camera, T, 0.5 * renderer.model.diameter, thickness)
    return img


def draw_status(image, text_lines, ok: bool = True) -> np.ndarray:
    """Text box in the top-left corner: green text when ``ok`` else red (e.g. "score 0.93")."""
    img = _canvas(image)
    lines = [text_lines] if isinstance(text_lines, str) else list(text_lines)
    if not lines or not all(isinstance(t, str) for t in lines):
        raise InvalidInputError(f"text_lines: expected a string or a non-empty list of strings, got {text_lines!r}")
    scale = max(0.4, img.shape[0] / 1000.0)
    sizes = [cv2.getTextSize(t, FONT, scale, 1)[0] for t in lines]
    lh = max(h for _, h in sizes) + int(8 * scale / 0.4)
    x1 = min(img.shape[1], max(w for w, _ in sizes) + 16)
    y1 = min(img.shape[0], lh * len(lines) + 8)
    color = (0, 220, 0) if ok else (0, 0, 255)
    roi = img[:y1, :x1]
    roi[:] = (0.4 * roi).astype(np.uint8)
    cv2.rectangle(img, (0, 0), (x1 - 1, y1 - 1), color, 1)
    for k, t in enumerate(lines):
        cv2.putText(img, t, (8, 4 + lh * (k + 1) - 4), FONT, scale, color, 1, cv2.LINE_AA)
    return img


# --- flow and panels ------------------------------------------------------------------------
def flow_to_color(flow, max_magnitude: float | None = None) -> np.ndarray:
    """(H, W, 2) flow in px -> (H, W, 3) BGR: hue = direction, saturation = magnitude /
    ``max_magnitude`` (default: the largest finite magnitude); zero flow is white, NaN black."""
    f = np.asarray(flow, dtype=np.float32)
    if f.ndim != 3 or f.shape[2] != 2 or f.size == 0:
        raise InvalidInputError(f"flow: expected shape (H, W, 2), got {np.shape(flow)}")
    bad = ~np.isfinite(f).all(2)
    f = np.where(bad[..., None], 0.0, f).astype(np.float32)
    mag, ang = cv2.cartToPolar(f[..., 0], f[..., 1], angleInDegrees=True)
    if max_magnitude is None:
        max_magnitude = float(mag.max()) or 1.0
    elif not np.isfinite(max_magnitude) or max_magnitude <= 0:
        raise InvalidInputError(f"max_magnitude: expected a positive number, got {max_magnitude!r}")
    hsv = np.empty(f.shape[:2] + (3,), np.uint8)
    hsv[..., 0] = (ang / 2.0).astype(np.uint8) % 180
    hsv[..., 1] = np.clip(mag / max_magnitude * 255.0, 0, 255).astype(np.uint8)
    hsv[..., 2] = np.where(bad, 0, 255)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def template_panel(template_bgr, crop_bgr, visibility=None, flow=None, matches=None,
                   max_lines: int = 50) -> np.ndarray:
    """Labelled side-by-side figure: template | crop [| visibility heat map] [| flow colours].

    All inputs share one (H, W) size: ``visibility`` (H, W) bool or float in [0, 1], ``flow``
    (H, W, 2) px; ``matches`` (a :class:`~gotrack_cv.matchers.Matches`) draws up to ``max_lines``
    evenly subsampled template -> crop lines.  Returns (H + 22, n*W + 4*(n-1), 3).
    """
    tpl = as_bgr(template_bgr, "template_bgr")
    crop = as_bgr(crop_bgr, "crop_bgr")
    H, W = tpl.shape[:2]
    if crop.shape != tpl.shape:
        raise InvalidInputError(f"crop_bgr: expected the template's size {W}x{H}, got {crop.shape[1]}x{crop.shape[0]}")
    panels = [(tpl, "template"), (crop, "image crop")]
    if visibility is not None:
        v = np.asarray(visibility)
        if v.shape != (H, W):
            raise InvalidInputError(f"visibility: expected shape {(H, W)}, got {v.shape}")
        v = np.nan_to_num(v.astype(np.float64), nan=0.0)
        panels.append((cv2.applyColorMap((np.clip(v, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET), "visibility"))
    if flow is not None:
        if np.shape(flow)[:2] != (H, W):
            raise InvalidInputError(f"flow: expected shape {(H, W, 2)}, got {np.shape(flow)}")
        panels.append((flow_to_color(flow), "flow"))
    gap, top = 4, 22
    out = np.full((H + top, len(panels) * (W + gap) - gap, 3), 32, np.uint8)
    for k, (p, label) in enumerate(panels):
        x = k * (W + gap)
        out[top:, x:x + W] = p
        _text(out, label, (x + 4, 16), 0.5)
    if matches is not None and len(matches):
        t_xy, c_xy = np.asarray(matches.template_xy, float), np.asarray(matches.crop_xy, float)
        if t_xy.shape != c_xy.shape or t_xy.ndim != 2 or t_xy.shape[1] != 2:
            raise InvalidInputError(f"matches: template_xy and crop_xy must both be (N, 2), got "
                                    f"{t_xy.shape} and {c_xy.shape}")
        idx = np.unique(np.linspace(0, len(t_xy) - 1, min(len(t_xy), _positive_int(max_lines, "max_lines"))).round())
        cols = cv2.applyColorMap(np.linspace(0, 255, len(idx)).astype(np.uint8)[:, None], cv2.COLORMAP_HSV)[:, 0]
        for j, c in zip(idx.astype(int), cols):
            a, b = t_xy[j] + (0, top), c_xy[j] + (W + gap, top)
            c = tuple(int(v) for v in c)
            cv2.line(out, _ipts(a)[0, 0], _ipts(b)[0, 0], c, 1, cv2.LINE_AA)
            cv2.circle(out, _ipts(a)[0, 0], 2, c, -1, cv2.LINE_AA)
            cv2.circle(out, _ipts(b)[0, 0], 2, c, -1, cv2.LINE_AA)
    return out


def contact_sheet(images: Sequence, cols: int = 4, width: int = 320, labels: Sequence[str] | None = None) -> np.ndarray:
    """Tile images into rows of ``cols`` cells ``width`` px wide (aspect kept, tiles resized).

    Returns (sum of row heights, min(cols, N) * width, 3); ``labels`` (N strings) are written
    in each tile's corner.
    """
    imgs = [as_bgr(im, f"images[{i}]") for i, im in enumerate(images)]
    if not imgs:
        raise InvalidInputError("images: expected at least one image")
    cols, width = _positive_int(cols, "cols"), _positive_int(width, "width")
    if labels is not None and len(labels) != len(imgs):
        raise InvalidInputError(f"labels: expected {len(imgs)} labels, got {len(labels)}")
    tiles = []
    for i, im in enumerate(imgs):
        h = max(1, round(im.shape[0] * width / im.shape[1]))
        t = cv2.resize(im, (width, h), interpolation=cv2.INTER_AREA if width < im.shape[1] else cv2.INTER_LINEAR)
        if labels is not None:
            _text(t, str(labels[i]), (6, 18), 0.5)
        tiles.append(t)
    n = min(cols, len(tiles))
    rows = []
    for r in range(0, len(tiles), n):
        row = tiles[r:r + n]
        rh = max(t.shape[0] for t in row)
        canvas = np.full((rh, n * width, 3), 32, np.uint8)
        for k, t in enumerate(row):
            canvas[:t.shape[0], k * width:(k + 1) * width] = t
        rows.append(canvas)
    return np.vstack(rows)


def frame_status(i: int, ok: bool, score: float, event: str = "") -> str:
    """The status line of a tracked frame: ``frame 12  ok  q=0.83  registration``."""
    return f"frame {i}  {'ok' if ok else 'LOST'}  q={score:.2f}" + (f"  {event}" if event else "")
