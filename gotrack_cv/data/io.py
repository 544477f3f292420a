"""Input files of a tracking or refinement job: camera, mesh, poses, frames (video or folder).

Pose files are JSON in any of these forms, model->camera, OpenCV axes, translation in mesh
units (see :mod:`gotrack_cv.core.geometry`):

* a 4x4 (or 3x4) nested list, or ``{"pose": 4x4}``;
* ``{"R": 3x3 or 9 row-major, "t": 3}`` (also BOP's ``{"cam_R_m2c", "cam_t_m2c"}``);
* ``{"rvec": 3 (Rodrigues, rad), "tvec": 3}`` as used by ``cv2.solvePnP``.

Camera files: ``{"K": 3x3 or 9, "width", "height", "dist"?}`` or a BOP ``camera.json``
(``fx, fy, cx, cy, width, height``).  Every problem raises
:class:`~gotrack_cv.core.errors.InputFileError` (or :class:`~gotrack_cv.core.errors.ModelFileError` for
meshes) with the file's path in the message.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.errors import InputFileError, InvalidInputError
from ..core.files import need_file, read_json
from ..core.geometry import as_pose, pose_from_rt, pose_from_rvec_tvec
from ..core.model import ObjectModel

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def load_camera(path) -> Camera:
    """A :class:`~gotrack_cv.core.camera.Camera` from a camera JSON file (forms in the module docstring)."""
    return Camera.from_json(path)


def load_mesh(path) -> ObjectModel:
    """An :class:`~gotrack_cv.core.model.ObjectModel` from a PLY, OBJ, GLB/GLTF, STL or OFF file."""
    need_file(path, "mesh file")
    return ObjectModel.load(path)


def parse_pose(d, where: str = "pose") -> np.ndarray:
    """A 4x4 model->camera pose from parsed JSON in one of the forms of the module docstring;
    ``where`` (e.g. the file name) starts every error message."""

    def nums(v, n, key):
        try:
            a = np.asarray(v, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputFileError(f"{where}: '{key}' must be {n} numbers") from None
        if a.size != n:
            raise InputFileError(f"{where}: '{key}' must be {n} numbers, got {a.size}")
        return a

    if isinstance(d, dict):
        if "pose" in d:
            return parse_pose(d["pose"], where)
        if "R" in d and "t" in d:
            T = pose_from_rt(nums(d["R"], 9, "R").reshape(3, 3), nums(d["t"], 3, "t"))
        elif "cam_R_m2c" in d and "cam_t_m2c" in d:
            T = pose_from_rt(nums(d["cam_R_m2c"], 9, "cam_R_m2c").reshape(3, 3), nums(d["cam_t_m2c"], 3, "cam_t_m2c"))
        elif "rvec" in d and "tvec" in d:
            T = pose_from_rvec_tvec(nums(d["rvec"], 3, "rvec"), nums(d["tvec"], 3, "tvec"))
        else:
            raise InputFileError(f"{where}: expected keys 'pose', 'R'+'t', 'rvec'+'tvec' or 'cam_R_m2c'+'cam_t_m2c', "
                                 f"got {sorted(d)}")
    else:
        try:
            T = np.asarray(d, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputFileError(f"{where}: expected a 4x4 list of numbers or an object with R/t or rvec/tvec") from None
    try:
        return as_pose(T, where)  # its messages start with "<where>: "
    except (ValueError, TypeError) as exc:
        raise InputFileError(str(exc)) from None


def load_pose(path) -> np.ndarray:
    """A 4x4 model->camera pose from a JSON file (forms in the module docstring)."""
    return parse_pose(read_json(path, "pose file"), str(path))


def pose_to_json(T) -> list:
    """A pose as a nested list of floats (the 4x4 form :func:`load_pose` reads)."""
    return [[float(v) for v in row] for row in np.asarray(T)]


class FrameSource:
    """Frames of a video file or of a folder of images (in file-name order), as BGR uint8.

    Iterating yields ``(index, name, image)``.  A video that stops decoding before the frame
    count in its header (corrupt data) ends the iteration with a warning and sets
    :attr:`truncated`; one that decodes no frame at all raises.
    """

    def __init__(self, video=None, frames_dir=None):
        self.cap, self.files, self.fps = None, None, 30.0
        self.truncated = False  # the video ended before its header's frame count
        self.n_read = 0  # frames delivered so far
        if (video is None) == (frames_dir is None):
            raise InvalidInputError("FrameSource: give exactly one of video or frames_dir")
        if video is not None:
            need_file(video, "video file")
            self.name = str(video)
            cap = cv2.VideoCapture(str(video))
            if not cap.isOpened():
                raise InputFileError(f"{video}: cannot open the video (unreadable or unsupported format)")
            self.cap = cap
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            self.total = n if n > 0 else None
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if fps and np.isfinite(fps) and 0 < fps < 1000 else 30.0
        else:
            d = Path(frames_dir)
            if not d.is_dir():
                raise InputFileError(f"{frames_dir}: frames folder not found" if not d.exists()
                                     else f"{frames_dir}: not a folder")
            self.name = str(frames_dir)
            self.files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXTS)
            if not self.files:
                raise InputFileError(f"{frames_dir}: no images ({', '.join(IMAGE_EXTS)}) in the folder")
            self.total = len(self.files)

    def __iter__(self):
        if self.cap is not None:
            yield from self._video()
        else:
            for i, p in enumerate(self.files):
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:
                    raise InputFileError(f"{p}: unreadable image")
                self.n_read = i + 1
                yield i, str(p), img

    def _video(self):
        i = 0
        try:
            while True:
                ok, img = self.cap.read()
                if not ok or img is None:
                    break
                self.n_read = i + 1
                yield i, self.name, img
                i += 1
        finally:
            self.cap.release()
        if i == 0:
            raise InputFileError(f"{self.name}: no frame could be decoded (corrupt or unsupported video)")
        if self.total is not None and i < self.total:
            self.truncated = True
            warnings.warn(f"{self.name}: the video ended after {i} of its {self.total} frames "
                          "(corrupt or truncated data); the rest was not tracked", stacklevel=2)
