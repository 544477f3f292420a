"""Dense optical flow backends behind one small interface.

``FlowBackend.calc(img0, img1) -> flow`` with ``img0``/``img1`` (H, W) uint8 grayscale or
(H, W, 3) uint8 BGR of equal size, ``flow`` (H, W, 2) float32 such that pixel ``(x, y)`` of
``img0`` moves to ``(x + flow[y, x, 0], y + flow[y, x, 1])`` in ``img1``.

Select by name with :func:`create_flow` (``"dis"``, ``"dis_ultrafast"``, ``"dis_fast"``, ``"dis_medium"``,
``"farneback"``, ``"rlof"``, ``"deepflow"``, ``"tvl1"``, ``"onnx"``) or pass any object
with a ``calc`` method.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Callable

import cv2
import numpy as np

from .camera import as_gray, as_bgr
from .errors import InvalidInputError


class FlowBackend(ABC):
    name = "flow"

    @abstractmethod
    def calc(self, img0: np.ndarray, img1: np.ndarray) -> np.ndarray:
        """(H, W, 2) float32 flow from ``img0`` to ``img1``."""


def _check_pair(img0, img1):
    if img0.shape[:2] != img1.shape[:2]:
        raise InvalidInputError(f"flow: image sizes differ: {img0.shape[:2]} vs {img1.shape[:2]}")


class DISFlow(FlowBackend):
    """``cv2.DISOpticalFlow`` (Kroeger et al. 2016) with a preset; the default backend."""

    PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
               "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}

    def __init__(self, preset: str = "fast", finest_scale: int | None = None,
                 patch_size: int | None = None, patch_stride: int | None = None,
                 use_spatial_propagation: bool = True):
        if preset not in self.PRESETS:
            raise InvalidInputError(f"preset: expected one of {sorted(self.PRESETS)}, got {preset!r}")
        self.name = f"dis_{preset}"
        self.dis = cv2.DISOpticalFlow.create(self.PRESETS[preset])
        if finest_scale is not None:
            self.dis.setFinestScale(int(finest_scale))
        if patch_size is not None:
            self.dis.setPatchSize(int(patch_size))
        if patch_stride is not None:
            self.dis.setPatchStride(int(patch_stride))
        self.dis.setUseSpatialPropagation(bool(use_spatial_propagation))

    def calc(self, img0, img1):
        g0, g1 = as_gray(img0, "img0"), as_gray(img1, "img1")
        _check_pair(g0, g1)
        return self.dis.calc(g0, g1, None)


class FarnebackFlow(FlowBackend):
    """``cv2.calcOpticalFlowFarneback`` (polynomial expansion)."""

    name = "farneback"

    def __init__(self, pyr_scale=0.5, levels=4, winsize=15, iterations=3, poly_n=5, poly_sigma=1.1):
        self.args = (pyr_scale, levels, winsize, iterations, poly_n, poly_sigma, 0)

    def calc(self, img0, img1):
        g0, g1 = as_gray(img0, "img0"), as_gray(img1, "img1")
        _check_pair(g0, g1)
        return cv2.calcOpticalFlowFarneback(g0, g1, None, *self.args)


class _OptflowBackend(FlowBackend):
    """Wraps a ``cv2.optflow`` / ``cv2`` DenseOpticalFlow object (contrib)."""

    def __init__(self, name: str, factory, color: bool = False):
        self.name = name
        self.impl = factory()
        self.color = color

    def calc(self, img0, img1):
        conv = as_bgr if self.color else as_gray
        a, b = conv(img0, "img0"), conv(img1, "img1")
        _check_pair(a, b)
        return self.impl.calc(a, b, None)


_FLOWS: dict[str, Callable[..., FlowBackend]] = {
    # "dis": tuned for frame-to-frame tracking on ~160 px crops: the ultrafast preset at the
    # finest scale 0 (benchmarks/flow_match.py: 0.10 px median error vs 0.19 at scale 1 and 0.69
    # at the preset's own scale 2, for ~2.4 ms; tracking drift drops ~2x)
    "dis": lambda **kw: DISFlow(**{"preset": "ultrafast", "finest_scale": 0, **kw}),
    "dis_ultrafast": lambda **kw: DISFlow("ultrafast", **kw),
    "dis_fast": lambda **kw: DISFlow("fast", **kw),
    "dis_medium": lambda **kw: DISFlow("medium", **kw),
    "farneback": lambda **kw: FarnebackFlow(**kw),
    "rlof": lambda **kw: _OptflowBackend("rlof", cv2.optflow.DenseRLOFOpticalFlow_create, color=True),
    "deepflow": lambda **kw: _OptflowBackend("deepflow", cv2.optflow.createOptFlow_DeepFlow),
    "tvl1": lambda **kw: _OptflowBackend("tvl1", cv2.optflow.DualTVL1OpticalFlow_create),
}


def register_flow(name: str, factory: Callable[..., FlowBackend]) -> None:
    """Make ``factory(**kwargs)`` selectable as ``flow=name``."""
    _FLOWS[name.lower()] = factory


def available_flows() -> list[str]:
    return sorted(_FLOWS)


def create_flow(spec="dis", **kwargs) -> FlowBackend:
    """A flow backend from a name in :func:`available_flows`, or any object with ``calc``."""
    if not isinstance(spec, str):
        if callable(getattr(spec, "calc", None)):
            return spec
        raise InvalidInputError(f"flow: expected a backend name or an object with calc(img0, img1), got {spec!r}")
    key = spec.lower()
    if key not in _FLOWS:
        raise InvalidInputError(f"flow: unknown backend {spec!r}; available: {available_flows()}")
    return _FLOWS[key](**kwargs)
