"""Tracking sequences that move like real ones (docs/METHOD.md, section Tracking; FIELD_NOTES,
"Motion in real tracking sequences").

RBOT's sequences (Tjaden et al., TPAMI 2019) move a mean 6.2-6.5 mm and 2.2 deg per frame at
450-650 mm, with about three bursts per 200 frames that peak at 15 mm / 5 deg.  A benchmark whose
objects drift 1 % of their diameter per frame never sees the failures hand-held video produces, so
:func:`rbot_trajectory` draws trajectories with those statistics (and a ``speed`` factor for the
x2 set), and :func:`rbot_sequence` renders them over a drifting real photo with RBOT's variants
(``regular``, ``dynamic_light``, ``noisy``, ``occlusion`` by a hand-like occluder) and the
domain gap of :mod:`gotrack_cv.data.domain_gap`.

Everything is deterministic per seed; units follow the model (mm for the built-in and LM-O meshes).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.geometry import pose_from_rt
from ..core.render import Light, RaycastRenderer
from .domain_gap import GapRenderer
from .images import PHOTOS, photo
from .synthetic import Corruption, SceneRenderer, composite, rbot_camera

MOTION_VARIANTS = ("regular", "dynamic_light", "noisy", "occlusion", "domain_gap")


@dataclass
class MotionParams:
    """Statistics of :func:`rbot_trajectory` (model units per frame: mm for mm meshes)."""

    trans_mean: float = 6.35          # mean translation of the object's centre per frame
    rot_mean_deg: float = 2.2         # mean rotation per frame (deg)
    bursts_per_200: float = 3.0       # fast-motion bursts per 200 frames
    burst_trans: float = 15.0         # a burst's peak translation per frame ...
    burst_rot_deg: float = 5.0        # ... and rotation per frame (deg)
    burst_frames: float = 2.5         # a burst's width (Gaussian sigma, frames)
    distance: tuple = (450.0, 650.0)  # range of the object's distance from the camera
    speed: float = 1.0                # every speed above times this (2: the x2 motion set)


def _profile(n: int, mean: float, peak: float, bursts: np.ndarray, width: float, rng) -> np.ndarray:
    """(n,) per-frame magnitudes: a slowly varying base plus Gaussian bursts that peak at ``peak``,
    scaled so that the mean is ``mean``."""
    t = np.arange(n, dtype=np.float64)
    f = rng.uniform(0.01, 0.05, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    base = 1.0 + 0.3 * np.sin(2 * np.pi * f[:, None] * t + ph[:, None]).mean(0) * np.sqrt(3)
    bump = np.zeros(n) if not len(bursts) else np.max(
        [np.exp(-0.5 * ((t - b) / width) ** 2) for b in bursts], axis=0)
    a = mean
    for _ in range(20):  # fixed point: base level a such that the mean of the profile is ``mean``
        prof = a * base * (1 - bump) + peak * bump
        a *= mean / max(prof.mean(), 1e-12)
    return np.maximum(a * base * (1 - bump) + peak * bump, 0.0)


def _closed_path(rng, half: np.ndarray, n: int = 4096) -> np.ndarray:
    """(n, 3) a smooth closed random curve inside the box ``[-half, half]`` (sums of sinusoids of
    the loop parameter)."""
    u = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = np.zeros((n, 3))
    for k in range(3):
        a = rng.normal(size=3) / np.arange(1, 4)
        ph = rng.uniform(0, 2 * np.pi, 3)
        c = sum(a[j] * np.sin((j + 1) * u + ph[j]) for j in range(3))
        out[:, k] = c / max(np.abs(c).max(), 1e-12) * half[k]
    return out


def rbot_trajectory(model, camera: Camera, n_frames: int, seed: int = 0,
                    params: MotionParams | None = None) -> np.ndarray:
    """(n_frames, 4, 4) model->camera poses with RBOT's motion statistics (:class:`MotionParams`):
    the object's centre runs along a closed random curve inside the view at 450-650 mm with a
    per-frame step drawn from a speed profile with bursts; the object turns about a smoothly
    changing axis by a rotation profile with the same bursts."""
    p = params or MotionParams()
    rng = np.random.default_rng(seed)
    n = int(n_frames)
    n_b = int(round(p.bursts_per_200 * n / 200.0))
    bursts = np.sort(rng.uniform(5, max(n - 5, 6), n_b)) if n_b else np.zeros(0)
    step = _profile(n, p.trans_mean * p.speed, p.burst_trans * p.speed, bursts, p.burst_frames, rng)
    turn = np.radians(_profile(n, p.rot_mean_deg * p.speed, p.burst_rot_deg * p.speed, bursts, p.burst_frames, rng))
    step[0] = turn[0] = 0.0
    z0, z1 = p.distance
    zc = 0.5 * (z0 + z1)
    # lateral room at the nearest distance, keeping the object's bounding sphere inside the image
    half_xy = np.array([camera.width, camera.height]) * 0.5 * z0 / np.diag(camera.K)[:2] - model.radius
    half = np.r_[np.maximum(0.75 * half_xy, 0.05 * model.diameter), 0.5 * (z1 - z0)]
    path = _closed_path(rng, half)
    path[:, 2] += zc
    centres = _walk(path, step, rng)
    return _poses(_rotations(rng, turn), centres, model.center)


def _walk(path: np.ndarray, step: np.ndarray, rng, start: float | None = None) -> np.ndarray:
    """(n, 3) points along the closed polyline ``path``, ``step[i]`` (arc length) apart, from
    ``start`` (a share of the loop; None: a random one)."""
    seg = np.linalg.norm(np.diff(np.vstack([path, path[:1]]), axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    s0 = rng.uniform(0, arc[-1]) if start is None else start * arc[-1]
    s = (s0 + np.cumsum(step)) % arc[-1]
    idx = np.searchsorted(arc, s, side="right") - 1
    frac = ((s - arc[idx]) / np.maximum(seg[idx % len(seg)], 1e-12))[:, None]
    return path[idx % len(path)] * (1 - frac) + path[(idx + 1) % len(path)] * frac


def _rotations(rng, turn: np.ndarray) -> np.ndarray:
    """(n, 3, 3) orientations from a random one, turning by ``turn[i]`` rad at frame ``i`` about a
    smoothly changing random axis."""
    n = len(turn)
    t = np.arange(n, dtype=np.float64)
    fa = rng.uniform(0.004, 0.02, (3, 3))
    pa = rng.uniform(0, 2 * np.pi, (3, 3))
    axis = np.stack([np.sin(2 * np.pi * fa[k][:, None] * t + pa[k][:, None]).sum(0) for k in range(3)], 1)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    q = rng.normal(size=4)
    R = _quat_to_R(q / np.linalg.norm(q))
    out = np.empty((n, 3, 3))
    for i in range(n):
        if i:
            R = cv2.Rodrigues(axis[i] * turn[i])[0] @ R
        out[i] = R
    return out


def _poses(Rs, centres, center) -> np.ndarray:
    """(n, 4, 4) model->camera poses with orientations ``Rs`` and the model's ``center`` at ``centres``."""
    return np.stack([pose_from_rt(R, c - R @ center) for R, c in zip(Rs, centres)])


def _quat_to_R(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# the crossing scene's motion: RBOT's bursts and profiles, slower (small objects seen close up)
CROSSING_MOTION = MotionParams(trans_mean=4.0, rot_mean_deg=1.5, burst_trans=9.5, burst_rot_deg=3.4)


def crossing_trajectories(models, camera: Camera, n_frames: int, seed: int = 0,
                          params: MotionParams | None = None, overlap: float = 0.6) -> list[np.ndarray]:
    """Per object (n_frames, 4, 4) model->camera poses of objects that cross and cover one another:
    each swings back and forth across the view in its own lane (lanes side by side in random
    order, at a random slant within 20 deg of the image's rows), at its own depth (in random order
    from ``params.distance[0]`` on, each 0.7 x the sum of the two bounding radii behind the one
    before), starting spread along their lanes, so that objects in neighbouring lanes pass in
    front of one another; neighbouring
    lanes lie ``1 - overlap`` of the two objects' projected bounding radii apart (the front one
    covers part of the other, never all of it).  Speed and rotation follow the profiles of
    :func:`rbot_trajectory` (default :data:`CROSSING_MOTION`: mean 4 mm and 1.5 deg per frame), one
    set of bursts for all objects."""
    p = params or CROSSING_MOTION
    rng = np.random.default_rng(seed)
    n, K = int(n_frames), len(models)
    n_b = int(round(p.bursts_per_200 * n / 200.0))
    bursts = np.sort(rng.uniform(5, max(n - 5, 6), n_b)) if n_b else np.zeros(0)
    r = np.array([m.radius for m in models])
    z, order = np.zeros(K), rng.permutation(K)
    z[order[0]] = p.distance[0]
    for a, b in zip(order, order[1:]):
        z[b] = z[a] + 0.7 * (r[a] + r[b])
    f = float(np.mean(np.diag(camera.K)[:2]))
    rho = f * r / z  # projected bounding radii (px)
    lanes, at = rng.permutation(K), 0.0
    off = np.zeros(K)
    for a, b in zip(lanes, lanes[1:]):
        at += (1 - overlap) * (rho[a] + rho[b])
        off[b] = at
    off -= 0.5 * (off.min() + off.max())
    slant = np.radians(rng.uniform(-20, 20))
    d, e = np.array([np.cos(slant), np.sin(slant)]), np.array([-np.sin(slant), np.cos(slant)])
    half = np.array([camera.width, camera.height]) * 0.5
    u = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    out = []
    for k, m in enumerate(models):
        step = _profile(n, p.trans_mean * p.speed, p.burst_trans * p.speed, bursts, p.burst_frames, rng)
        turn = np.radians(_profile(n, p.rot_mean_deg * p.speed, p.burst_rot_deg * p.speed, bursts,
                                   p.burst_frames, rng))
        step[0] = turn[0] = 0.0
        # along the lane as far as the bounding disk stays inside the image (px), a little sway across it
        sway = 0.1 * rho[k]
        room = (half - np.abs(off[k] * e) - rho[k] - sway * np.abs(e)) / np.maximum(np.abs(d), 1e-9)
        A = max(0.9 * float(room.min()), rho[k] * 0.2)
        px = (off[k] * e + A * np.cos(u)[:, None] * d + sway * np.sin(2 * u + rng.uniform(0, 2 * np.pi))[:, None] * e)
        path = np.c_[px * z[k] / f, np.full(len(u), z[k])]
        start = (np.flatnonzero(lanes == k)[0] + rng.uniform(0, 0.5)) / K  # spread out, some moving towards each other
        out.append(_poses(_rotations(rng, turn), _walk(path, step, rng, start), m.center))
    return out


def crossing_sequence(models, camera: Camera | None = None, n_frames: int = 150, seed: int = 0,
                      params: MotionParams | None = None):
    """Objects moving along :func:`crossing_trajectories` over a :class:`DriftingBackground`,
    z-buffered together (:func:`~gotrack_cv.data.synthetic.composite`): (frames [n] BGR, poses per
    object [(n, 4, 4)], visible (n, K): the share of each object's silhouette no other covers)."""
    camera = camera or rbot_camera()
    poses = crossing_trajectories(models, camera, n_frames, seed, params)
    bg = DriftingBackground(camera.width, camera.height, seed)
    renderers = [RaycastRenderer(m) for m in models]
    frames, visible = [], []
    for i in range(int(n_frames)):
        img, vis = composite(renderers, camera, [P[i] for P in poses], bg.frame(i))
        frames.append(img)
        visible.append(vis)
    return frames, poses, np.array(visible)


def motion_stats(poses, center) -> dict:
    """Per-frame motion of a trajectory: mean / max translation of the object's ``center`` (model
    units) and mean / max rotation (deg)."""
    c = np.einsum("nij,j->ni", poses[:, :3, :3], np.asarray(center, float)) + poses[:, :3, 3]
    dt = np.linalg.norm(np.diff(c, axis=0), axis=1)
    rel = np.einsum("nij,nkj->nik", poses[1:, :3, :3], poses[:-1, :3, :3])
    dr = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return dict(trans_mean=float(dt.mean()), trans_max=float(dt.max()), rot_mean=float(dr.mean()),
                rot_max=float(dr.max()), distance_mean=float(c[:, 2].mean()))


class DriftingBackground:
    """A real photo seen by a slowly panning and zooming camera: ``frame(i)`` is the ``width`` x
    ``height`` view at frame ``i`` (drifts ~1 px per frame)."""

    def __init__(self, width: int, height: int, seed: int = 0, name: str | None = None):
        rng = np.random.default_rng(seed)
        img = photo(name or PHOTOS[seed % 9])
        s = max(width / img.shape[1], height / img.shape[0]) * 1.5
        self.img = cv2.resize(img, (int(np.ceil(img.shape[1] * s)), int(np.ceil(img.shape[0] * s))),
                              interpolation=cv2.INTER_AREA)
        self.size = (width, height)
        self.room = np.array([self.img.shape[1] - width, self.img.shape[0] - height], np.float64)
        self.freq = rng.uniform(0.002, 0.006, 2)
        self.phase = rng.uniform(0, 2 * np.pi, 2)

    def frame(self, i: int) -> np.ndarray:
        x, y = self.room * (0.5 + 0.45 * np.sin(2 * np.pi * self.freq * i + self.phase))
        M = np.float32([[1, 0, -x], [0, 1, -y]])
        return cv2.warpAffine(self.img, M, self.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


class HandOccluder:
    """A hand-like occluder (skin-coloured palm and five fingers, shaded, with texture noise) that
    sweeps in and out over the object: ``__call__(img, mask, index, center, radius_px)`` returns
    (image, visible mask) with the hand drawn in front."""

    def __init__(self, seed: int = 0, period: float = 70.0):
        self.rng = np.random.default_rng(seed)
        self.skin = np.array([95, 135, 190], np.float32) * self.rng.uniform(0.8, 1.15, 3)
        self.period, self.phase = period, self.rng.uniform(0, 2 * np.pi)
        self.side = self.rng.uniform(0, 2 * np.pi)
        self.noise = cv2.GaussianBlur(self.rng.normal(0, 1, (512, 640)).astype(np.float32), (0, 0), 2.0)

    def shape(self, h: int, w: int, index: int, center, radius_px: float) -> np.ndarray:
        """(h, w) uint8 mask of the hand at frame ``index`` near an object at ``center`` (px)."""
        a = 2 * np.pi * index / self.period + self.phase
        side = self.side + 0.4 * np.sin(0.5 * a)
        d = np.array([np.cos(side), np.sin(side)])        # the hand reaches in from this direction
        reach = radius_px * (1.9 - 1.6 * max(np.sin(a), 0.0))  # out of view, then over ~half the object
        palm = np.asarray(center, float) + d * (reach + 0.55 * radius_px)
        m = np.zeros((h, w), np.uint8)
        L = radius_px
        ang = np.degrees(np.arctan2(d[1], d[0]))
        cv2.ellipse(m, tuple(int(v) for v in palm), (int(0.5 * L), int(0.42 * L)), ang, 0, 360, 1, -1)
        perp = np.array([-d[1], d[0]])
        for k, (off, length) in enumerate(((-0.3, 0.85), (-0.1, 0.95), (0.1, 0.9), (0.3, 0.75))):
            base = palm - d * 0.35 * L + perp * off * L
            tip = base - d * length * L + perp * 0.05 * (k - 1.5) * L * np.sin(a)
            cv2.line(m, tuple(int(v) for v in base), tuple(int(v) for v in tip), 1, max(int(0.16 * L), 2), cv2.LINE_AA)
        thumb = palm + perp * 0.45 * L
        cv2.line(m, tuple(int(v) for v in thumb), tuple(int(v) for v in thumb + (perp * 0.45 - d * 0.35) * L), 1,
                 max(int(0.18 * L), 2), cv2.LINE_AA)
        return m

    def __call__(self, img, mask, index: int, center, radius_px: float):
        h, w = mask.shape
        m = self.shape(h, w, index, center, radius_px)
        if not m.any():
            return img, mask
        shade = cv2.GaussianBlur(m.astype(np.float32), (0, 0), max(radius_px * 0.08, 1.0))
        noise = cv2.resize(self.noise, (w, h))
        skin = self.skin[None, None] * (0.6 + 0.4 * shade[..., None]) + 6.0 * noise[..., None]
        out = np.where(m[..., None] > 0, np.clip(skin, 0, 255), img).astype(np.uint8)
        return out, mask & (m == 0)


def _light(i: int, phase: float) -> Light:
    """RBOT's dynamic light: a key light circling the object with a changing ambient."""
    a = phase + 0.08 * i
    return Light(direction=(np.cos(a), np.sin(a) * 0.7, -0.7), ambient=0.2 + 0.2 * np.sin(0.045 * i + phase),
                 diffuse=0.85)


def rbot_sequence(model, camera: Camera | None = None, n_frames: int = 200, seed: int = 0,
                  variant: str = "regular", params: MotionParams | None = None):
    """Yield :class:`~gotrack_cv.data.synthetic.Frame` objects of ``model`` moving along
    :func:`rbot_trajectory` over a :class:`DriftingBackground`, in one of :data:`MOTION_VARIANTS`:
    ``regular``; ``dynamic_light`` (a circling key light, changing ambient); ``noisy`` (Gaussian
    noise 12 grey levels and blur 1.2 px); ``occlusion`` (a :class:`HandOccluder` sweeping in and
    out); ``domain_gap`` (:class:`~gotrack_cv.data.domain_gap.GapRenderer`: colour jitter, Phong
    shading, clutter)."""
    if variant not in MOTION_VARIANTS:
        raise ValueError(f"variant: expected one of {MOTION_VARIANTS}, got {variant!r}")
    camera = camera or rbot_camera()
    poses = rbot_trajectory(model, camera, n_frames, seed, params)
    bg = DriftingBackground(camera.width, camera.height, seed)
    phase = np.random.default_rng(seed + 1).uniform(0, 2 * np.pi)
    if variant == "domain_gap":
        gap = GapRenderer(model, camera, seed=seed)
        for i, T in enumerate(poses):
            gap.rng = np.random.default_rng(seed)  # the same colour jitter and clutter every frame
            yield gap.frame(T, bg.frame(i), index=i)
        return
    scene = SceneRenderer(model, camera, seed, renderer=RaycastRenderer(model))
    hand = HandOccluder(seed) if variant == "occlusion" else None
    corruption = Corruption(noise=12.0, blur=1.2) if variant == "noisy" else Corruption()
    for i, T in enumerate(poses):
        light = _light(i, phase) if variant == "dynamic_light" else None
        occ = None
        if hand is not None:
            c = T[:3, :3] @ model.center + T[:3, 3]
            uv = camera.project(c[None])[0]
            r_px = model.radius * camera.K[0, 0] / c[2]
            occ = (lambda img, mask, uv=uv, r=r_px, i=i: hand(img, mask, i, uv, r))
        yield scene.frame(T, bg.frame(i), light, corruption, index=i, occluder=occ)
