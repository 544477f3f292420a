"""The cues' visibility hook: where other objects hide one object's cue samples in a frame.

Every cue (:class:`~gotrack_cv.cues.base.Modality`) has a ``cover`` attribute, None by default:
any object with ``hides(uv, dist) -> (N,) bool`` (image points ``uv`` (N, 2) at distances ``dist``
(N,) from the camera centre, model units: which lie behind another object).  The region cue
leaves out the correspondence lines it hides (:func:`uncovered_lines`, in
``RegionModality._lines_at``), the edge cue the contour samples whose search line it hides
(:func:`hidden_samples`, in ``EdgeModality.contour`` / ``visible_share``).
:class:`~gotrack_cv.tracking.multi.MultiTracker` sets a :class:`Cover` of the nearer objects on
each object's cues before fitting it.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from ..core.geometry import transform_points

# a Cover grows the other objects' outlines by this many px: cue samples next to them see them too
COVER_GROW_PX = 4


class Cover:
    """Where other objects hide one object in one frame: over the object's image ``box`` (x0, y0,
    x1, y1), the distance from the camera centre of the nearest of ``outlines`` ((M, 2) pixels of
    another object's silhouette outline in order, its centre's distance; :func:`_outline`), each
    filled and grown by :data:`COVER_GROW_PX` px.  :meth:`hides` tells which image points of the
    object lie behind one of them.  An occluder is taken at its centre's distance: objects do not
    interpenetrate, so the one in front is nearer everywhere they overlap."""

    def __init__(self, outlines, box):
        x0, y0, x1, y1 = box
        self.origin = np.array([x0, y0], np.float64)
        self.depth = np.full((y1 - y0, x1 - x0), np.inf, np.float32)
        for px, dist in outlines:
            poly = [np.round(px - self.origin).astype(np.int32)]
            m = np.zeros(self.depth.shape, np.uint8)
            cv2.fillPoly(m, poly, 1)
            cv2.polylines(m, poly, True, 1, thickness=2 * COVER_GROW_PX + 1)
            self.depth[m > 0] = np.minimum(self.depth[m > 0], dist)

    def hides(self, uv, dist) -> np.ndarray:
        """(N,) bool: image points ``uv`` (N, 2) at distances ``dist`` (N,) from the camera centre
        (model units) lie behind an occluder."""
        uv = np.asarray(uv).reshape(-1, 2)
        x, y = np.floor(uv[:, 0] - self.origin[0]).astype(np.intp), np.floor(uv[:, 1] - self.origin[1]).astype(np.intp)
        H, W = self.depth.shape
        inside = (x >= 0) & (y >= 0) & (x < W) & (y < H)
        return inside & (self.depth[np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)] < dist)


def uncovered_lines(cover, ln, pose, band_px: float):
    """The region cue's lines ``ln`` (``_Lines`` at ``pose``) without those ``cover`` hides at
    their centre or at the inner end of the band its colour statistics come from (``band_px`` crop
    px in, or the object's own extent); ``ln`` itself when nothing is hidden (or ``cover`` / ``ln``
    is None), None when fewer than 8 lines remain."""
    if ln is None or cover is None:
        return ln
    dist = np.linalg.norm(transform_points(pose, ln.X), axis=1)
    shares = np.array([0.0, 1.0])[:, None, None]
    probes = (ln.c[None] - shares * np.minimum(ln.fg, band_px)[None, :, None] * ln.n[None]).reshape(-1, 2)
    hidden = cover.hides(ln.crop.crop_to_image(probes), np.tile(dist, len(shares))).reshape(len(shares), -1)
    keep = ~hidden.any(0)
    if keep.all():
        return ln
    if keep.sum() < 8:
        return None
    return replace(ln, X=ln.X[keep], c=ln.c[keep], n=ln.n[keep], fg=ln.fg[keep], bg=ln.bg[keep])


def hidden_samples(cover, edges, pose, X, N) -> np.ndarray:
    """(N,) bool: the edge cue's (``edges``) contour samples ``X``, ``N`` at ``pose`` whose search
    line (``search`` px either way at scale 1) ``cover`` hides somewhere."""
    P, uv, n = edges._project(pose, X, N)
    dist = np.linalg.norm(P, axis=1)
    keep = np.ones(len(X), bool)
    for k in (-edges.params.search, 0, edges.params.search):
        keep &= ~cover.hides(uv + k * n, dist)
    return ~keep
