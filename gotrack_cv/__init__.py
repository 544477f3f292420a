"""gotrack_cv: CAD-based 6DoF object pose refinement and tracking for OpenCV apps (GoTrack).

Pose convention: 4x4 float64 model->camera, OpenCV camera axes (x right, y down, z forward),
translation in the mesh's own units. See :mod:`gotrack_cv.core.geometry`.

The names below are the public interface (``__all__``); the command line, the demo and the
evaluation protocols sit on top of it in :mod:`gotrack_cv.app`, which this package never imports.
"""
from . import viz
from .core import geometry, metrics
from .core._version import __version__
from .core.boxes import box_from_pose
from .core.camera import Camera
from .core.crop import VirtualCrop, make_crop
from .core.errors import GoTrackError, InputFileError, InvalidInputError, InvalidTypeError, ModelFileError
from .core.geometry import look_at_pose, pose_from_rt, pose_from_rvec_tvec, rvec_tvec_from_pose
from .core.flow import FlowBackend, available_flows, create_flow, register_flow
from .core.model import ObjectModel
from .core.pnp import PnPParams, solve_pnp
from .core.registry import Registry
from .core.render import Light, RaycastRenderer, Renderer, Rendering, create_renderer
from .core.timing import Timings
from .data.io import FrameSource, load_camera, load_mesh, load_pose, parse_pose, pose_to_json
from .matchers import Matcher, Matches, Template, available_matchers, create_matcher, register_matcher
from . import learned  # registers the "onnx" flow backend
from .pose.refine import JointRefiner, RefineResult
from .pose.register import Registration, GoTrackRefiner, RegistrationResult
from .pose.estimate import EstimateResult, PoseEstimator
from .tracking.track import TrackerGoTrack, TrackerStats
from .tracking.multi import MultiTracker

# old names of the refiners (before issue 30), kept for one release
_RENAMED = {"Refiner": "JointRefiner", "RegistrationRefiner": "GoTrackRefiner"}


def __getattr__(name):
    if name in _RENAMED:
        import warnings

        warnings.warn(f"gotrack_cv.{name} is now gotrack_cv.{_RENAMED[name]}; the old name goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return globals()[_RENAMED[name]]
    raise AttributeError(f"module 'gotrack_cv' has no attribute {name!r}")


__all__ = [
    "__version__",
    # modules: pose geometry, pose metrics (ADD, ADD-S, BOP recalls), drawing
    "geometry", "metrics", "viz",
    # errors
    "GoTrackError", "InvalidInputError", "InvalidTypeError", "InputFileError", "ModelFileError",
    # pose helpers (4x4 model->camera <-> cv2.solvePnP's rvec/tvec, R/t; a camera looking at a point)
    "pose_from_rvec_tvec", "rvec_tvec_from_pose", "pose_from_rt", "look_at_pose",
    # inputs: camera, mesh, poses, frames
    "Camera", "ObjectModel", "FrameSource", "load_camera", "load_mesh", "load_pose", "parse_pose", "pose_to_json",
    # rendering, crops, boxes
    "Renderer", "RaycastRenderer", "Rendering", "Light", "create_renderer", "VirtualCrop", "make_crop",
    "box_from_pose",
    # matchers, flow backends, PnP, plug-in registries, timings
    "Matcher", "Matches", "Template", "available_matchers", "create_matcher", "register_matcher",
    "FlowBackend", "available_flows", "create_flow", "register_flow", "PnPParams", "solve_pnp", "Registry",
    "Timings",
    # one image: the refiners (the joint region + edge fit, the default; GoTrack's render -> match -> PnP
    # registrations) and the pose estimator from a box
    "JointRefiner", "RefineResult", "GoTrackRefiner", "Registration", "RegistrationResult", "PoseEstimator",
    "EstimateResult",
    # video: trackers
    "TrackerGoTrack", "TrackerStats", "MultiTracker",
]
