"""Video files written frame by frame with ``cv2.VideoWriter``, and the browser-playable codec probe."""
from __future__ import annotations

import os
from collections.abc import Iterable

import cv2
import numpy as np

from ..core.camera import as_bgr
from ..core.errors import InvalidInputError


# MP4 codecs that web browsers play, best first: H.264 ("avc1"; the pip OpenCV wheels cannot
# encode it), then VP9 in MP4 ("vp09"; Chrome, Firefox, Edge, Safari 14+).  "mp4v" (MPEG-4
# Part 2) is always available but plays only in desktop players (VLC, ffplay).
BROWSER_FOURCCS = ("avc1", "vp09")
_BROWSER_FOURCC: list = []  # probe result, cached: [fourcc or None]


def browser_fourcc() -> str | None:
    """The first of :data:`BROWSER_FOURCCS` this OpenCV build can write to .mp4, or None.

    Probed once per process by writing a two-frame clip to a temporary folder (FFmpeg's
    messages about unavailable encoders are captured, not printed)."""
    import tempfile

    from ..core.native import captured_native_output

    if not _BROWSER_FOURCC:
        found = None
        with tempfile.TemporaryDirectory() as d, captured_native_output((1, 2)):
            for fcc in BROWSER_FOURCCS:
                path = os.path.join(d, f"probe_{fcc}.mp4")
                w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*fcc), 30.0, (64, 64))
                ok = w.isOpened()
                if ok:
                    for _ in range(2):
                        w.write(np.zeros((64, 64, 3), np.uint8))
                w.release()
                if ok and os.path.getsize(path) > 0:
                    found = fcc
                    break
        _BROWSER_FOURCC.append(found)
    return _BROWSER_FOURCC[0]


class VideoOut:
    """A video file written frame by frame; opened on the first frame (its size fixes the
    video's), closed by :meth:`close` or at the end of a ``with`` block.

    ``fourcc``: ``"mp4v"`` (fast, every OpenCV build) or :func:`browser_fourcc`'s choice."""

    def __init__(self, path, fps: float = 30.0, fourcc: str = "mp4v"):
        if not np.isfinite(fps) or fps <= 0:
            raise InvalidInputError(f"fps: expected a positive frame rate, got {fps!r}")
        self.path, self.fps, self.fourcc = os.fspath(path), float(fps), fourcc
        self.writer, self.size, self.n = None, None, 0

    def write(self, frame) -> None:
        f = as_bgr(frame, f"frames[{self.n}]")
        if self.writer is None:
            self.size = (f.shape[1], f.shape[0])
            self.writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*self.fourcc), self.fps, self.size)
            if not self.writer.isOpened():
                raise InvalidInputError(f"path: cv2.VideoWriter could not open {self.path!r} with fourcc "
                                        f"{self.fourcc!r} (folder missing, or extension/codec not supported by this "
                                        "OpenCV build? use .mp4 or .avi)")
        elif (f.shape[1], f.shape[0]) != self.size:
            raise InvalidInputError(f"frames[{self.n}]: size {f.shape[1]}x{f.shape[0]} differs from the first "
                                    f"frame's {self.size[0]}x{self.size[1]}")
        self.writer.write(f)
        self.n += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_video(path, frames: Iterable, fps: float = 30.0, fourcc: str = "mp4v") -> int:
    """Write BGR (or grayscale) frames of one size to ``path`` with ``cv2.VideoWriter``;
    returns the number of frames written."""
    with VideoOut(path, fps, fourcc) as out:
        for f in frames:
            out.write(f)
    if out.n == 0:
        raise InvalidInputError("frames: no frames to write")
    return out.n
