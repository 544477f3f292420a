"""Synthetic ground truth: objects rendered over real photos with lighting changes, noise, blur
and occluders, and smooth random trajectories for tracking sequences.

Everything is deterministic per seed.  Units follow the model (mm for the built-in meshes).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.geometry import look_at_pose, pose_from_rt
from ..core.render import Light, RaycastRenderer
from .images import PHOTOS, background, procedural_texture

RBOT_CAMERA = dict(K=[[650.048, 0.0, 324.328], [0.0, 647.183, 257.323], [0.0, 0.0, 1.0]], width=640, height=512)


def rbot_camera() -> Camera:
    """The RBOT dataset's camera: 640 x 512, fx 650.048, fy 647.183."""
    return Camera(**RBOT_CAMERA)


@dataclass
class Corruption:
    """Image corruptions: Gaussian ``noise`` sigma (grey levels), ``blur`` sigma (px),
    ``occlusion`` share of the object box covered by a textured occluder (0 = none)."""

    noise: float = 0.0
    blur: float = 0.0
    occlusion: float = 0.0


@dataclass
class Frame:
    """One synthetic frame: ``bgr`` image, ground-truth ``pose`` (4x4), object ``mask`` before
    occlusion, ``visible`` mask after it, ``visib_fract`` = visible / mask pixels."""

    bgr: np.ndarray
    pose: np.ndarray
    mask: np.ndarray
    visible: np.ndarray
    depth: np.ndarray
    visib_fract: float
    index: int = 0
    meta: dict = field(default_factory=dict)


class SceneRenderer:
    """Composites renderings of ``model`` over backgrounds with corruptions."""

    def __init__(self, model, camera: Camera, seed: int = 0, renderer: RaycastRenderer | None = None):
        self.model, self.camera = model, camera
        self.renderer = renderer or RaycastRenderer(model)
        self.rng = np.random.default_rng(seed)
        self._occ_tex = procedural_texture(256, seed=seed + 99, photo_share=0.6)

    def frame(self, pose, bg: np.ndarray, light: Light | None = None, corruption: Corruption | None = None,
              occluder_center=None, index: int = 0, occluder=None) -> Frame:
        """Render ``pose`` over ``bg`` (H, W, 3); ``occluder_center`` (x, y) px places the textured
        ellipse of ``corruption.occlusion``; ``occluder`` (a callable ``(image, mask) -> (image,
        visible mask)``, e.g. a :class:`gotrack_cv.data.motion.HandOccluder` bound to a frame) draws
        another occluder in front of the object."""
        c = corruption or Corruption()
        r = self.renderer.render(pose, self.camera, light=light, roi=True)
        img = np.where(r.mask[..., None], r.bgr, bg).astype(np.uint8)
        # soften the silhouette a little, as a real camera would
        edge = cv2.dilate(r.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) ^ cv2.erode(
            r.mask.astype(np.uint8), np.ones((3, 3), np.uint8))
        img = np.where(edge[..., None] > 0, cv2.GaussianBlur(img, (3, 3), 0), img)
        visible = r.mask.copy()
        if c.occlusion > 0 and r.mask.any():
            img, visible = self._occlude(img, r.mask, c.occlusion, occluder_center)
        if occluder is not None:
            img, visible = occluder(img, visible)
        if c.blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), c.blur)
        if c.noise > 0:
            img = np.clip(img + self.rng.normal(0, c.noise, img.shape), 0, 255).astype(np.uint8)
        vf = float(visible.sum() / max(r.mask.sum(), 1))
        return Frame(img, np.asarray(pose, np.float64), r.mask, visible, r.depth, vf, index)

    def _occlude(self, img, mask, share, center):
        ys, xs = np.nonzero(mask)
        x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
        w, h = x1 - x0 + 1, y1 - y0 + 1
        if center is None:
            center = (x0 + self.rng.uniform(0, w), y0 + self.rng.uniform(0, h))
        ax = np.sqrt(share * w * h / np.pi) * np.array([1.3, 0.77])
        occ = np.zeros(mask.shape, np.uint8)
        cv2.ellipse(occ, (int(center[0]), int(center[1])), (int(ax[0]), int(ax[1])), 30.0, 0, 360, 1, -1)
        tex = cv2.resize(self._occ_tex, (img.shape[1], img.shape[0]))
        img = np.where(occ[..., None] > 0, tex, img)
        return img, mask & (occ == 0)


def random_pose(model, camera: Camera, rng: np.random.Generator, distance=None, margin: float = 0.15) -> np.ndarray:
    """A random model->camera pose with the object fully in view at ``distance`` (default: so
    that the object spans about a quarter of the image width)."""
    if distance is None:
        distance = model.diameter * camera.K[0, 0] / (0.3 * camera.width)
    v = rng.normal(size=3)
    v /= np.linalg.norm(v)
    T = look_at_pose(model.center + v * distance, model.center, up=rng.normal(size=3))
    # shift within the field of view
    half = np.array([camera.width, camera.height]) * (0.5 - margin) - model.radius * camera.K[0, 0] / distance
    uv = camera.K[:2, 2] + rng.uniform(-1, 1, 2) * np.maximum(half, 0)
    ray = np.linalg.solve(camera.K, np.r_[uv, 1.0])
    Rz = _rotation_between([0, 0, 1], ray)
    return pose_from_rt(Rz, [0, 0, 0]) @ T


def _rotation_between(a, b) -> np.ndarray:
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / s * np.arctan2(s, a @ b))[0]


def smooth_trajectory(model, camera: Camera, n_frames: int, seed: int = 0, distance=None,
                      rot_speed_deg: float = 2.0, trans_speed: float | None = None) -> np.ndarray:
    """(n_frames, 4, 4) smooth random poses (sums of sinusoids), object kept in view.

    ``rot_speed_deg`` is the mean rotation per frame, ``trans_speed`` the mean translation
    per frame in model units (default 1% of the diameter).
    """
    rng = np.random.default_rng(seed)
    if distance is None:
        distance = model.diameter * camera.K[0, 0] / (0.3 * camera.width)
    if trans_speed is None:
        trans_speed = 0.01 * model.diameter
    t = np.arange(n_frames, dtype=np.float64)
    T0 = random_pose(model, camera, rng, distance)
    # angular velocity: a smooth random vector field
    freqs = rng.uniform(0.005, 0.03, (3, 3))
    phases = rng.uniform(0, 2 * np.pi, (3, 3))
    omega = np.stack([np.sum(np.sin(2 * np.pi * freqs[i][:, None] * t + phases[i][:, None]), 0) for i in range(3)], 1)
    omega *= np.radians(rot_speed_deg) / np.mean(np.linalg.norm(omega, axis=1))
    # translation: smooth excursions inside the view frustum
    half_x = 0.25 * camera.width * distance / camera.K[0, 0]
    half_y = 0.25 * camera.height * distance / camera.K[1, 1]
    ft = rng.uniform(0.003, 0.012, 3)
    pt = rng.uniform(0, 2 * np.pi, 3)
    amp = np.array([half_x, half_y, 0.15 * distance])
    path = np.sin(2 * np.pi * ft[:, None] * t + pt[:, None]).T * amp
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1).mean() if n_frames > 1 else 1.0
    path *= min(1.0, trans_speed / max(steps, 1e-12))
    path -= path[0]
    c0 = T0[:3, :3] @ model.center + T0[:3, 3]
    poses = np.empty((n_frames, 4, 4))
    R = T0[:3, :3].copy()
    for i in range(n_frames):
        if i:
            R = cv2.Rodrigues(omega[i])[0] @ R
        c = c0 + path[i]
        poses[i] = pose_from_rt(R, c - R @ model.center)
    return poses


VARIANTS = {
    "regular": dict(),
    "dynamic_light": dict(dynamic_light=True),
    "noisy": dict(corruption=Corruption(noise=12.0, blur=1.2)),
    "occlusion": dict(occlusion=0.3),
}


def composite(renderers, camera: Camera, poses, bg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Objects (one :class:`~gotrack_cv.core.render.RaycastRenderer` each) drawn at ``poses`` over
    ``bg``, z-buffered (nearer surfaces cover the others), silhouettes softened a little as a real
    camera's: (BGR image, (K,) visible share of each object's silhouette)."""
    img, depth = bg.copy(), np.full(bg.shape[:2], np.inf)
    owner = np.full(bg.shape[:2], -1)
    area = np.zeros(len(renderers))
    for k, (r, T) in enumerate(zip(renderers, poses)):
        out = r.render(T, camera, roi=True)
        front = out.mask & (out.depth < depth)
        img[front], depth[front], owner[front] = out.bgr[front], out.depth[front], k
        area[k] = out.mask.sum()
    # the outlines: where an object meets the background or another object
    edge = cv2.morphologyEx(owner.astype(np.float32), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    img = np.where(edge[..., None], cv2.GaussianBlur(img, (3, 3), 0), img)
    seen = np.bincount(owner[owner >= 0], minlength=len(renderers))
    return img, seen / np.maximum(area, 1)


def multi_object_sequence(models, camera: Camera, n_frames: int, offsets, seed: int = 0,
                          rot_speed_deg: float = 1.0):
    """Several objects moving side by side over one photo, z-buffered (they occlude each other):
    (frames [n] BGR, poses per object [(n, 4, 4)]).  Object ``k`` follows
    :func:`smooth_trajectory` (seed ``seed + k``) shifted by ``offsets[k]`` (camera frame)."""
    bg = background(camera.width, camera.height, seed)
    poses = []
    for k, (m, off) in enumerate(zip(models, offsets)):
        P = smooth_trajectory(m, camera, n_frames, seed + k, rot_speed_deg=rot_speed_deg)
        P[:, :3, 3] += off
        poses.append(P)
    renderers = [RaycastRenderer(m) for m in models]
    frames = [composite(renderers, camera, [P[i] for P in poses], bg)[0] for i in range(n_frames)]
    return frames, poses


def make_sequence(model, camera: Camera | None = None, n_frames: int = 100, seed: int = 0,
                  variant: str = "regular", rot_speed_deg: float = 2.0, trans_speed: float | None = None,
                  background_name: str | None = None):
    """Yield :class:`Frame` objects of a synthetic tracking sequence (RBOT-like variants:
    ``"regular"``, ``"dynamic_light"``, ``"noisy"``, ``"occlusion"``) over a real photo."""
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {sorted(VARIANTS)}, got {variant!r}")
    camera = camera or rbot_camera()
    cfg = VARIANTS[variant]
    poses = smooth_trajectory(model, camera, n_frames, seed, rot_speed_deg=rot_speed_deg, trans_speed=trans_speed)
    bg = background(camera.width, camera.height, seed, name=background_name or PHOTOS[seed % 9])
    scene = SceneRenderer(model, camera, seed)
    rng = np.random.default_rng(seed + 1)
    light_phase = rng.uniform(0, 2 * np.pi)
    corruption = cfg.get("corruption", Corruption())
    if cfg.get("occlusion"):
        corruption = Corruption(occlusion=cfg["occlusion"])
    for i, T in enumerate(poses):
        light = None
        if cfg.get("dynamic_light"):
            a = light_phase + 0.05 * i
            light = Light(direction=(np.cos(a), np.sin(a) * 0.6, -0.8), ambient=0.25 + 0.2 * np.sin(0.031 * i),
                          diffuse=0.8)
        occ_center = None
        if corruption.occlusion:
            # the occluder sweeps back and forth across the object
            uvc = camera.project((T[:3, :3] @ model.center + T[:3, 3])[None])[0]
            r_px = model.radius * camera.K[0, 0] / T[2, 3]
            occ_center = uvc + r_px * np.array([np.sin(0.04 * i), 0.5 * np.cos(0.07 * i)])
        yield scene.frame(T, bg, light, corruption, occ_center, index=i)


def make_refinement_samples(model, camera: Camera | None = None, n: int = 20, seed: int = 0,
                            corruption: Corruption | None = None):
    """Yield ``n`` independent frames (random pose, random photo background, random light)."""
    camera = camera or rbot_camera()
    rng = np.random.default_rng(seed)
    scene = SceneRenderer(model, camera, seed)
    for i in range(n):
        T = random_pose(model, camera, rng)
        bg = background(camera.width, camera.height, seed=int(rng.integers(1 << 30)), name=PHOTOS[i % 9])
        light = Light(direction=tuple(rng.normal(size=2) * 0.5) + (-1.0,), ambient=rng.uniform(0.3, 0.5),
                      diffuse=rng.uniform(0.5, 0.8))
        yield scene.frame(T, bg, light, corruption, index=i)


def write_bop(frames, dataset_dir, model, camera: Camera, obj_id: int = 1, scene_id: int = 1,
              depth: bool = False):
    """Write synthetic :class:`Frame` objects as a BOP dataset: ``models/obj_{obj_id:06d}.ply``
    (``.obj`` for a UV-textured model) and ``models_info.json``, and ``<split>/{scene_id:06d}/`` with rgb/, scene_camera.json,
    scene_gt.json and scene_gt_info.json (``visib_fract``, ``bbox_obj``, ``bbox_visib``, pixel
    counts).  ``dataset_dir`` is the split folder's parent: the scene goes to
    ``dataset_dir/test/{scene_id:06d}``.  Returns the scene folder."""
    from pathlib import Path

    from .bop import BopSceneWriter, write_models_info

    root = Path(dataset_dir)
    (root / "models").mkdir(parents=True, exist_ok=True)
    # BOP meshes are PLY with vertex colours; a UV-textured model is written as OBJ + texture
    model.save(root / "models" / f"obj_{obj_id:06d}.{'obj' if model.texture is not None else 'ply'}")
    write_models_info(root / "models" / "models_info.json", {obj_id: {
        "diameter": model.diameter, "min_x": model.bbox[0][0], "min_y": model.bbox[0][1], "min_z": model.bbox[0][2],
        "size_x": model.bbox[1][0] - model.bbox[0][0], "size_y": model.bbox[1][1] - model.bbox[0][1],
        "size_z": model.bbox[1][2] - model.bbox[0][2]}})
    scene_dir = root / "test" / f"{scene_id:06d}"
    with BopSceneWriter(scene_dir) as w:
        for f in frames:
            info = {"visib_fract": f.visib_fract, "px_count_all": int(f.mask.sum()),
                    "px_count_visib": int(f.visible.sum()), "bbox_obj": _bbox(f.mask), "bbox_visib": _bbox(f.visible)}
            w.add_frame(f.index, f.bgr, camera, [(obj_id, f.pose)], [info], depth=f.depth if depth else None)
    return scene_dir


def _bbox(mask: np.ndarray) -> list:
    """BOP box [x, y, w, h] of a mask ([-1, -1, -1, -1] when empty)."""
    if not mask.any():
        return [-1, -1, -1, -1]
    x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
    return [int(x), int(y), int(w), int(h)]
