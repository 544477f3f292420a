"""2D boxes ``(x, y, w, h)`` in pixels, as OpenCV's 2D trackers, ``cv2.selectROI`` and detectors
use them: the box of an object at a pose, how much of a box lies inside the image, and the check
of a box given as input (:func:`validate_box`).

Pixel convention as in :mod:`gotrack_cv.core.camera` (the centre of the top-left pixel is
(0, 0)); a box ``(x, y, w, h)`` covers pixels ``x .. x + w - 1`` and ``y .. y + h - 1``, as a
``cv2.Rect`` does.
"""
from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .errors import InvalidInputError, InvalidTypeError
from .geometry import as_pose, transform_points


def box_from_pose(model, camera, pose, clip: bool = True) -> tuple[int, int, int, int] | None:
    """The object's 2D box ``(x, y, w, h)`` (ints, as ``cv2.boundingRect``) at ``pose``: the pixels
    its mesh vertices in front of the camera project to (``camera.project``, distortion included).

    ``clip``: the box of the part inside the image (the projection's convex hull cut by the image).  ``None`` when no vertex is in front of the camera, or
    (``clip``) when the object lies entirely outside the image."""
    T = as_pose(pose)
    P = transform_points(T, np.asarray(model.vertices, dtype=np.float64))
    P = P[P[:, 2] > 1e-9 * max(float(model.diameter), 1e-12)]
    if len(P) == 0:
        return None
    uv = camera.project(P)
    uv = uv[np.isfinite(uv).all(1)]
    if len(uv) == 0:
        return None
    W, H = camera.width - 1.0, camera.height - 1.0  # centres of the last column and row
    if clip and ((uv.min(0) < -0.5).any() or (uv.max(0) > [W + 0.5, H + 0.5]).any()):
        # the part inside the image: the projected points' convex hull cut by the image rectangle
        image = np.array([[-0.5, -0.5], [W + 0.5, -0.5], [W + 0.5, H + 0.5], [-0.5, H + 0.5]], np.float32)
        hull = cv2.convexHull(uv.astype(np.float32))
        area, inside = cv2.intersectConvexConvex(hull, image)
        if area <= 0 or inside is None:
            return None
        uv = inside.reshape(-1, 2).astype(np.float64)
    (x0, y0), (x1, y1) = np.floor(uv.min(0) + 0.5), np.floor(uv.max(0) + 0.5)  # first and last pixel covered
    if clip:
        x0, y0, x1, y1 = max(x0, 0.0), max(y0, 0.0), min(x1, W), min(y1, H)
    return int(x0), int(y0), int(x1 - x0 + 1), int(y1 - y0 + 1)


def inside_fraction(box, width: int, height: int) -> float:
    """Share of the area of ``box`` (x, y, w, h; w, h > 0) that lies inside a ``width`` x ``height`` image."""
    x, y, w, h = (float(v) for v in box)
    iw = max(0.0, min(x + w, float(width)) - max(x, 0.0))
    ih = max(0.0, min(y + h, float(height)) - max(y, 0.0))
    return iw * ih / max(w * h, 1e-12)


def box_agreement(a, b) -> float:
    """How well box ``a`` (x, y, w, h) stands for box ``b``: the smaller of their areas' ratio (<= 1)
    and 1 - their centres' distance over ``b``'s larger side (0 when ``a`` is None or they are far apart).
    A pose whose object box is 3 times too large or lies half a box off is not the box's object
    (a jittered or occluded box still agrees at 0.5-0.9)."""
    if a is None:
        return 0.0
    ax, ay, aw, ah = (float(v) for v in a)
    bx, by, bw, bh = (float(v) for v in b)
    ratio = min(aw * ah, bw * bh) / max(aw * ah, bw * bh, 1e-12)
    d = np.hypot(ax + aw / 2 - bx - bw / 2, ay + ah / 2 - by - bh / 2) / max(bw, bh, 1e-12)
    return float(max(0.0, min(ratio, 1.0 - d)))


MAX_BOX_FACTOR = 4.0  # a box side larger than this many image sides is refused
MIN_BOX_PX = 4.0  # a box side smaller than this (px) is refused: no pose can be read from it
MIN_BOX_INSIDE = 0.5  # a box with less than this share of its area inside the image is refused


def validate_box(box, camera: Camera) -> tuple[float, float, float, float]:
    """``box`` as (x, y, w, h) floats; raises :class:`InvalidInputError` naming ``box`` when it is
    not 4 finite numbers, has no area, lies entirely outside the image, or is more than
    ``MAX_BOX_FACTOR`` times the image's size, has a side under ``MIN_BOX_PX``, or has less than
    ``MIN_BOX_INSIDE`` of its area inside the image."""
    try:
        b = np.asarray(box, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"box: expected 4 numbers (x, y, w, h), got {box!r}") from exc
    if b.size != 4:
        raise InvalidInputError(f"box: expected 4 numbers (x, y, w, h), got {b.size}: {box!r}")
    if not np.isfinite(b).all():
        raise InvalidInputError(f"box: contains NaN or infinite values: {box!r}")
    x, y, w, h = (float(v) for v in b)
    if w <= 0 or h <= 0:
        raise InvalidInputError(f"box: width and height must be positive, got w={w:g}, h={h:g}")
    if x >= camera.width or y >= camera.height or x + w <= 0 or y + h <= 0:
        raise InvalidInputError(f"box: ({x:g}, {y:g}, {w:g}, {h:g}) lies outside the "
                                f"{camera.width}x{camera.height} image")
    if w > MAX_BOX_FACTOR * camera.width or h > MAX_BOX_FACTOR * camera.height:
        raise InvalidInputError(f"box: {w:g} x {h:g} px is more than {MAX_BOX_FACTOR:g} times the "
                                f"{camera.width}x{camera.height} image (an object that close has no usable pose)")
    if min(w, h) < MIN_BOX_PX:
        raise InvalidInputError(f"box: {w:g} x {h:g} px is too small to estimate a pose from (need at least "
                                f"{MIN_BOX_PX:g} px a side)")
    inside = inside_fraction((x, y, w, h), camera.width, camera.height)
    if inside < MIN_BOX_INSIDE:
        raise InvalidInputError(f"box: only {100 * inside:.0f} % of ({x:g}, {y:g}, {w:g}, {h:g}) lies inside the "
                                f"{camera.width}x{camera.height} image (need {100 * MIN_BOX_INSIDE:.0f} %): give the "
                                "object's box in this image")
    return x, y, w, h
