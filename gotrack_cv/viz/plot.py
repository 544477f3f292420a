"""Line plots of per-frame values (errors, scores), drawn with OpenCV (no matplotlib)."""
from __future__ import annotations

import os
from collections.abc import Mapping

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from .draw import FONT, PALETTE, _ipts, _positive_int


def _ticks(lo: float, hi: float, n: int = 6, integer: bool = False) -> np.ndarray:
    """Round-number ticks covering [lo, hi] (steps 1, 2, 5 x 10^k)."""
    raw = max((hi - lo) / max(n - 1, 1), 1e-12)
    mag = 10.0 ** np.floor(np.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw * (1 - 1e-9))
    if integer:
        step = max(step, 1.0)
    return np.arange(np.floor(lo / step + 1e-9), np.ceil(hi / step - 1e-9) + 1) * step


def _fmt(v: float) -> str:
    return f"{round(float(v), 10):g}"


def plot_errors(series: Mapping, path=None, ylabel: str = "error", title: str = "",
                size: tuple[int, int] = (800, 400)) -> np.ndarray:
    """Line plot of per-frame values: ``series`` maps name -> 1D array (x = frame index; NaN
    breaks the line).  Drawn with OpenCV, size (W, H) px; written to PNG ``path`` when given."""
    if not isinstance(series, Mapping) or not series:
        raise InvalidInputError("series: expected a non-empty dict name -> 1D array")
    data = {}
    for k, v in series.items():
        a = np.asarray(v, dtype=np.float64)
        if a.ndim != 1 or a.size == 0:
            raise InvalidInputError(f"series[{k!r}]: expected a non-empty 1D array, got shape {a.shape}")
        data[str(k)] = a
    W, H = (_positive_int(s, "size") for s in size)
    L, R, Tm, B = 70, 20, 36, 46
    if W < L + R + 50 or H < Tm + B + 50:
        raise InvalidInputError(f"size: plot of {W}x{H} px is too small (at least {L + R + 50}x{Tm + B + 50})")
    fin = np.concatenate([a[np.isfinite(a)] for a in data.values()])
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    lo = min(lo, 0.0)
    hi = hi if hi > lo else lo + 1.0
    yt = _ticks(lo, hi)
    xt = _ticks(0, max(max(len(a) for a in data.values()) - 1, 1), 8, integer=True)
    X0, X1, Y0, Y1 = L, W - R, H - B, Tm

    def px(x, y):
        return np.stack([X0 + (x - xt[0]) / (xt[-1] - xt[0]) * (X1 - X0),
                         Y0 - (y - yt[0]) / (yt[-1] - yt[0]) * (Y0 - Y1)], -1)

    img = np.full((H, W, 3), 255, np.uint8)
    for v in yt:
        y = int(round(px(0, v)[1]))
        cv2.line(img, (X0, y), (X1, y), (225, 225, 225), 1)
        s = _fmt(v)
        tw = cv2.getTextSize(s, FONT, 0.4, 1)[0][0]
        cv2.putText(img, s, (X0 - 6 - tw, y + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for v in xt:
        x = int(round(px(v, 0)[0]))
        cv2.line(img, (x, Y0), (x, Y0 + 4), (0, 0, 0), 1)
        s = _fmt(v)
        tw = cv2.getTextSize(s, FONT, 0.4, 1)[0][0]
        cv2.putText(img, s, (x - tw // 2, Y0 + 18), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (X0, Y1), (X1, Y0), (0, 0, 0), 1)
    cv2.putText(img, "frame", ((X0 + X1) // 2 - 20, H - 10), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    tw, th = cv2.getTextSize(ylabel, FONT, 0.5, 1)[0]
    lab = np.full((th + 8, tw + 4, 3), 255, np.uint8)
    cv2.putText(lab, ylabel, (2, th + 2), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    lab = cv2.rotate(lab, cv2.ROTATE_90_COUNTERCLOCKWISE)[: Y0 - Y1]
    yc = max(Y1, (Y0 + Y1 - lab.shape[0]) // 2)
    img[yc:yc + lab.shape[0], 4:4 + lab.shape[1]] = lab
    if title:
        tw = cv2.getTextSize(title, FONT, 0.6, 1)[0][0]
        cv2.putText(img, title, ((W - tw) // 2, 24), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (name, a) in enumerate(data.items()):
        c = PALETTE[k % len(PALETTE)]
        pts = px(np.arange(len(a), dtype=np.float64), a)
        ok = np.isfinite(a)
        runs = np.split(np.arange(len(a)), np.flatnonzero(np.diff(ok.astype(np.int8))) + 1)
        for r in runs:
            if ok[r[0]]:
                if len(r) == 1:
                    cv2.circle(img, _ipts(pts[r])[0, 0], 2, c, -1, cv2.LINE_AA)
                else:
                    cv2.polylines(img, [_ipts(pts[r])], False, c, 2, cv2.LINE_AA)
    tw = max(cv2.getTextSize(n, FONT, 0.45, 1)[0][0] for n in data)
    lx = X1 - tw - 52
    cv2.rectangle(img, (lx, Y1 + 6), (X1 - 6, Y1 + 12 + 18 * len(data)), (255, 255, 255), -1)
    cv2.rectangle(img, (lx, Y1 + 6), (X1 - 6, Y1 + 12 + 18 * len(data)), (160, 160, 160), 1)
    for k, name in enumerate(data):
        y = Y1 + 22 + 18 * k
        cv2.line(img, (lx + 8, y - 4), (lx + 32, y - 4), PALETTE[k % len(PALETTE)], 2, cv2.LINE_AA)
        cv2.putText(img, name, (lx + 40, y), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if path is not None and not cv2.imwrite(os.fspath(path), img):
        raise InvalidInputError(f"path: could not write the plot to {os.fspath(path)!r} (folder missing? extension?)")
    return img
