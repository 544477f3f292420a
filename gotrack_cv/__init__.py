"""gotrack_cv: CAD-based 6DoF object pose refinement and tracking for OpenCV apps (GoTrack).

Pose convention: 4x4 float64 model->camera, OpenCV camera axes (x right, y down, z forward),
translation in the mesh's own units. See :mod:`gotrack_cv.core.geometry`.
"""
from .core import geometry
from .app import metrics, viz
from .core.boxes import box_from_pose
from .core.camera import Camera
from .core.crop import VirtualCrop, make_crop
from .core.errors import GoTrackError, InputFileError, InvalidInputError, InvalidTypeError, ModelFileError
from .core.model import ObjectModel
from .app.io import FrameSource, load_camera, load_mesh, load_pose, parse_pose, pose_to_json
from .core.render import Light, RaycastRenderer, Renderer, Rendering, create_renderer

from .core._version import __version__
from .matchers import Matcher, Matches, Template, available_matchers, create_matcher, register_matcher
from .core.flow import FlowBackend, available_flows, create_flow, register_flow
from .core.pnp import PnPParams, solve_pnp
from .core.registry import Registry
from .core.timing import Timings
from .pose.refine import Refiner, RefineResult
from .pose.register import Registration, RegistrationRefiner, RegistrationResult
from . import learned  # registers the "onnx" flow backend
from .tracking.track import TrackerGoTrack, TrackerStats
from .tracking.multi import MultiTracker
from .pose.estimate import EstimateResult, PoseEstimator
