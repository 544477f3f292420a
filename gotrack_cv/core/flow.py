"""Dense optical flow backends behind one small interface.

``FlowBackend.calc(img0, img1) -> flow`` with ``img0``/``img1`` (H, W) uint8 grayscale or
(H, W, 3) uint8 BGR of equal size, ``flow`` (H, W, 2) float32 such that pixel ``(x, y)`` of
``img0`` moves to ``(x + flow[y, x, 0], y + flow[y, x, 1])`` in ``img1``.

Select by name with :func:`create_flow` (``"lk"``, ``"dis"``, ``"dis_ultrafast"``, ``"dis_fast"``,
``"dis_medium"``, ``"farneback"``, ``"rlof"``, ``"deepflow"``, ``"tvl1"``, ``"onnx"``) or pass any object
with a ``calc`` method.  ``"lk"`` is the tracker's default: ``TrackerGoTrack`` runs pyramidal Lucas-Kanade
sparsely at its tracked points; as a dense backend it is Lucas-Kanade on a grid, interpolated.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
import cv2
import numpy as np

from .camera import as_gray, as_bgr
from .errors import InvalidInputError
from .registry import Registry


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


class SparseToDenseLK(FlowBackend):
    """Pyramidal Lucas-Kanade on a grid of points, interpolated to a dense field
    (``cv2.optflow.calcOpticalFlowSparseToDense``, contrib): the dense form of the tracker's ``"lk"``."""

    name = "lk"

    def __init__(self, grid_step: int = 8, k: int = 128, sigma: float = 0.05):
        self.args = (int(grid_step), int(k), float(sigma))

    def calc(self, img0, img1):
        g0, g1 = as_gray(img0, "img0"), as_gray(img1, "img1")
        _check_pair(g0, g1)
        return cv2.optflow.calcOpticalFlowSparseToDense(g0, g1, None, *self.args)


class _OptflowBackend(FlowBackend):
    """Wraps a ``cv2.optflow`` DenseOpticalFlow object (contrib), made by ``cv2.optflow.<create>()``."""

    def __init__(self, name: str, create: str, color: bool = False):
        self.name = name
        self.impl = getattr(cv2.optflow, create)()
        self.color = color

    def calc(self, img0, img1):
        conv = as_bgr if self.color else as_gray
        a, b = conv(img0, "img0"), conv(img1, "img1")
        _check_pair(a, b)
        return self.impl.calc(a, b, None)


FLOWS = Registry("flow", "backend", lambda obj: callable(getattr(obj, "calc", None)),
                 "an object with calc(img0, img1)")
# "dis": tuned for frame-to-frame tracking on ~160 px crops: the ultrafast preset at the
# finest scale 0 (benchmarks/flow_match.py: 0.10 px median error vs 0.19 at scale 1 and 0.69
# at the preset's own scale 2, for ~2.4 ms; tracking drift drops ~2x)
FLOWS.register("lk", SparseToDenseLK)  # the tracker runs "lk" sparsely, at its points (tracking.track)
FLOWS.register("dis", DISFlow, preset="ultrafast", finest_scale=0)
FLOWS.register("dis_ultrafast", DISFlow, preset="ultrafast")
FLOWS.register("dis_fast", DISFlow, preset="fast")
FLOWS.register("dis_medium", DISFlow, preset="medium")
FLOWS.register("farneback", FarnebackFlow)
FLOWS.register("rlof", _OptflowBackend, name="rlof", create="DenseRLOFOpticalFlow_create", color=True)
FLOWS.register("deepflow", _OptflowBackend, name="deepflow", create="createOptFlow_DeepFlow")
FLOWS.register("tvl1", _OptflowBackend, name="tvl1", create="DualTVL1OpticalFlow_create")


def register_flow(name: str, factory, /, **preset) -> None:
    """Make ``factory(**preset, **kwargs)`` selectable as ``flow=name``."""
    FLOWS.register(name, factory, **preset)


def available_flows() -> list[str]:
    """Names accepted by :func:`create_flow`."""
    return FLOWS.available()


def create_flow(spec="dis", **kwargs) -> FlowBackend:
    """A flow backend from a name in :func:`available_flows`, or any object with ``calc``."""
    return FLOWS.create(spec, **kwargs)
