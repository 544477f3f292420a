"""The object model: a triangle mesh with colour (per-vertex or UV texture) and its metadata.

Coordinates and distances are in the mesh file's own units (BOP: mm).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InvalidInputError, ModelFileError
from .geometry import as_pose, transform_points
from .native import captured_native_output

GREY = 0.5


@dataclass
class ObjectModel:
    """Triangle mesh in model units.

    ``vertices`` (V, 3) float64, ``faces`` (F, 3) int32, and optionally ``vertex_colors``
    (V, 3) float32 RGB in [0, 1], or ``triangle_uvs`` (F, 3, 2) float32 (OBJ convention: v up)
    with ``texture`` (H, W, 3) uint8 BGR.  Without colour the model renders mid-grey.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    triangle_uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = "object"

    def __post_init__(self):
        V = np.asarray(self.vertices, dtype=np.float64)
        F = np.asarray(self.faces)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
            raise InvalidInputError(f"{self.name}: vertices must be (V>=3, 3), got {V.shape}")
        if not np.all(np.isfinite(V)):
            raise InvalidInputError(f"{self.name}: {int((~np.isfinite(V)).any(1).sum())} vertices are NaN or infinite")
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
            raise InvalidInputError(f"{self.name}: mesh has no triangle faces (faces shape {F.shape}); "
                                    "point clouds cannot be rendered")
        if F.min() < 0 or F.max() >= len(V):
            raise InvalidInputError(f"{self.name}: face indices out of range [0, {len(V)})")
        self.vertices, self.faces = V, F.astype(np.int32)
        if self.vertex_colors is not None:
            c = np.asarray(self.vertex_colors, dtype=np.float32)
            if c.shape != V.shape:
                raise InvalidInputError(f"{self.name}: vertex_colors must be {V.shape}, got {c.shape}")
            self.vertex_colors = np.clip(c / 255.0 if c.max() > 1.0 else c, 0.0, 1.0)
        if (self.triangle_uvs is None) != (self.texture is None):
            raise InvalidInputError(f"{self.name}: triangle_uvs and texture must be given together")
        if self.texture is not None:
            uv = np.asarray(self.triangle_uvs, dtype=np.float32).reshape(-1, 3, 2)
            if uv.shape[0] != len(F):
                raise InvalidInputError(f"{self.name}: triangle_uvs must be ({len(F)}, 3, 2), got {uv.shape}")
            tex = np.asarray(self.texture)
            if tex.ndim == 2:
                tex = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
            self.triangle_uvs, self.texture = uv, np.ascontiguousarray(tex[:, :, :3].astype(np.uint8))
        if not self.has_color:
            warnings.warn(f"{self.name}: mesh has no vertex colours or texture; it renders mid-grey "
                          "(shading and silhouette still carry signal)", stacklevel=3)
        self.diameter = _diameter(self.vertices)
        if not self.diameter > 0:
            raise InvalidInputError(f"{self.name}: degenerate mesh, all its vertices coincide (diameter 0)")
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        self.bbox = np.stack([lo, hi])
        self.center = (lo + hi) / 2.0
        self.radius = float(np.linalg.norm(self.vertices - self.center, axis=1).max())
        self._samples: dict = {}

    @property
    def has_color(self) -> bool:
        return self.vertex_colors is not None or self.texture is not None

    @property
    def textured(self) -> bool:
        """True when the model has a texture image or vertex colours that vary (a uniformly
        coloured model is a grey CAD model to the matchers: they can only match its shading)."""
        return self.texture is not None or (self.vertex_colors is not None
                                            and float(np.ptp(self.vertex_colors, 0).max()) > 0.05)

    def check_pose(self, pose, name: str = "pose") -> np.ndarray:
        """``pose`` as a validated 4x4 float64 model->camera transform
        (:func:`~gotrack_cv.core.geometry.as_pose`); raises :class:`InvalidInputError` naming
        ``name`` also when the object's centre is behind the camera."""
        T = as_pose(pose, name)
        z = transform_points(T, self.center)[0, 2]
        if z <= 0:
            raise InvalidInputError(f"{name}: the object is behind the camera (z = {z:.4g})")
        return T

    def in_view(self, pose, camera) -> bool:
        """True when the object's bounding sphere at ``pose`` overlaps the image of ``camera``
        (a :class:`~gotrack_cv.core.camera.Camera`); an object around the camera's centre counts
        when its centre is in front."""
        c = transform_points(pose, self.center)[0]
        if c[2] <= self.radius:
            return bool(c[2] > 0)
        uv = camera.project(c[None])[0]
        r = self.radius * camera.K[0, 0] / c[2]
        return bool(-r < uv[0] < camera.width + r and -r < uv[1] < camera.height + r)

    @classmethod
    def load(cls, path, name: str | None = None) -> "ObjectModel":
        """Load PLY (vertex colours, as BOP), OBJ+MTL+texture, GLB/GLTF or STL via Open3D."""
        import open3d as o3d

        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ModelFileError(f"mesh file not found: {path}")
        ext = os.path.splitext(path)[1].lower()
        if ext not in (".ply", ".obj", ".glb", ".gltf", ".stl", ".off"):
            raise ModelFileError(f"{path}: unsupported mesh format {ext!r} (use PLY, OBJ, GLB/GLTF, STL or OFF)")
        with warnings.catch_warnings(), o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), \
                captured_native_output() as native:
            mesh = o3d.io.read_triangle_mesh(path, enable_post_processing=ext in (".obj", ".glb", ".gltf"))
        V = np.asarray(mesh.vertices)
        F = np.asarray(mesh.triangles)
        why = f" (reader: {'; '.join(native)})" if native else ""
        if len(V) == 0:
            raise ModelFileError(f"{path}: could not read any vertices (corrupt or empty file){why}")
        if len(F) == 0:
            raise ModelFileError(f"{path}: mesh has no faces (a point cloud?); a triangle mesh is required{why}")
        kw = dict(name=name or os.path.splitext(os.path.basename(path))[0])
        if mesh.has_triangle_uvs() and len(mesh.textures) > 0 and np.asarray(mesh.textures[0]).size:
            tex = np.asarray(mesh.textures[0])
            tex = tex[:, :, :3] if tex.ndim == 3 else np.repeat(tex[:, :, None], 3, 2)
            tex = tex[::-1]  # Open3D stores textures bottom row first; keep the file's own layout
            if tex.dtype != np.uint8:
                tex = np.clip(tex.astype(np.float64) * (255.0 if tex.max() <= 1 else 1.0), 0, 255).astype(np.uint8)
            kw.update(triangle_uvs=np.asarray(mesh.triangle_uvs, np.float32).reshape(-1, 3, 2),
                      texture=cv2.cvtColor(tex, cv2.COLOR_RGB2BGR))
        elif mesh.has_vertex_colors():
            kw.update(vertex_colors=np.asarray(mesh.vertex_colors))
        try:
            return cls(V, F, **kw)
        except InvalidInputError as exc:
            raise ModelFileError(f"{path}: {exc}") from exc

    def save(self, path) -> None:
        """Write the mesh with Open3D (PLY keeps vertex colours; OBJ keeps the texture)."""
        import open3d as o3d

        m = self.to_open3d()
        if not o3d.io.write_triangle_mesh(os.fspath(path), m, write_triangle_uvs=self.texture is not None):
            raise ModelFileError(f"could not write mesh to {path}")

    def to_open3d(self):
        """The mesh as an ``open3d.geometry.TriangleMesh`` (legacy)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                      o3d.utility.Vector3iVector(self.faces))
        if self.vertex_colors is not None:
            m.vertex_colors = o3d.utility.Vector3dVector(self.vertex_colors.astype(np.float64))
        if self.texture is not None:
            m.triangle_uvs = o3d.utility.Vector2dVector(self.triangle_uvs.reshape(-1, 2).astype(np.float64))
            m.triangle_material_ids = o3d.utility.IntVector(np.zeros(len(self.faces), np.int32))
            m.textures = [o3d.geometry.Image(np.ascontiguousarray(self.texture[::-1, :, ::-1]))]
        return m

    def sample_points(self, n: int = 1000, seed: int = 0) -> np.ndarray:
        """``n`` points uniformly on the surface (area-weighted), (n, 3), deterministic per seed.

        Written with numpy (not Open3D's sampler) so that metrics are reproducible.
        """
        key = (n, seed)
        if key not in self._samples:
            rng = np.random.default_rng(seed)
            tri = self.vertices[self.faces]
            area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
            idx = rng.choice(len(tri), size=n, p=area / area.sum())
            r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
            t = tri[idx]
            self._samples[key] = (1 - r1) * t[:, 0] + r1 * (1 - r2) * t[:, 1] + r1 * r2 * t[:, 2]
        return self._samples[key]

    def decimated(self, max_triangles: int) -> "ObjectModel":
        """A simplified copy with at most ``max_triangles`` faces (Open3D quadric decimation)."""
        if len(self.faces) <= max_triangles:
            return self
        m = self.to_open3d().simplify_quadric_decimation(int(max_triangles))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ObjectModel(np.asarray(m.vertices), np.asarray(m.triangles), name=self.name + "_decimated")

    def check_units(self, pose, camera, name: str = "pose") -> None:
        """Warn when object size and distance suggest a unit mistake (e.g. m vs mm)."""
        z = float(np.asarray(pose)[2, 3])
        ratio = abs(z) / max(self.diameter, 1e-12)
        px = self.diameter * camera.K[0, 0] / max(abs(z), 1e-12)
        if ratio > 300 or px < 4:
            warnings.warn(f"{name}: object of diameter {self.diameter:.4g} units at distance {z:.4g} spans "
                          f"{px:.2f} px: are mesh and pose in the same units (mm vs m, x1000)?", stacklevel=3)
        elif ratio < 0.2:
            warnings.warn(f"{name}: object of diameter {self.diameter:.4g} units is only {z:.4g} units from the "
                          "camera: are mesh and pose in the same units (x1000)?", stacklevel=3)


def _diameter(V: np.ndarray) -> float:
    """Largest distance between two vertices, via the convex hull."""
    from scipy.spatial import ConvexHull  # here, not at the top: ``import gotrack_cv`` stays free of scipy.spatial
    from scipy.spatial.distance import pdist

    try:
        pts = V[ConvexHull(V).vertices]
    except Exception:  # flat or degenerate meshes: fall back to a subsample
        pts = V[:: max(1, len(V) // 2000)]
    return float(pdist(pts).max()) if len(pts) > 1 else 0.0
