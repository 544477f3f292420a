"""Procedurally generated textured test meshes, so that no test or demo needs a download.

All sizes in millimetres (the BOP convention).
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.model import ObjectModel
from .images import PHOTOS, photo, procedural_texture


def _grid(nu: int, nv: int):
    """Vertices (nu+1)*(nv+1) in [0,1]^2 and the two triangles of each cell."""
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    i = np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]
    i = i.ravel()
    tris = np.concatenate([np.stack([i, i + 1, i + nu + 2], 1), np.stack([i, i + nu + 2, i + nu + 1], 1)])
    return uv, tris


def textured_box(size=(100.0, 70.0, 50.0), seed: int = 0, subdivisions: int = 1, texture_size: int = 768,
                 name: str = "box", texture: np.ndarray | None = None) -> ObjectModel:
    """Box centred at the origin with a different texture on each face (a 3x2 atlas).

    Faces are split into ``subdivisions`` x ``subdivisions`` quads.  The texture mixes a real
    photo (scikit-image samples) and procedural patterns, so every face is distinct; ``texture``:
    an atlas of one's own (3 faces across, 2 down, as :func:`printed_carton` draws).
    """
    sx, sy, sz = (np.asarray(size, np.float64) / 2.0)
    tex = procedural_texture(texture_size, seed=seed, photo_share=0.5) if texture is None else texture
    # (origin, axis_u, axis_v) of each face, outward normal = u x v
    faces = [((sx, -sy, -sz), (0, 2 * sy, 0), (0, 0, 2 * sz)), ((-sx, sy, -sz), (0, -2 * sy, 0), (0, 0, 2 * sz)),
             ((sx, sy, -sz), (-2 * sx, 0, 0), (0, 0, 2 * sz)), ((-sx, -sy, -sz), (2 * sx, 0, 0), (0, 0, 2 * sz)),
             ((-sx, -sy, sz), (2 * sx, 0, 0), (0, 2 * sy, 0)), ((-sx, sy, -sz), (2 * sx, 0, 0), (0, -2 * sy, 0))]
    g_uv, g_tri = _grid(subdivisions, subdivisions)
    V, F, UV = [], [], []
    for k, (o, a, b) in enumerate(faces):
        o, a, b = map(np.asarray, (o, a, b))
        V.append(o + g_uv[:, :1] * a + g_uv[:, 1:] * b)
        F.append(g_tri + k * len(g_uv))
        col, row = k % 3, k // 3
        atlas = np.stack([(col + 0.02 + 0.96 * g_uv[:, 0]) / 3.0, 1.0 - (row + 0.02 + 0.96 * (1 - g_uv[:, 1])) / 2.0], 1)
        UV.append(atlas[g_tri])
    return ObjectModel(np.concatenate(V), np.concatenate(F), triangle_uvs=np.concatenate(UV).astype(np.float32),
                       texture=tex, name=name)


def printed_carton(size=(180.0, 120.0, 60.0), seed: int = 0, name: str = "carton") -> ObjectModel:
    """A carton printed like retail packaging: on each face a brand colour, a product photo
    (scikit-image samples), contrasting bands and printed words, laid out at random per seed; the
    same box geometry as :func:`textured_box`."""
    rng = np.random.default_rng(seed)
    cell = 256
    atlas = np.zeros((2 * cell, 3 * cell, 3), np.uint8)
    brand = rng.uniform(30, 235, 3)
    words = ("FRESH", "ORIGINAL", "NET WT 500g", "NEW", "CRUNCHY", "BIO", "Family size", "No. 1")
    for k in range(6):
        face = np.empty((cell, cell, 3), np.uint8)
        face[:] = np.clip(brand * rng.uniform(0.85, 1.15, 3), 0, 255)
        y0 = int(rng.uniform(0.05, 0.4) * cell)
        face[y0:y0 + int(rng.uniform(0.06, 0.15) * cell)] = np.clip(255 - brand, 0, 255)
        img = photo(PHOTOS[int(rng.integers(len(PHOTOS)))])
        w = int(rng.uniform(0.35, 0.65) * cell)
        h = int(min(w * rng.uniform(0.6, 1.0), 0.55 * cell))
        x, y = int(rng.uniform(0.05, 0.95 - w / cell) * cell), int(rng.uniform(0.4, 0.97 - h / cell) * cell)
        face[y:y + h, x:x + w] = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        for j in range(int(rng.integers(1, 3))):
            colour = tuple(int(c) for c in (255 - brand) * rng.uniform(0.6, 1.0, 3))
            cv2.putText(face, words[int(rng.integers(len(words)))], (int(0.06 * cell), int((0.16 + 0.16 * j) * cell)),
                        cv2.FONT_HERSHEY_DUPLEX, rng.uniform(0.6, 1.0), colour, 2, cv2.LINE_AA)
        atlas[(k // 3) * cell:(k // 3 + 1) * cell, (k % 3) * cell:(k % 3 + 1) * cell] = face
    return textured_box(size, seed, name=name, texture=atlas)


def textured_blob(radius: float = 50.0, triangles: int = 20000, seed: int = 0, bumpiness: float = 0.25,
                  textured: bool = True, color=(0.55, 0.5, 0.45), name: str = "blob") -> ObjectModel:
    """An irregular, asymmetric closed surface: a sphere displaced by smooth noise.

    ``triangles`` sets the tessellation (about that many faces).  ``textured=False`` gives a
    uniformly coloured (poorly textured) object whose pose shows only in shading and silhouette.
    """
    rng = np.random.default_rng(seed)
    n_u = max(8, int(np.sqrt(triangles / 2.0 * 2)))  # longitude cells
    n_v = max(4, triangles // (2 * n_u))              # latitude cells
    g_uv, g_tri = _grid(n_u, n_v)
    theta = g_uv[:, 0] * 2 * np.pi
    phi = (g_uv[:, 1] * 0.998 + 0.001) * np.pi
    dirs = np.stack([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)], 1)
    # smooth displacement: a few random low-frequency spherical bumps, elongated axes
    r = np.ones(len(dirs))
    for _ in range(6):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        r += bumpiness * rng.uniform(0.3, 1.0) * np.exp((dirs @ c - 1.0) / rng.uniform(0.05, 0.3))
    scale = np.array([1.0, rng.uniform(0.6, 0.85), rng.uniform(0.45, 0.7)])
    V = dirs * r[:, None] * scale
    V *= radius / np.linalg.norm(V, axis=1).max()
    # seam: the last column duplicates the first in space, which is harmless for ray casting
    if textured:
        uv = np.stack([g_uv[:, 0], 1.0 - g_uv[:, 1]], 1)[g_tri].astype(np.float32)
        return ObjectModel(V, g_tri, triangle_uvs=uv, texture=procedural_texture(1024, seed=seed + 1), name=name)
    return ObjectModel(V, g_tri, vertex_colors=np.tile(np.asarray(color, np.float32), (len(V), 1)), name=name)
