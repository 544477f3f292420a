"""gotrack_cv: CAD-based 6DoF object pose refinement and tracking for OpenCV apps (GoTrack).

Pose convention: 4x4 float64 model->camera, OpenCV camera axes (x right, y down, z forward),
translation in the mesh's own units. See :mod:`gotrack_cv.geometry`.
"""
from . import geometry, metrics, viz
from .camera import Camera
from .crop import VirtualCrop, make_crop
from .errors import GoTrackError, InputFileError, InvalidInputError, InvalidTypeError, ModelFileError
from .model import ObjectModel
from .io import FrameSource, load_camera, load_mesh, load_pose, parse_pose, pose_to_json
from .render import FilamentRenderer, Light, RaycastRenderer, Renderer, Rendering, create_renderer

__version__ = "0.1.0"
from .matchers import Matcher, Matches, Template, available_matchers, create_matcher, register_matcher
from .flow import FlowBackend, available_flows, create_flow, register_flow
from .pnp import PnPParams, solve_pnp
from .registry import Registry
from .timing import Timings
from .refine import Refiner, RefineResult, Registration
from . import learned  # registers the "onnx" flow backend
from .track import TrackerGoTrack, TrackerStats
from .multi import MultiTracker
from .estimate import EstimateResult, PoseEstimator
