"""BOP format I/O: cameras, scenes (rgb/gray, depth, scene_camera/gt/gt_info), models_info, results.

Poses are 4x4 model->camera matrices in mm (the BOP unit), see :mod:`gotrack_cv.core.geometry`.
Missing files raise :class:`FileNotFoundError` naming the path; malformed files raise
:class:`~gotrack_cv.core.errors.ModelFileError` naming the file.
"""
from __future__ import annotations

import csv
import errno
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..core.camera import Camera, as_bgr
from ..core.errors import InvalidInputError, InvalidTypeError, ModelFileError
from ..core.geometry import as_pose, pose_from_rt, project_to_so3

RESULTS_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


def _missing(path) -> FileNotFoundError:
    return FileNotFoundError(errno.ENOENT, "BOP file not found", str(path))


def _read_json(path, required: bool = True):
    path = Path(path)
    if not path.is_file():
        if required:
            raise _missing(path)
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: malformed JSON ({exc})") from exc


def _jsonable(o):
    if isinstance(o, (np.ndarray, np.generic)):
        return o.tolist()
    raise InvalidTypeError(f"cannot write {type(o).__name__} to JSON")


def _write_json(path, data) -> None:
    Path(path).write_text(json.dumps(data, indent=2, default=_jsonable))


def _read_table(path, required: bool = True) -> dict | None:
    """A JSON object keyed by integer ids (im_id / obj_id), ``None`` when absent and optional."""
    data = _read_json(path, required)
    try:
        return None if data is None else {int(k): v for k, v in data.items()}
    except (AttributeError, ValueError) as exc:
        raise ModelFileError(f"{path}: expected an object keyed by integer ids") from exc


def _float(v, name: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected a number, got {v!r}") from exc
    if not np.isfinite(f):
        raise InvalidInputError(f"{name}: expected a finite number, got {v!r}")
    return f


def _nonneg_int(im_id, name: str = "im_id") -> int:
    if isinstance(im_id, bool) or not isinstance(im_id, (int, np.integer)) or im_id < 0:
        raise InvalidInputError(f"{name}: expected a non-negative integer, got {im_id!r}")
    return int(im_id)


def read_camera_json(path) -> Camera:
    """Camera from a BOP dataset ``camera.json`` (fx, fy, cx, cy, width, height, depth_scale)."""
    try:
        return Camera.from_dict(_read_json(path))
    except (InvalidInputError, TypeError, AttributeError) as exc:
        raise ModelFileError(f"{path}: not a BOP camera ({exc})") from exc


def read_models_info(path) -> dict[int, dict]:
    """``models_info.json`` as {obj_id: {"diameter": mm, "min_x"..., "size_x"..., symmetries...}}."""
    return _read_table(path)


def write_models_info(path, infos: dict) -> None:
    """Write {obj_id: info dict} as a BOP ``models_info.json`` (numpy values are converted)."""
    _write_json(path, {str(_nonneg_int(k, "obj_id")): v for k, v in infos.items()})


@dataclass
class BopScene:
    """One BOP scene folder.  Build it with :func:`read_scene`.

    ``scene_camera`` / ``scene_gt`` / ``scene_gt_info`` are the parsed JSON keyed by int im_id
    (the last two ``None`` when the file is absent); ``im_ids`` are the sorted image ids.
    """

    scene_dir: Path
    im_ids: list[int]
    scene_camera: dict[int, dict]
    scene_gt: dict[int, list[dict]] | None
    scene_gt_info: dict[int, list[dict]] | None
    _size: tuple[int, int] | None = field(default=None, repr=False)

    def _entry(self, table, fname: str, im_id):
        if table is None:
            raise _missing(self.scene_dir / fname)
        try:
            return table[int(im_id)]
        except (KeyError, TypeError, ValueError):
            raise InvalidInputError(f"im_id: {im_id!r} not in {self.scene_dir / fname}") from None

    def camera(self, im_id) -> Camera:
        """Camera of image ``im_id``; width/height from the JSON or else from the first image."""
        d = dict(self._entry(self.scene_camera, "scene_camera.json", im_id))
        if "width" not in d or "height" not in d:
            if self._size is None:
                h, w = self.image(self.im_ids[0]).shape[:2]  # a BOP scene has one image size
                self._size = (w, h)
            d["width"], d["height"] = self._size
        try:
            return Camera.from_dict(d)
        except InvalidInputError as exc:
            raise ModelFileError(f"{self.scene_dir / 'scene_camera.json'}: im_id {im_id}: {exc}") from exc

    def gt(self, im_id) -> list[tuple[int, np.ndarray]]:
        """[(obj_id, 4x4 model->camera pose in mm)] of image ``im_id``; R projected onto SO(3)."""
        entries = self._entry(self.scene_gt, "scene_gt.json", im_id)
        try:
            return [(int(g["obj_id"]), pose_from_rt(project_to_so3(np.reshape(g["cam_R_m2c"], (3, 3))),
                                                    g["cam_t_m2c"]))
                    for g in entries]
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{self.scene_dir / 'scene_gt.json'}: im_id {im_id}: bad entry ({exc})") from exc

    def gt_info(self, im_id) -> list[dict]:
        """``scene_gt_info.json`` dicts of image ``im_id`` (visib_fract, bbox_obj, bbox_visib...),
        in the order of :meth:`gt`."""
        return self._entry(self.scene_gt_info, "scene_gt_info.json", im_id)

    def rgb_path(self, im_id) -> Path:
        """Path of the image: ``rgb/`` or ``gray/``, ``%06d.png`` or ``.jpg``."""
        im_id = _nonneg_int(im_id)
        cands = [self.scene_dir / d / f"{im_id:06d}{ext}" for d in ("rgb", "gray") for ext in (".png", ".jpg")]
        for p in cands:
            if p.is_file():
                return p
        raise _missing(" or ".join(map(str, cands)))

    def image(self, im_id) -> np.ndarray:
        """Image ``im_id`` as BGR uint8 (H, W, 3); gray images are expanded to 3 channels."""
        path = self.rgb_path(im_id)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise ModelFileError(f"{path}: unreadable image")
        return img

    def depth(self, im_id) -> np.ndarray:
        """Depth of image ``im_id`` as float32 (H, W) in mm (``depth/%06d.png`` x depth_scale; 0 = none)."""
        scale = float(self._entry(self.scene_camera, "scene_camera.json", im_id).get("depth_scale", 1.0))
        path = self.scene_dir / "depth" / f"{_nonneg_int(im_id):06d}.png"
        if not path.is_file():
            raise _missing(path)
        d = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
        if d is None:
            raise ModelFileError(f"{path}: unreadable depth image")
        return d.astype(np.float32) * np.float32(scale)


def read_scene(scene_dir) -> BopScene:
    """Open a BOP scene folder (needs ``scene_camera.json``; ``scene_gt*.json`` are optional)."""
    d = Path(scene_dir)
    if not d.is_dir():
        raise _missing(d)
    cam = _read_table(d / "scene_camera.json")
    return BopScene(d, sorted(cam), cam, _read_table(d / "scene_gt.json", False),
                    _read_table(d / "scene_gt_info.json", False))


class BopSceneWriter:
    """Stream frames into a BOP scene folder; images are written at once, JSON on :meth:`close`.

    >>> with BopSceneWriter("scene/000001") as w:
    ...     w.add_frame(0, bgr, camera, [(1, pose)])
    """

    def __init__(self, scene_dir):
        self.scene_dir = Path(scene_dir)
        (self.scene_dir / "rgb").mkdir(parents=True, exist_ok=True)
        self._camera: dict[str, dict] = {}
        self._gt: dict[str, list] = {}
        self._info: dict[str, list] = {}

    def add_frame(self, im_id, image, camera: Camera, objects=(), gt_info=None, depth=None,
                  depth_scale: float = 1.0) -> None:
        """Write one frame.

        ``image`` BGR/gray uint8 matching ``camera``; ``objects`` [(obj_id, 4x4 pose mm)];
        ``gt_info`` one dict per object (or ``None``); ``depth`` (H, W) in mm, stored as uint16
        ``round(depth / depth_scale)`` in ``depth/`` (non-finite -> 0, i.e. no depth).
        """
        im_id = _nonneg_int(im_id)
        if str(im_id) in self._camera:
            raise InvalidInputError(f"im_id: {im_id} was already written")
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected a Camera, got {type(camera).__name__}")
        img = as_bgr(image, "image", camera)
        gts = []
        for i, (obj_id, pose) in enumerate(objects):
            T = as_pose(pose, f"objects[{i}] pose")
            gts.append({"cam_R_m2c": T[:3, :3].reshape(-1).tolist(), "cam_t_m2c": T[:3, 3].tolist(),
                        "obj_id": _nonneg_int(obj_id, f"objects[{i}] obj_id")})
        if gt_info is not None and len(gt_info) != len(gts):
            raise InvalidInputError(f"gt_info: {len(gt_info)} entries for {len(gts)} objects")
        if not _float(depth_scale, "depth_scale") > 0:
            raise InvalidInputError(f"depth_scale: expected a positive number, got {depth_scale!r}")
        if depth is not None:
            self._write_depth(im_id, depth, camera, float(depth_scale))
        self._imwrite(self.scene_dir / "rgb" / f"{im_id:06d}.png", img)
        cam = {"cam_K": camera.K.reshape(-1).tolist(), "depth_scale": float(depth_scale),
               "width": camera.width, "height": camera.height}
        if camera.dist is not None:
            cam["dist"] = camera.dist.tolist()
        self._camera[str(im_id)], self._gt[str(im_id)] = cam, gts
        if gt_info is not None:
            self._info[str(im_id)] = list(gt_info)

    def _write_depth(self, im_id: int, depth, camera: Camera, scale: float) -> None:
        d = np.asarray(depth, dtype=np.float64)
        if d.shape != (camera.height, camera.width):
            raise InvalidInputError(f"depth: expected shape {(camera.height, camera.width)}, got {d.shape}")
        d = np.where(np.isfinite(d), np.round(d / scale), 0.0)
        if d.min() < 0 or d.max() > 65535:
            raise InvalidInputError(f"depth: depth / depth_scale must lie in [0, 65535], got [{d.min()}, {d.max()}]")
        (self.scene_dir / "depth").mkdir(exist_ok=True)
        self._imwrite(self.scene_dir / "depth" / f"{im_id:06d}.png", d.astype(np.uint16))

    @staticmethod
    def _imwrite(path: Path, img: np.ndarray) -> None:
        if not cv2.imwrite(str(path), img):
            raise OSError(f"{path}: cv2.imwrite failed")

    def close(self) -> None:
        """Write scene_camera.json, scene_gt.json and (when any frame had it) scene_gt_info.json."""
        _write_json(self.scene_dir / "scene_camera.json", self._camera)
        _write_json(self.scene_dir / "scene_gt.json", self._gt)
        if self._info:
            _write_json(self.scene_dir / "scene_gt_info.json", self._info)

    def __enter__(self) -> "BopSceneWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_scene(scene_dir, frames) -> None:
    """Write an iterable of frames (dicts of :meth:`BopSceneWriter.add_frame` arguments: im_id,
    image, camera, objects, gt_info?, depth?, depth_scale?); a generator streams them."""
    with BopSceneWriter(scene_dir) as w:
        for f in frames:
            w.add_frame(**f)


def _nums(v, n: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name}: expected {n} numbers, got {type(v).__name__}") from exc
    if a.size != n or not np.isfinite(a).all():
        raise InvalidInputError(f"{name}: expected {n} finite numbers, got shape {np.shape(v)}")
    return a


def write_results_csv(path, rows) -> None:
    """Write BOP results: rows are dicts with scene_id, im_id, obj_id, score, ``pose`` (4x4 mm)
    or ``R`` (3x3 / 9 row-major) and ``t`` (3, mm), and ``time`` (s per image, default -1).

    BOP requires every row of one image to carry the same time; this is checked.
    """
    times: dict[tuple[int, int], float] = {}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RESULTS_HEADER)
        for i, r in enumerate(rows):
            n = f"rows[{i}]"
            missing = {"scene_id", "im_id", "obj_id", "score"} | ({"pose"} if "pose" in r else {"R", "t"})
            if missing - r.keys():
                raise InvalidInputError(f"{n}: missing keys {sorted(missing - r.keys())}")
            T = as_pose(r["pose"], f"{n} pose") if "pose" in r else as_pose(pose_from_rt(
                _nums(r["R"], 9, f"{n} R"), _nums(r["t"], 3, f"{n} t")), f"{n} R")
            key = (_nonneg_int(r["scene_id"], f"{n} scene_id"), _nonneg_int(r["im_id"], f"{n} im_id"))
            time = _float(r.get("time", -1), f"{n} time")
            if times.setdefault(key, time) != time:
                raise InvalidInputError(f"{n} time: {time} differs from {times[key]} for scene/image {key}")
            w.writerow([*key, _nonneg_int(r["obj_id"], f"{n} obj_id"), repr(_float(r["score"], f"{n} score")),
                        " ".join(map(repr, T[:3, :3].reshape(-1).tolist())),
                        " ".join(map(repr, T[:3, 3].tolist())), repr(time)])


def read_results_csv(path) -> list[dict]:
    """Read BOP results: dicts with scene_id, im_id, obj_id (int), score, time (float),
    R (3x3) and t (3,) in mm."""
    path = Path(path)
    if not path.is_file():
        raise _missing(path)
    with open(path, newline="") as f:
        rd = csv.reader(f)
        if next(rd, None) != RESULTS_HEADER:
            raise ModelFileError(f"{path}: header must be {','.join(RESULTS_HEADER)}")
        out = []
        for line, r in enumerate(rd, start=2):
            try:
                s, im, o, score, R, t, time = r
                out.append({"scene_id": int(s), "im_id": int(im), "obj_id": int(o), "score": float(score),
                            "R": np.array(R.split(), dtype=np.float64).reshape(3, 3),
                            "t": np.array(t.split(), dtype=np.float64).reshape(3), "time": float(time)})
            except ValueError as exc:
                raise ModelFileError(f"{path}: line {line}: malformed row ({exc})") from exc
    return out
