"""What is installed: versions, cores, flow backends, matchers, ONNX providers, shipped models
(``gotrack-cv info``; paste it into a bug report)."""
from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from ..core._version import __version__
from ..learned.onnx import shipped_model
from ..matchers import available_matchers
from ..tracking.track import tracker_flows


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def _open3d() -> str:
    """The open3d module as Python imports it, and the distribution that installed it (``open3d`` or
    the CPU-only ``open3d-cpu``, which installs the same module)."""
    try:
        import open3d
    except ImportError as exc:
        return f"open3d not importable ({exc})"
    dist = next((d for d in ("open3d-cpu", "open3d") if _version(d) != "not installed"), None)
    return f"open3d {open3d.__version__}" + (f" (package {dist})" if dist else "")


def environment() -> list[str]:
    """One line per fact about this installation."""

    xfeat = shipped_model("xfeat.onnx")
    return [f"gotrack_cv {__version__} ({Path(__file__).parents[1]})",
            f"python {platform.python_version()}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}",
            f"opencv {cv2.__version__}, numpy {np.__version__}, onnxruntime {ort.__version__}, "
            f"{_open3d()}, scipy {_version('scipy')}, scikit-image {_version('scikit-image')}",
            f"flows: {', '.join(tracker_flows())}",
            f"matchers: {', '.join(available_matchers())}",
            f"onnx providers: {', '.join(ort.get_available_providers())}",
            f"xfeat model: {xfeat} ({'found' if os.path.isfile(xfeat) else 'missing'})"]
