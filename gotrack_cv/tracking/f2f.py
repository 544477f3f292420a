"""Frame-to-frame point tracks for the tracker (docs/METHOD.md, section Tracking).

A :class:`PointTracks` holds model points ``X`` (3D, model units), the image pixel ``x`` where each
was seen in the last frame and its surface normal.  They are seeded from the model at a pose
(:func:`seed_tracks`: corners of the *frame* inside the model's silhouette, lifted to 3D by casting
one ray per corner into the mesh, so a grey CAD model of a textured object works), moved to the next
frame by sparse pyramidal Lucas-Kanade with a forward-backward check (:func:`lk_moves`) or by a
dense flow backend on a virtual crop (:func:`dense_moves`), and fitted with
:func:`gotrack_cv.fit.optimize.fit`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.imgops import sample_bilinear
from ..core.crop import make_crop
from ..core.geometry import invert
from ..cues.base import Frame  # noqa: F401 (the tracker's frames are the cues' frames)

# a corner's surface must face the camera by at least this cosine (grazing points are unstable)
MIN_FACING = 0.15
# silhouette erosion before picking corners (px): keeps background corners off the object's points
EDGE_MARGIN_PX = 8


@dataclass
class PointTracks:
    """``X`` (N, 3) model points, ``x`` (N, 2) their pixels in the last frame, ``normals`` (N, 3)
    model-frame surface normals, ``age`` (N,) frames each has been tracked (None: all 0)."""

    X: np.ndarray
    x: np.ndarray
    normals: np.ndarray
    age: np.ndarray | None = None

    def __post_init__(self):
        if self.age is None:
            self.age = np.zeros(len(self.X), np.int32)

    def __len__(self) -> int:
        return len(self.X)

    @staticmethod
    def empty() -> "PointTracks":
        return PointTracks(np.zeros((0, 3)), np.zeros((0, 2), np.float32), np.zeros((0, 3)))

    def subset(self, keep) -> "PointTracks":
        return PointTracks(self.X[keep], self.x[keep], self.normals[keep], self.age[keep])

    def moved(self, keep, x) -> "PointTracks":
        """The tracks ``keep`` (indices) at their new pixels ``x[keep]``, one frame older."""
        return PointTracks(self.X[keep], x[keep], self.normals[keep], self.age[keep] + 1)

    def weights(self, probation: int) -> np.ndarray:
        """(N,) fit weights: a new point counts fully only after ``probation`` frames (one seeded
        on an occluder inside the silhouette is dropped as an outlier before it can pull the pose)."""
        return np.minimum(1.0, (self.age + 1.0) / max(probation, 1))

    def concat(self, other: "PointTracks") -> "PointTracks":
        return PointTracks(np.vstack([self.X, other.X]), np.vstack([self.x, other.x]).astype(np.float32),
                           np.vstack([self.normals, other.normals]), np.concatenate([self.age, other.age]))


def cast(scene, pose, camera: Camera, uv, min_facing: float = MIN_FACING):
    """Rays through pixels ``uv`` (N, 2) into an ``open3d`` RaycastingScene of a model at ``pose``:
    (hit (N,) bool, distance along the unit camera ray (N,), model points (N, 3), model normals (N, 3));
    hits on surfaces seen at a cosine below ``min_facing`` do not count."""
    import open3d as o3d

    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    d_cam = np.hstack([camera.normalized(uv), np.ones((len(uv), 1))])
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    Tinv = invert(pose)
    d = d_cam @ Tinv[:3, :3].T
    rays = np.hstack([np.broadcast_to(Tinv[:3, 3], d.shape), d]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = ans["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    t = np.where(hit, t, np.inf)
    n = ans["primitive_normals"].numpy().astype(np.float64)
    facing = -(n * d).sum(1)
    n[facing < 0] *= -1  # open3d's face normal follows the winding: turn it towards the camera
    hit &= np.abs(facing) >= min_facing
    X = Tinv[:3, 3] + d * np.where(hit, t, 0.0)[:, None]
    return hit, t, X, n


def occluded(uv, t, occluders, camera: Camera) -> np.ndarray:
    """(N,) bool: pixels ``uv`` at ray distance ``t`` hidden behind one of ``occluders`` ((scene, pose)
    pairs of the other objects)."""
    hidden = np.zeros(len(uv), bool)
    for scene, pose in occluders:
        _, t_o, _, _ = cast(scene, pose, camera, uv)
        hidden |= t_o < t
    return hidden


def facing_camera(tracks: PointTracks, pose) -> np.ndarray:
    """(N,) bool: the tracks' surface still faces the camera at ``pose`` (self-occlusion proxy)."""
    P = tracks.X @ pose[:3, :3].T + pose[:3, 3]
    n = tracks.normals @ pose[:3, :3].T
    return -(n * P).sum(1) >= MIN_FACING * np.linalg.norm(P, axis=1)


def silhouette_grid(scene, model, pose, camera: Camera, step: int, pad: float = 0.0):
    """The model's silhouette at ``pose`` sampled by one ray every ``step`` px over its image box:
    (mask (h, w) bool on that grid, (x0, y0) of the grid's first sample), or None out of view."""
    roi = object_roi(model, pose, camera, pad + step)
    if roi is None:
        return None
    x0, y0, x1, y1 = roi
    us, vs = np.arange(x0, x1, step, dtype=np.float64), np.arange(y0, y1, step, dtype=np.float64)
    uv = np.stack(np.meshgrid(us, vs), -1).reshape(-1, 2)
    hit = cast(scene, pose, camera, uv, 0.0)[0]
    return hit.reshape(len(vs), len(us)), (x0, y0)


def seed_tracks(scene, model, pose, camera: Camera, grey, n: int, existing: np.ndarray | None = None,
                occluders=(), step: int = 4) -> PointTracks:
    """Up to ``n`` new tracks at ``pose``: ``cv2.goodFeaturesToTrack`` corners of the frame ``grey``
    inside the model's silhouette (ray-cast every ``step`` px, eroded by :data:`EDGE_MARGIN_PX`),
    spread out (and away from ``existing`` pixels), lifted to 3D by casting one ray per corner."""
    g = silhouette_grid(scene, model, pose, camera, step) if n > 0 else None
    if g is None or not g[0].any():
        return PointTracks.empty()
    grid, (x0, y0) = g
    h, w = grid.shape
    mask = cv2.resize(grid.astype(np.uint8), (w * step, h * step), interpolation=cv2.INTER_NEAREST)
    mask = mask[: camera.height - y0, : camera.width - x0]
    mask = cv2.erode(mask, np.ones((2 * EDGE_MARGIN_PX + 1,) * 2, np.uint8))
    area = int(mask.sum())
    if area == 0:
        return PointTracks.empty()
    spacing = max(3.0, 0.6 * np.sqrt(area / n))
    if existing is not None and len(existing):
        r = max(int(spacing), 2)
        for u, v in np.round(existing).astype(int):
            cv2.circle(mask, (int(u) - x0, int(v) - y0), r, 0, -1)
    sub = grey[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]]
    corners = cv2.goodFeaturesToTrack(sub, int(n), 0.01, spacing, mask=mask, blockSize=5)
    if corners is None:
        return PointTracks.empty()
    uv = corners.reshape(-1, 2).astype(np.float64) + [x0, y0]
    hit, t, X, nrm = cast(scene, pose, camera, uv)
    if occluders:
        hit &= ~occluded(uv, t, occluders, camera)
    return PointTracks(X[hit], uv[hit].astype(np.float32), nrm[hit])


def object_roi(model, pose, camera: Camera, pad: float) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) image box of the model's bounding sphere at ``pose`` grown by ``pad`` px,
    clipped to the image; None when it is off the image or behind the camera."""
    c = pose[:3, :3] @ model.center + pose[:3, 3]
    if c[2] <= model.radius * 1.0001:
        return (0, 0, camera.width, camera.height) if c[2] > 0 else None
    uv = camera.project(c[None])[0]
    r = model.radius * max(camera.K[0, 0], camera.K[1, 1]) / (c[2] - model.radius) + pad
    x0, y0 = int(max(np.floor(uv[0] - r), 0)), int(max(np.floor(uv[1] - r), 0))
    x1, y1 = int(min(np.ceil(uv[0] + r), camera.width)), int(min(np.ceil(uv[1] + r), camera.height))
    return (x0, y0, x1, y1) if x1 - x0 >= 8 and y1 - y0 >= 8 else None


def union_roi(a, b):
    """The box (x0, y0, x1, y1) around boxes ``a`` and ``b`` (either None: the other)."""
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def lk_moves(prev, cur, x, roi, window: int, levels: int, fb_px: float, guess=None):
    """Pyramidal Lucas-Kanade of pixels ``x`` (N, 2) from ``prev`` to ``cur`` (grey) inside ``roi``
    (x0, y0, x1, y1), forward then backward: (moved (N, 2) float32, good (N,) bool where both
    directions converged and the round trip returns within ``fb_px``; ``fb_px`` 0: forward only).
    ``guess`` (N, 2): where the points are predicted in ``cur`` (the search starts there: a motion
    prediction widens the basin beyond the pyramid's reach)."""
    x = np.asarray(x, np.float32).reshape(-1, 2)
    if not len(x) or roi is None:
        return x.copy(), np.zeros(len(x), bool)
    x0, y0, x1, y1 = roi
    a, b = prev[y0:y1, x0:x1], cur[y0:y1, x0:x1]
    o = np.float32([x0, y0])
    p0 = np.ascontiguousarray(x - o)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
    if guess is None:
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(window, window), maxLevel=levels, criteria=crit)
    else:
        p1 = np.ascontiguousarray(np.asarray(guess, np.float32).reshape(-1, 2) - o)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, p1, winSize=(window, window), maxLevel=levels, criteria=crit,
                                              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    good = st1[:, 0] == 1
    if fb_px > 0:
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, winSize=(window, window), maxLevel=levels, criteria=crit)
        good &= (st2[:, 0] == 1) & (np.linalg.norm(back - p0, axis=1) < fb_px)
    moved = p1 + o
    inside = (moved[:, 0] >= 0) & (moved[:, 1] >= 0) & (moved[:, 0] <= cur.shape[1] - 1) & (moved[:, 1] <= cur.shape[0] - 1)
    return moved, good & inside


def dense_moves(flow, model, pose, camera: Camera, prev, cur, x, size: int, margin: float):
    """Pixels ``x`` moved by a dense flow backend run on a ``size`` px virtual crop at ``pose``
    (both frames warped into it): (moved (N, 2), good (N,) bool: inside the crop)."""
    V = make_crop(model, pose, camera, size, margin)
    a, b = V.warp(prev), V.warp(cur)
    uv = V.image_to_crop(x).astype(np.float32)
    f = flow.calc(a, b)
    moved = V.crop_to_image(uv + sample_bilinear(f, uv[:, 0], uv[:, 1])).astype(np.float32)
    good = (uv >= 0).all(1) & (uv[:, 0] <= size - 1) & (uv[:, 1] <= size - 1) & np.isfinite(moved).all(1)
    return moved, good


def pinhole_pixels(camera: Camera, x) -> np.ndarray:
    """Pixels of a distorted camera mapped to its distortion-free pinhole ``K`` (identity without
    distortion), for the pinhole point fit."""
    x = np.asarray(x, np.float64).reshape(-1, 2)
    if camera.dist is None:
        return x
    return camera.normalized(x) * np.diag(camera.K)[:2] + camera.K[:2, 2]
