"""Tracking sequences with a recovery event: what makes a tracker lose an object, and where it
should find it again (docs/METHOD.md, section Tracking).

Each sequence moves like RBOT's (:func:`gotrack_cv.data.motion.rbot_trajectory`) over a drifting
real photo, with one event of :data:`EVENTS` starting at ``EventParams.start``:

- ``passing``: a rigid object (another mesh, rendered and shaded like the scene) crosses in front of
  the tracked one, covering most of it for a few frames;
- ``blackout``: a large printed board slides in front and hides the object completely for
  ``hold`` frames while the object keeps moving behind it, then slides away;
- ``leave``: the object's path takes it out of the image for ``hold`` frames and back in.

Two renderers draw the object: ``"lambert"`` (the ray caster the tracker's own templates come from,
:class:`~gotrack_cv.data.synthetic.SceneRenderer`) and ``"phong"`` (Blinn-Phong shading with
specular highlights, colour-jittered albedo, clutter, white balance, blur and noise:
:class:`~gotrack_cv.data.domain_gap.GapRenderer`).  Every frame reports how much of the object is
seen (``Frame.meta["shown"]``: the share of its surface samples inside the image times the share
of its silhouette no occluder covers), from which :func:`event_window` finds the frames in which
the object is gone and the frame from which a tracker should have it again.

Everything is deterministic per seed; units follow the model (mm for LM-O meshes).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.geometry import pose_from_rt
from ..core.render import RaycastRenderer
from .domain_gap import Gap, GapRenderer
from .meshes import printed_carton
from .motion import DriftingBackground, MotionParams, rbot_trajectory
from .synthetic import SceneRenderer, rbot_camera

EVENTS = ("passing", "blackout", "leave")
RENDERERS = ("lambert", "phong")


@dataclass
class EventParams:
    """When and how long an event of :func:`event_sequence` happens (frames)."""

    start: int = 30          # the event begins (the occluder starts to slide in, the object to move out)
    ramp: int = 8            # frames to slide in (and out again)
    hold: int = 20           # frames the object stays fully hidden or out of the image ("passing": frames over it)
    occluder_depth: float = 0.6  # occluder distance as a share of the object's
    occluder_size: float = 1.1   # "passing": the occluder's projected radius as a share of the object's


def _smooth(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def event_profile(n: int, p: EventParams) -> np.ndarray:
    """(n,) 0 before the event, rising smoothly to 1 over ``ramp`` frames, 1 for ``hold`` frames,
    falling back to 0 over ``ramp`` frames."""
    i = np.arange(n, dtype=np.float64)
    up = _smooth((i - p.start) / max(p.ramp, 1))
    down = _smooth((p.start + 2 * p.ramp + p.hold - i) / max(p.ramp, 1))
    return np.minimum(up, down)


def _centres_px(poses, model, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: the object's projected centre (n, 2), its depth (n,), its projected radius (n,)."""
    c = np.einsum("nij,j->ni", poses[:, :3, :3], model.center) + poses[:, :3, 3]
    uv = np.c_[camera.K[0, 0] * c[:, 0] / c[:, 2] + camera.K[0, 2], camera.K[1, 1] * c[:, 1] / c[:, 2] + camera.K[1, 2]]
    return uv, c[:, 2], model.radius * camera.K[0, 0] / c[:, 2]


def _ray_point(camera: Camera, uv: np.ndarray, z: float) -> np.ndarray:
    return np.array([(uv[0] - camera.K[0, 2]) * z / camera.K[0, 0], (uv[1] - camera.K[1, 2]) * z / camera.K[1, 1], z])


def leave_trajectory(poses, model, camera: Camera, p: EventParams, rng) -> np.ndarray:
    """``poses`` with the object pushed sideways out of the image and back (:func:`event_profile`):
    at the profile's top its bounding sphere lies 20 % of its radius beyond the image's left or right
    edge, whichever is nearer at the event's start."""
    out = poses.copy()
    uv, z, r = _centres_px(poses, model, camera)
    k = min(p.start, len(poses) - 1)
    right = uv[k, 0] > camera.width / 2 if rng.uniform() < 0.8 else uv[k, 0] <= camera.width / 2
    s = event_profile(len(poses), p)
    target = np.where(right, camera.width + 1.2 * r, -1.2 * r)
    dx_px = s * (target - uv[:, 0])
    out[:, 0, 3] += dx_px * z / camera.K[0, 0]
    return out


class RigidOccluder:
    """A mesh drawn in front of the tracked object at its own poses: ``__call__(image, mask,
    index)`` returns (image, visible mask) with the mesh painted over (it is always nearer)."""

    def __init__(self, mesh, camera: Camera, poses: np.ndarray):
        self.renderer = RaycastRenderer(mesh)
        self.camera, self.poses = camera, poses

    def __call__(self, img, mask, index: int):
        T = self.poses[index]
        if T is None or not np.isfinite(T).all():
            return img, mask
        r = self.renderer.render(T, self.camera, roi=True)
        if not r.mask.any():
            return img, mask
        out = img.copy()
        out[r.mask] = r.bgr[r.mask]
        edge = cv2.morphologyEx(r.mask.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
        out = np.where(edge[..., None], cv2.GaussianBlur(out, (3, 3), 0), out)
        return out, mask & ~r.mask


def occluder_poses(event: str, occluder, poses, model, camera: Camera, p: EventParams, rng) -> np.ndarray:
    """(n, 4, 4) poses of the occluder mesh of a ``passing`` or ``blackout`` event (NaN where it is
    not drawn): it moves with the object's projected centre plus its own sweep, at
    ``occluder_depth`` times the object's distance, turning slowly."""
    n = len(poses)
    uv, z, r_obj = _centres_px(poses, model, camera)
    out = np.full((n, 4, 4), np.nan)
    a = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(a), np.sin(a)])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    if event == "blackout":  # the board faces the camera, tilted a little, and turns in its plane
        R0 = cv2.Rodrigues(np.r_[rng.normal(0, 0.2, 2), rng.uniform(-np.pi, np.pi)])[0]
        axis = np.array([0.0, 0.0, 1.0])
    else:
        R0 = cv2.Rodrigues(rng.normal(size=3))[0]
    s = event_profile(n, p)
    mid = p.start + p.ramp + 0.5 * p.hold
    for i in range(n):
        zo = p.occluder_depth * z[i]
        r_occ = occluder.radius * camera.K[0, 0] / zo
        if event == "passing":  # straight across the object: 2 covering distances per (2 ramps + hold) frames
            t = (i - mid) / (2 * p.ramp + p.hold)
            if abs(t) > 1.0:
                continue
            perp = np.array([-d[1], d[0]]) * 0.25 * r_obj[i]
            at = uv[i] + d * t * 2.0 * (r_obj[i] + r_occ) + perp
        else:  # blackout: from 3 covering distances away to dead centre and back
            if s[i] <= 0:
                continue
            at = uv[i] + d * (1.0 - s[i]) * 3.0 * (r_obj[i] + r_occ)
        R = cv2.Rodrigues(axis * np.radians(2.0) * i)[0] @ R0
        c = _ray_point(camera, at, zo)
        out[i] = pose_from_rt(R, c - R @ occluder.center)
    return out


def _shown(model, pose, camera: Camera, samples: np.ndarray, visible, silhouette) -> float:
    """Share of the object seen: surface samples inside the image times the uncovered share of the
    silhouette (a covered object and one outside the image both read 0)."""
    P = samples @ pose[:3, :3].T + pose[:3, 3]
    front = P[:, 2] > 1e-6
    if not front.any():
        return 0.0
    uv = camera.project(P[front])
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)).mean()
    area = silhouette.sum()
    return float(inside * front.mean() * (visible.sum() / area if area else 0.0))


def event_sequence(model, camera: Camera | None = None, n_frames: int = 100, seed: int = 0,
                   event: str = "blackout", renderer: str = "lambert", occluder=None,
                   params: EventParams | None = None, motion: MotionParams | None = None):
    """Yield :class:`~gotrack_cv.data.synthetic.Frame` objects of ``model`` moving along
    :func:`~gotrack_cv.data.motion.rbot_trajectory` with one event of :data:`EVENTS`, drawn by one
    of :data:`RENDERERS`; ``occluder``: the mesh of a ``passing`` event (default: a printed carton
    the size of the object), the board of a ``blackout`` is a flat printed carton 1.2 object
    diameters wide.  ``Frame.meta["shown"]``: the share of the object seen (module docstring)."""
    if event not in EVENTS:
        raise ValueError(f"event: expected one of {EVENTS}, got {event!r}")
    if renderer not in RENDERERS:
        raise ValueError(f"renderer: expected one of {RENDERERS}, got {renderer!r}")
    camera = camera or rbot_camera()
    p = params or EventParams()
    rng = np.random.default_rng(seed + 7)
    poses = rbot_trajectory(model, camera, n_frames, seed, motion)
    occ = None
    if event == "leave":
        poses = leave_trajectory(poses, model, camera, p, rng)
    else:
        if event == "blackout":
            d = model.diameter
            mesh = printed_carton((1.2 * d, 0.9 * d, 0.04 * d), seed=seed + 3)
        else:
            mesh = occluder or printed_carton(tuple(model.diameter * np.array([0.8, 0.55, 0.35])
                                                    * p.occluder_size * p.occluder_depth), seed=seed + 5)
        occ = RigidOccluder(mesh, camera, occluder_poses(event, mesh, poses, model, camera, p, rng))
    bg = DriftingBackground(camera.width, camera.height, seed)
    samples = model.sample_points(400, seed)
    if renderer == "phong":
        gap = GapRenderer(model, camera, Gap(hue_deg=6.0, saturation=0.15, albedo_gain=0.15, clutter=2), seed=seed)
    else:
        scene = SceneRenderer(model, camera, seed, renderer=RaycastRenderer(model))
    for i, T in enumerate(poses):
        draw = (lambda img, mask, i=i: occ(img, mask, i)) if occ is not None else None
        if renderer == "phong":
            gap.rng = np.random.default_rng(seed)  # the same colour jitter and clutter every frame
            f = gap.frame(T, bg.frame(i), index=i, occluder=draw)
        else:
            f = scene.frame(T, bg.frame(i), index=i, occluder=draw)
        f.meta["shown"] = _shown(model, T, camera, samples, f.visible, f.mask)
        yield f


def event_window(shown: np.ndarray, gone: float = 0.1, back: float = 0.5) -> tuple[int, int] | None:
    """(first frame with less than ``gone`` of the object seen, first later frame with at least
    ``back`` of it seen again), or None when the object is never gone (or never back)."""
    shown = np.asarray(shown, float)
    low = np.flatnonzero(shown < gone)
    if not len(low):
        return None
    after = np.flatnonzero((np.arange(len(shown)) > low[-1]) & (shown >= back))
    return (int(low[0]), int(after[0])) if len(after) else None
