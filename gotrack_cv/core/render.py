"""Renderers: model + pose + camera -> colour, depth, mask (and optionally normals, triangle ids).

:class:`RaycastRenderer` (the default) ray-casts with ``open3d.t.geometry.RaycastingScene`` on
the CPU: headless, no GPU or display.  The scene is built once per model and reused.
Colour is the model's vertex colour or UV texture, shaded Lambert + ambient with a
configurable :class:`Light`.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .geometry import as_pose, invert, transform_points
from .imgops import sample_bilinear
from .model import GREY, ObjectModel


@dataclass
class Light:
    """Directional light in camera coordinates: ``direction`` points from the scene towards the
    light (default: from the camera), ``ambient`` + ``diffuse`` scale the albedo."""

    direction: tuple = (0.0, 0.0, -1.0)
    ambient: float = 0.45
    diffuse: float = 0.6


@dataclass
class Rendering:
    """``bgr`` (H, W, 3) uint8, ``depth`` (H, W) float32 z in model units (0 = background),
    ``mask`` (H, W) bool, ``normals`` (H, W, 3) float32 camera frame or None,
    ``triangle_ids`` (H, W) int32 (-1 = background) or None."""

    bgr: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    normals: np.ndarray | None = None
    triangle_ids: np.ndarray | None = None


class Renderer(ABC):
    """Renders one :class:`~gotrack_cv.core.model.ObjectModel`."""

    def __init__(self, model: ObjectModel, light: Light | None = None, background=(128, 128, 128)):
        self.model = model
        self.light = light or Light()
        self.background = np.asarray(background, dtype=np.uint8)

    @abstractmethod
    def render(self, pose, camera: Camera, normals: bool = False, triangle_ids: bool = False,
               light: Light | None = None, roi: bool = False) -> Rendering:
        """Render ``model`` at 4x4 model->camera ``pose`` as seen by ``camera``."""


class RaycastRenderer(Renderer):
    """CPU ray caster on ``open3d.t.geometry.RaycastingScene`` (pinhole + OpenCV distortion).

    ``threads``: ray-casting threads (0 = all cores); ``smooth``: interpolate vertex normals for
    shading (slower) instead of flat per-face normals.
    """

    def __init__(self, model: ObjectModel, light: Light | None = None, background=(128, 128, 128),
                 threads: int = 0, smooth: bool = False):
        super().__init__(model, light, background)
        import open3d as o3d

        self._o3d = o3d
        self.threads, self.smooth = int(threads), bool(smooth)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(model.vertices.astype(np.float32)),
                                 o3d.core.Tensor(model.faces.astype(np.uint32)))
        if self.smooth:
            legacy = model.to_open3d()
            legacy.compute_vertex_normals()
            self._vn = np.asarray(legacy.vertex_normals, dtype=np.float32)[model.faces]  # (F, 3, 3)
        if model.texture is not None:
            self._tex = model.texture
            h, w = self._tex.shape[:2]
            # texel coordinates of each triangle corner (OBJ convention: v = 0 is the bottom row)
            uv = model.triangle_uvs
            tuv = np.stack([uv[..., 0] * w - 0.5, (1.0 - uv[..., 1]) * h - 0.5], -1).astype(np.float32)
            # texel = corner 0 + u * edge 1 + v * edge 2 (barycentric u, v as Open3D returns them)
            self._tuv0, self._tuv1, self._tuv2 = tuv[:, 0], tuv[:, 1] - tuv[:, 0], tuv[:, 2] - tuv[:, 0]
        else:
            col = model.vertex_colors if model.vertex_colors is not None else np.full(
                (len(model.vertices), 3), GREY, np.float32)
            self._fc = (col[model.faces][..., ::-1] * 255.0).astype(np.float32)  # (F, 3, 3) BGR
        self._grid_cache: dict = {}

    def _ray_grid(self, camera: Camera) -> np.ndarray:
        """(H*W, 3) float32 directions in camera frame with z = 1 (so t_hit = depth)."""
        if camera.dist is None:  # pinhole: affine in the cached pixel grid, no undistortion
            key = (camera.width, camera.height)
            uv1 = self._grid_cache.get(key)
            if uv1 is None:
                u, v = np.meshgrid(np.arange(camera.width, dtype=np.float32), np.arange(camera.height, dtype=np.float32))
                uv1 = self._grid_cache[key] = np.stack([u.ravel(), v.ravel(), np.ones(u.size, np.float32)], 1)
            return uv1 @ np.linalg.inv(camera.K).T.astype(np.float32)
        key = (camera.K.tobytes(), camera.width, camera.height, camera.dist.tobytes())
        g = self._grid_cache.get(key)
        if g is None:
            u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
            xy = camera.normalized(np.stack([u.ravel(), v.ravel()], 1))
            g = np.hstack([xy, np.ones((len(xy), 1))]).astype(np.float32)
            if len(self._grid_cache) > 8:
                self._grid_cache.clear()
            self._grid_cache[key] = g
        return g

    def render(self, pose, camera: Camera, normals: bool = False, triangle_ids: bool = False,
               light: Light | None = None, roi: bool = False) -> Rendering:
        """``roi=True`` ray-casts only the object's image box (the box of the projected vertices,
        as a sub-camera with a shifted principal point, exact with distortion too) and pastes it
        into full-frame outputs: the cost follows the object's size, not the frame's."""
        T = as_pose(pose)
        if not roi:
            return self._render(T, camera, normals, triangle_ids, light)
        W, H = camera.width, camera.height
        P = transform_points(T, self.model.vertices)
        x0, y0, x1, y1 = 0, 0, W, H
        if np.all(P[:, 2] > 0):
            uv = camera.project(P)
            x0, y0 = (int(v) for v in np.clip(np.floor(uv.min(0)) - 4, 0, [W, H]))
            x1, y1 = (int(v) for v in np.clip(np.ceil(uv.max(0)) + 5, 0, [W, H]))
        out = Rendering(np.empty((H, W, 3), np.uint8), np.zeros((H, W), np.float32), np.zeros((H, W), bool),
                        np.zeros((H, W, 3), np.float32) if normals else None,
                        np.full((H, W), -1, np.int32) if triangle_ids else None)
        out.bgr[:] = self.background
        if x1 <= x0 or y1 <= y0:
            return out
        K = camera.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        r = self._render(T, Camera(K, x1 - x0, y1 - y0, camera.dist), normals, triangle_ids, light)
        for name in ("bgr", "depth", "mask", "normals", "triangle_ids"):
            if getattr(r, name) is not None:
                getattr(out, name)[y0:y1, x0:x1] = getattr(r, name)
        return out

    def _render(self, T, camera: Camera, normals: bool, triangle_ids: bool, light: Light | None) -> Rendering:
        o3d = self._o3d
        H, W = camera.height, camera.width
        d_cam = self._ray_grid(camera)
        Tc2m = invert(T)
        R = Tc2m[:3, :3].astype(np.float32)
        rays = np.empty((H * W, 6), np.float32)
        rays[:, :3] = Tc2m[:3, 3]
        rays[:, 3:] = d_cam @ R.T
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        depth = np.where(hit, t, 0.0).astype(np.float32).reshape(H, W)
        idx = np.flatnonzero(hit)
        prim = ans["primitive_ids"].numpy()[idx].astype(np.int64)
        bary = ans["primitive_uvs"].numpy()[idx]
        w = np.empty((len(idx), 3), np.float32)
        w[:, 1:] = bary
        w[:, 0] = 1.0 - bary[:, 0] - bary[:, 1]

        # Lambert shading with a normal turned to face the camera: interpolated vertex normals when
        # ``smooth``, else Open3D's per-face normals (cheaper; fine for finely tessellated meshes)
        if self.smooth:
            n_m = np.einsum("nk,nkc->nc", w, self._vn[prim])
            n_m /= np.maximum(np.linalg.norm(n_m, axis=1, keepdims=True), 1e-12)
        else:
            n_m = ans["primitive_normals"].numpy()[idx]
        facing = (n_m * rays[idx, 3:]).sum(1) > 0
        lt = light or self.light
        ldir = np.asarray(lt.direction, np.float32)
        l_m = (ldir / np.linalg.norm(ldir)) @ T[:3, :3].astype(np.float32)  # light in model frame
        nl = n_m @ l_m
        nl[facing] *= -1
        shade = lt.ambient + lt.diffuse * np.clip(nl, 0.0, None)

        if self.model.texture is not None:
            tuv = self._tuv0[prim] + bary[:, :1] * self._tuv1[prim] + bary[:, 1:] * self._tuv2[prim]
            albedo = sample_bilinear(self._tex, tuv[:, 0], tuv[:, 1], cv2.BORDER_WRAP)
        else:
            albedo = np.einsum("nk,nkc->nc", w, self._fc[prim])
        bgr = np.empty((H * W, 3), np.uint8)
        bgr[:] = self.background
        bgr[idx] = np.clip(albedo * shade[:, None], 0, 255).astype(np.uint8)

        out = Rendering(bgr.reshape(H, W, 3), depth, hit.reshape(H, W))
        if normals:
            nm = np.zeros((H * W, 3), np.float32)
            n_m[facing] *= -1
            nm[idx] = n_m @ T[:3, :3].T.astype(np.float32)
            out.normals = nm.reshape(H, W, 3)
        if triangle_ids:
            tid = np.full(H * W, -1, np.int32)
            tid[idx] = prim
            out.triangle_ids = tid.reshape(H, W)
        return out


def create_renderer(model: ObjectModel, kind: str = "raycast", **kwargs) -> Renderer:
    """``kind``: ``"raycast"`` (the default and, for now, the only one: CPU ray casting)."""
    kinds = {"raycast": RaycastRenderer}
    if kind not in kinds:
        raise ValueError(f"renderer: expected one of {sorted(kinds)}, got {kind!r}")
    return kinds[kind](model, **kwargs)
