"""Training pairs for the GoTrack network (issue 20): a template rendered at a perturbed pose in
the refiner's virtual crop camera, and the crop of an image drawn at the true pose over a photo,
with the exact template -> crop flow and visibility (docs/METHOD.md, section Correspondences).

The image side carries the render-to-photo gap of :mod:`gotrack_cv.data.domain_gap` (albedo
jitter, Phong with coloured light, white balance, clutter) and more: hand-like and photo
occluders in front of the object, gamma and contrast, motion or defocus blur, noise, JPEG
artefacts and grey cameras.  The template side is exactly what the refiner renders
(:class:`~gotrack_cv.core.render.RaycastRenderer`, default light, grey background).

Ground truth: a template pixel u_t with depth z is the model point X; its crop pixel is the
projection of X at the true pose, u_c = u_t + flow.  It is *visible* when u_c is inside the crop,
the object's own depth at u_c (rendered at the true pose) is X's depth (no self-occlusion) and no
occluder covers u_c.  Everything is deterministic per seed; units follow the model (mm).
"""
from __future__ import annotations

import glob
import os
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.crop import make_crop
from ..core.errors import InvalidInputError
from ..core.geometry import invert, perturb_pose, transform_points
from ..core.model import ObjectModel
from ..core.render import Light, RaycastRenderer
from .domain_gap import Gap, GapRenderer
from .images import PHOTOS, photo, procedural_texture
from .meshes import textured_blob, textured_box
from .motion import HandOccluder
from .synthetic import random_pose


@dataclass
class PairParams:
    """How training pairs are drawn."""

    crop_size: int = 224                 # template / crop size (px, square; the network's input)
    margin: float = 1.15                 # crop padding around the bounding sphere (the refiner's default)
    max_rot_deg: float = 35.0            # start-pose rotation error, uniform in [0, this] (deg)
    trans_per_deg: float = 0.0015        # start-pose translation error per degree, as a share of the diameter
    diameter_px: tuple = (55.0, 220.0)   # the object's diameter in the image (px), log-uniform in this range
    occlusion: float = 0.6               # probability of occluders in front of the object ...
    hand: float = 0.5                    # ... of which this share are hand-like (the rest photo polygons)
    grey_camera: float = 0.1             # probability of a grey (monochrome) image
    jpeg: tuple = (35, 95)               # JPEG quality range of the image
    clutter: int = 3                     # other meshes drawn behind the object (up to this many)
    noise: tuple = (1.0, 8.0)            # sensor noise sigma range (grey levels); per-pixel, per channel
    detail: float = 0.0                  # unmodelled surface detail: multiplicative photo texture on the object, +-this
    shadow: float = 0.0                  # probability of a soft cast shadow over the object
    gap: Gap = field(default_factory=lambda: Gap(clutter=0, blur=0.0, noise=0.0))  # albedo / light gap
    camera: Camera = field(default_factory=lambda: Camera(
        [[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]], 640, 480))  # a VGA camera like LM-O's


def photo_gap_params(**overrides) -> PairParams:
    """The stronger photo gap of the second recipe (issue 32): albedo hue +-25 deg, saturation and
    gain +-0.45, coloured light +-0.45, stronger highlights, white balance +-0.25, unmodelled surface
    detail +-35 %, soft cast shadows on half the images, sensor noise up to 14 grey levels."""
    gap = Gap(hue_deg=25.0, saturation=0.45, albedo_gain=0.45, specular=0.8, light_color=0.45,
              white_balance=0.25, clutter=0, blur=0.0, noise=0.0)
    return PairParams(**{**dict(gap=gap, noise=(1.0, 14.0), detail=0.35, shadow=0.5), **overrides})


@dataclass
class Pair:
    """One training pair, all in the crop camera: ``template`` (S, S, 3) BGR rendered at
    ``pose0`` with ``template_mask`` / ``template_depth``; ``crop`` (S, S, 3) BGR of the image at
    ``pose_gt``; ``flow`` (S, S, 2) float32 template -> crop px (0 off the mask); ``visible``
    (S, S) bool; ``K`` the crop camera's 3x3; ``object`` the mesh's name; ``rot_deg`` the
    start-pose error."""

    template: np.ndarray
    template_mask: np.ndarray
    template_depth: np.ndarray
    crop: np.ndarray
    flow: np.ndarray
    visible: np.ndarray
    K: np.ndarray
    pose0: np.ndarray
    pose_gt: np.ndarray
    object: str
    rot_deg: float


def _rescaled(model: ObjectModel, diameter: float, name: str) -> ObjectModel:
    s = diameter / model.diameter
    V = (model.vertices - model.center) * s
    return ObjectModel(V, model.faces, model.vertex_colors, model.triangle_uvs, model.texture, name=name)


def _photo_coloured(model: ObjectModel, rng, name: str) -> ObjectModel:
    """Vertex colours taken from a photo / procedural texture by a planar projection along a random
    axis (the mesh is subdivided first so the colours carry detail)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(model.vertices), o3d.utility.Vector3iVector(model.faces))
    while len(m.triangles) < 12000:
        m = m.subdivide_midpoint(1)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles)
    tex = procedural_texture(512, seed=int(rng.integers(1 << 20)), photo_share=rng.uniform(0.3, 0.9))
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    uv = (V - V.min(0)) @ Q[:, :2]
    uv = (uv - uv.min(0)) / max(np.ptp(uv, 0).max(), 1e-9) * 511
    col = tex[uv[:, 1].astype(int), uv[:, 0].astype(int)][:, ::-1] / 255.0
    return ObjectModel(V, F, vertex_colors=col, name=name)


def _grey(model: ObjectModel, rng, name: str) -> ObjectModel:
    c = np.clip(rng.uniform(0.25, 0.85) * rng.uniform(0.85, 1.15, 3), 0, 1)
    return ObjectModel(model.vertices, model.faces, vertex_colors=np.tile(c, (len(model.vertices), 1)), name=name)


def mesh_files(roots) -> list[str]:
    """Mesh files (OBJ, STL, PLY) under the folders ``roots``, sorted (reproducible order)."""
    out = []
    for r in roots:
        for ext in ("obj", "stl", "ply"):
            out += glob.glob(os.path.join(os.fspath(r), "**", f"*.{ext}"), recursive=True)
    return sorted(out)


def training_objects(n: int = 48, seed: int = 0, mesh_roots=(), grey_share: float = 0.3) -> list[ObjectModel]:
    """``n`` training meshes in mm (diameters 80-250 mm), none of them LM-O's: generated boxes and
    blobs with photo textures, meshes found under ``mesh_roots`` (e.g. pybullet_data / robosuite
    assets extracted by ``tools/train_gotrack.py``) with their own texture or photo-derived vertex
    colours, and ``grey_share`` of them as uniformly coloured (grey CAD) variants."""
    rng = np.random.default_rng(seed)
    files = mesh_files(mesh_roots)
    files = [files[i] for i in rng.permutation(len(files))]
    out: list[ObjectModel] = []
    k = 0
    while len(out) < n:
        i = len(out)
        d = float(np.exp(rng.uniform(np.log(80.0), np.log(250.0))))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if files and i % 3 != 2 and k < len(files):  # two thirds from files while they last
                path, k = files[k], k + 1
                try:
                    m = ObjectModel.load(path)
                except Exception:  # an unreadable asset is skipped, not fatal
                    continue
                if len(m.faces) < 12 or len(m.faces) > 200000:
                    continue
                name = os.path.basename(os.path.dirname(path)) + "/" + m.name
                m = _rescaled(m, d, name)
                if not m.has_color or rng.random() < 0.5:
                    m = _photo_coloured(m, rng, name)
            elif i % 2:
                ext = rng.uniform(0.35, 1.0, 3)
                m = textured_box(tuple(d * ext / np.linalg.norm(ext)), seed=int(rng.integers(1 << 20)),
                                 subdivisions=4, texture_size=512, name=f"box{i}")
            else:
                m = textured_blob(d / 2, triangles=8000, seed=int(rng.integers(1 << 20)),
                                  bumpiness=rng.uniform(0.05, 0.5), name=f"blob{i}")
            if rng.random() < grey_share:
                m = _grey(m, rng, m.name + " (grey)")
        out.append(m)
    return out


_PHOTO_CACHE: dict = {}


def _photo(name: str) -> np.ndarray:
    if name not in _PHOTO_CACHE:
        _PHOTO_CACHE[name] = photo(name)
    return _PHOTO_CACHE[name]


def _backdrop(w: int, h: int, rng) -> np.ndarray:
    """A random crop of one or two blended photos (resized to cover ``w`` x ``h``)."""
    def one():
        img = _photo(PHOTOS[int(rng.integers(len(PHOTOS)))])
        s = max(w / img.shape[1], h / img.shape[0]) * rng.uniform(1.0, 2.5)
        x0, y0 = rng.uniform(0, 1, 2) * (np.array(img.shape[1::-1]) * s - (w, h))
        M = np.float32([[s, 0, -x0], [0, s, -y0]])
        return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    bg = one()
    return cv2.addWeighted(bg, 0.5, one(), 0.5, 0) if rng.random() < 0.3 else bg


def _photo_occluder(shape, center, radius_px, rng) -> tuple[np.ndarray, np.ndarray]:
    """(mask uint8, BGR image) of a photo-textured polygon reaching over the object from outside."""
    h, w = shape
    a = rng.uniform(0, 2 * np.pi)
    c = np.asarray(center) + radius_px * rng.uniform(0.5, 1.4) * np.array([np.cos(a), np.sin(a)])
    ang = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8))))
    r = radius_px * rng.uniform(0.4, 1.0, len(ang))
    pts = (c + np.stack([np.cos(ang), np.sin(ang)], 1) * r[:, None]).astype(np.int32)
    m = np.zeros((h, w), np.uint8)
    cv2.fillPoly(m, [pts], 1, cv2.LINE_AA)
    return m, np.clip(_backdrop(w, h, rng) * rng.uniform(0.5, 1.2), 0, 255)


class PairGenerator:
    """Draws :class:`Pair` objects for a list of models; ``pair(i)`` is deterministic in (seed, i).

    The image is drawn in a region-of-interest camera around the object (the part of the
    ``params.camera`` frame that the crop can see), which is what makes a pair cost ~0.2-0.4 s.
    """

    def __init__(self, models, params: PairParams | None = None, seed: int = 0):
        if not models:
            raise InvalidInputError("models: expected at least one training mesh")
        self.models, self.p, self.seed = list(models), params or PairParams(), int(seed)
        self._scenes: dict = {}

    def _scene(self, k: int):
        """(template renderer, gap renderer) of model ``k``, built once."""
        if k not in self._scenes:
            m = self.models[k]
            self._scenes[k] = (RaycastRenderer(m), GapRenderer(m, self.p.camera, self.p.gap))
        return self._scenes[k]

    def _clutter(self, img, cam: Camera, rng, skip: int) -> np.ndarray:
        """Other training meshes drawn (plain Lambert, random light) at random poses in ``img``."""
        for _ in range(int(rng.integers(0, self.p.clutter + 1))):
            k = int(rng.integers(len(self.models)))
            if k == skip:
                continue
            m = self.models[k]
            r_px = rng.uniform(0.3, 0.8) * cam.width
            T = random_pose(m, cam, rng, distance=m.diameter * cam.K[0, 0] / r_px, margin=-0.2)
            light = Light((*rng.normal(0, 0.7, 2), -1.0), rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.8))
            r = self._scene(k)[0].render(T, cam, light=light, roi=True)
            img = np.where(r.mask[..., None], r.bgr * rng.uniform(0.6, 1.2, 3), img)
        return img

    def pair(self, i: int) -> Pair:
        p = self.p
        rng = np.random.default_rng([self.seed, int(i)])
        k = int(rng.integers(len(self.models)))
        model = self.models[k]
        tmpl_r, gap = self._scene(k)
        d_px = np.exp(rng.uniform(*np.log(p.diameter_px)))
        T_gt = random_pose(model, p.camera, rng, distance=model.diameter * p.camera.K[0, 0] / d_px, margin=0.05)
        rot = float(rng.uniform(0.0, p.max_rot_deg))
        T0 = perturb_pose(T_gt, rng, rot, rot * p.trans_per_deg * model.diameter)
        # the region of the frame around the object, as a camera of its own
        center = p.camera.project(transform_points(T_gt, model.center))[0]
        radius_px = model.radius * p.camera.K[0, 0] / T_gt[2, 3]
        side = int(np.ceil(2 * radius_px * (p.margin + 0.6))) + 8
        K = p.camera.K.copy()
        K[:2, 2] += side / 2.0 - center
        cam = Camera(K, side, side)
        gap.camera, gap.rng = cam, np.random.default_rng([self.seed, int(i), 1])
        bg = self._clutter(_backdrop(side, side, rng).astype(np.float32), cam, rng, k)
        fr = gap.frame(T_gt, bg.astype(np.uint8))
        img = self._surface(fr.bgr.astype(np.float32), fr.mask, radius_px, rng, p)
        occ = np.zeros((side, side), np.uint8)
        c_roi = np.array([side / 2.0, side / 2.0])
        if rng.random() < p.occlusion:
            for _ in range(int(rng.integers(1, 3))):
                if rng.random() < p.hand:
                    hand = HandOccluder(seed=int(rng.integers(1 << 30)), period=1e9)
                    drawn, free = hand(np.clip(img, 0, 255).astype(np.uint8), np.ones((side, side), bool), 0,
                                       c_roi, radius_px * rng.uniform(0.6, 1.4))
                    m, img = (~free).astype(np.uint8), drawn.astype(np.float32)
                else:
                    m, src = _photo_occluder((side, side), c_roi, radius_px, rng)
                    img = np.where(m[..., None] > 0, src, img)
                occ |= m
        img = self._camera_effects(img, rng, p)
        # the crop camera of the refiner at the start pose; template as the refiner renders it
        crop = make_crop(model, T0, cam, p.crop_size, p.margin)
        T0c, Tgc = crop.pose_to_crop(T0), crop.pose_to_crop(T_gt)
        t = tmpl_r.render(T0c, crop.camera)
        crop_img = crop.warp(img)
        occ_c = crop.warp(occ, interpolation=cv2.INTER_NEAREST) > 0
        g = tmpl_r.render(Tgc, crop.camera)
        flow, vis = self._ground_truth(t.depth, t.mask, crop.camera, T0c, Tgc, g.depth, g.mask, occ_c, model.diameter)
        return Pair(t.bgr, t.mask, t.depth, crop_img, flow, vis, crop.camera.K.copy(), T0c, Tgc, model.name, rot)

    @staticmethod
    def _ground_truth(depth0, mask0, cam, T0c, Tgc, depth_gt, mask_gt, occ, diameter):
        """Flow (S, S, 2) and visibility (S, S) of every template pixel (module docstring)."""
        S = mask0.shape[0]
        ys, xs = np.nonzero(mask0)
        uv = np.stack([xs, ys], 1).astype(np.float64)
        X = transform_points(invert(T0c), cam.backproject(uv, depth0[ys, xs].astype(np.float64)))
        P = transform_points(Tgc, X)
        uc = cam.project(P)
        flow = np.zeros((S, S, 2), np.float32)
        flow[ys, xs] = uc - uv
        xi, yi = np.round(uc[:, 0]).astype(int), np.round(uc[:, 1]).astype(int)
        inside = (xi >= 0) & (yi >= 0) & (xi < S) & (yi < S) & (P[:, 2] > 0)
        v = np.zeros(len(xs), bool)
        xi, yi = np.clip(xi, 0, S - 1), np.clip(yi, 0, S - 1)
        # the own surface at u_c is the same point (3x3 min depth: robust at silhouette pixels)
        d_min = cv2.erode(np.where(mask_gt, depth_gt, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
        v = inside & mask_gt[yi, xi] & (P[:, 2] <= d_min[yi, xi] + 0.02 * diameter) & ~occ[yi, xi]
        vis = np.zeros((S, S), bool)
        vis[ys, xs] = v
        return flow, vis

    @staticmethod
    def _surface(img, mask, radius_px, rng, p: PairParams) -> np.ndarray:
        """What the model's colours lack (``detail``: a photo texture multiplied onto the object) and
        soft cast shadows (``shadow``: a blurred polygon darkening object and background); off at 0."""
        h, w = mask.shape
        if p.detail > 0 and mask.any():
            tex = _backdrop(w, h, rng).astype(np.float32).mean(-1)
            tex = cv2.GaussianBlur(tex, (0, 0), rng.uniform(0.5, 2.0))
            tex = (tex - tex.mean()) / max(float(tex.std()), 1e-3)
            gain = 1.0 + np.clip(tex * rng.uniform(0.3, 1.0) * p.detail / 2.0, -p.detail, p.detail)
            img = np.where(mask[..., None], img * gain[..., None], img)
        if p.shadow > 0 and rng.random() < p.shadow:
            c = np.array([w, h]) / 2.0 + rng.normal(0, 0.5, 2) * radius_px
            ang = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8))))
            r = radius_px * rng.uniform(0.5, 1.5, len(ang))
            pts = (c + np.stack([np.cos(ang), np.sin(ang)], 1) * r[:, None]).astype(np.int32)
            sh = np.zeros((h, w), np.float32)
            cv2.fillPoly(sh, [pts], 1.0, cv2.LINE_AA)
            sh = cv2.GaussianBlur(sh, (0, 0), max(radius_px * rng.uniform(0.03, 0.25), 0.5))
            img = img * (1.0 - rng.uniform(0.3, 0.7) * sh)[..., None]
        return img

    @staticmethod
    def _camera_effects(img, rng, p: PairParams) -> np.ndarray:
        """Gamma / contrast, motion or defocus blur, noise, grey camera, JPEG (uint8 out)."""
        x = np.clip(img, 0, 255) / 255.0
        x = np.clip(x ** rng.uniform(0.7, 1.4) * rng.uniform(0.7, 1.2) + rng.uniform(-0.08, 0.08), 0, 1)
        x = (x * 255).astype(np.float32)
        b = rng.random()
        if b < 0.3:
            L = int(rng.integers(3, 8))
            kern = np.zeros((L, L), np.float32)
            kern[L // 2] = 1.0 / L
            R = cv2.getRotationMatrix2D(((L - 1) / 2, (L - 1) / 2), rng.uniform(0, 180), 1.0)
            kern = cv2.warpAffine(kern, R, (L, L))
            x = cv2.filter2D(x, -1, kern / max(kern.sum(), 1e-6))
        elif b < 0.8:
            x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.5))
        x = x + rng.normal(0, rng.uniform(*p.noise), x.shape)
        out = np.clip(x, 0, 255).astype(np.uint8)
        if rng.random() < p.grey_camera:
            out = cv2.cvtColor(cv2.cvtColor(out, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
        q = int(rng.integers(p.jpeg[0], p.jpeg[1] + 1))
        return cv2.imdecode(cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])[1], cv2.IMREAD_COLOR)
