"""The settings of :class:`~gotrack_cv.tracking.track.TrackerGoTrack`, one dataclass per component
(nested in ``TrackerGoTrack.Params``): the point tracks, the joint fit over the cues, the motion
prediction, the loss detector (:class:`~gotrack_cv.tracking.health.LossParams`) and the recovery.

The flat keywords of earlier releases (``TrackerGoTrack.Params(flow="farneback")``) still work for
one release: :func:`accept_flat` maps each to its new place with a ``DeprecationWarning``.
"""
from __future__ import annotations

import dataclasses
import functools
import warnings
from dataclasses import dataclass, field

from ..core.errors import InvalidInputError
from ..core.params import check_params
from ..cues.edges import EdgeParams
from ..cues.region import RegionParams
from ..fit.optimize import FitParams
from .search import SearchParams


def _edges() -> EdgeParams:
    return EdgeParams(contour="views", search=6, min_contrast=12.0, normalize=False)


@dataclass
class PointParams:
    """The tracked points: seeding, their moves frame to frame, and when their fit accepts a frame."""

    n_points: int = 200          # tracked points per object (well spread frame corners on the object)
    tau_i: float = 0.5           # share of the tracked points that must be fit inliers to accept a frame
    min_points: int = 12         # fewer fit inliers than this: lost
    replenish: float = 0.7       # seed new points when fewer than this share of the last seeding remain
    probation: int = 5           # a new point's fit weight grows to 1 over this many frames
    flow: object = "lk"          # "lk" (sparse pyramidal Lucas-Kanade) or a dense flow backend name/object
    flow_kwargs: dict = field(default_factory=dict)  # keyword arguments of a dense flow backend
    lk_window: int = 11          # Lucas-Kanade window (px)
    lk_levels: int = 3           # Lucas-Kanade pyramid levels above the frame
    fb_px: float = 1.0           # forward-backward round-trip error (px) above which a point is dropped (0: no check)
    threshold: float = 3.0       # reprojection error (px) of a fit inlier
    crop_size: int = 160         # virtual crop (px) of the dense flow backends
    margin: float = 1.15         # padding of that crop around the bounding sphere

    def __post_init__(self):
        check_params(self, ratio=("tau_i",), at_least={"min_points": 6, "lk_window": 3, "lk_levels": 0, "fb_px": 0,
                                                       "probation": 0, "replenish": 0, "crop_size": 32},
                     positive=("threshold", "margin"), where="TrackerGoTrack.Params.points")
        if self.n_points < self.min_points:
            raise InvalidInputError(f"TrackerGoTrack.Params.points.n_points: expected >= min_points ({self.min_points}), "
                                    f"got {self.n_points}")


@dataclass
class JointParams:
    """The joint fit of one tracked frame over the points, the silhouette edges and the region cue."""

    points_fit: FitParams = field(default_factory=lambda: FitParams(iterations=3, final_cost=False))  # the points-only fit from the prediction (only its pose is used)
    edges: bool = True           # silhouette-to-edge cue in the fit and as the per-frame check (score)
    edge_params: EdgeParams = field(default_factory=_edges)  # that cue: no renders, grey frames
    edge_every: int = 1          # the edge cue joins the fit (and re-scores) every N tracked frames
    edge_iterations: int = 1     # without the region cue: Gauss-Newton steps on the points and the edges after the points' fit
    edge_weight: float = 3.0     # weight of the edge cue against the points in the joint fit
    reanchor_every: int = 3      # lift the tracked pixels onto the model again every N edge steps ...
    reanchor: bool = True        # ... when the edges agree with the pose there
    min_score: float = 0.4       # score (edge cue: share of the contour on image edges) for ok without the region cue
    region: bool = True          # the region cue (colour statistics along the contour's normals) in the fit
    region_params: RegionParams = field(default_factory=lambda: RegionParams(view_distance=10.0, reuse_crop=True))  # its settings (views from 10 radii as the edge cue's; one crop per frame)
    region_scales: tuple = (4, 2, 1)  # its segment lengths (crop px), coarse to fine, one joint step each
    region_weight: float = 1.0   # weight of the region cue against the points
    region_boost: float = 5.0    # ... times up to this when the points' texture is weak (1: off; tracking/cue_fit.py region_boost)
    point_texture: float = 2e-3  # corner strength (cv2.cornerMinEigenVal over lk_window) at which a point counts as textured
    region_rate: float = 0.2     # learning rate of its colour statistics on each ok frame (ICG's)
    extra_iterations: int = 2    # at most this many extra fine joint steps, while a step still moves ...
    extra_step_deg: float = 0.3  # ... more than this rotation (deg) or this share of the diameter:
    extra_step: float = 0.003    # ... the residual still pulls

    def __post_init__(self):
        check_params(self, at_least={"edge_every": 1, "edge_iterations": 0, "reanchor_every": 1, "min_score": 0,
                                     "region_boost": 1, "extra_iterations": 0, "extra_step_deg": 0, "extra_step": 0},
                     positive=("edge_weight", "region_weight"), where="TrackerGoTrack.Params.joint")
        if not self.region_scales:
            raise InvalidInputError("TrackerGoTrack.Params.joint.region_scales: expected at least one scale, got ()")


@dataclass
class PredictParams:
    """The motion prediction the next frame's fit starts from."""

    predict: float = 1.0         # constant-velocity motion prediction: share of the last frame's motion (0: off)

    def __post_init__(self):
        check_params(self, at_least={"predict": 0}, where="TrackerGoTrack.Params.motion")


@dataclass
class RecoveryParams:
    """Registration corrections while tracking, and re-acquisition while lost."""

    init_iterations: int = 5     # registration iterations of init's own refinement
    register_every: int = 15     # a registration step every N tracked frames as a correction (0: never)
    register_size: int = 160     # crop (px) of the tracker's registration steps
    trust_score: float = 0.6     # registration q needed to replace the tracked pose
    consistency_px: float = 8.0  # ... and the tracked points' median reprojection (px) at its pose
    reacquire_scales: tuple = (6, 4, 2, 1)  # region-cue fit (2 steps per scale) that re-acquires from the last poses ...
    reacquire_min_region: float = 0.05  # ... where the region separation at its start reaches this
    reacquire_points: float = 0.5  # share of tracked inliers the loss detector is given at such a fit (it has no points yet)
    budget_ms: float = 30.0      # time budget of an update while lost (re-acquisition is spread over frames)
    hypotheses_deg: float = 20.0  # re-acquisition also tries the last pose rotated by this about each axis
    search: SearchParams = field(default_factory=SearchParams)  # whole-image search for a lost object (with the region cue)

    def __post_init__(self):
        check_params(self, at_least={"init_iterations": 0, "register_every": 0, "register_size": 32,
                                     "trust_score": 0, "consistency_px": 0, "hypotheses_deg": 0,
                                     "reacquire_points": 0},
                     positive=("budget_ms",), where="TrackerGoTrack.Params.recovery")


# old flat keyword -> (group, field) of its new place where the field's name changed
RENAMED = {"fit": ("joint", "points_fit")}


def accept_flat(cls, groups: dict, where: str, renamed: dict = RENAMED):
    """Let ``cls(old=value)`` and ``params.old`` work for one release, ``old`` a field of one of
    ``groups`` ({group field of ``cls``: its Params class}) or a key of ``renamed``: each sets / reads
    ``params.<group>.<field>`` and warns with a ``DeprecationWarning`` naming the new place.
    Returns ``cls``."""
    moved = {f.name: (g, f.name) for g, c in groups.items() for f in dataclasses.fields(c)}
    for new in renamed.values():
        moved.pop(new[1], None)
    moved.update(renamed)
    init = cls.__init__

    def warn(name):
        g, f = moved[name]
        warnings.warn(f"{where}.{name} moved to {where}.{g}.{f}: write {where}({g}={groups[g].__name__}({f}=...)) "
                      f"(the flat name goes in the next release)", DeprecationWarning, stacklevel=3)

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        flat = {k: kwargs.pop(k) for k in list(kwargs) if k in moved}
        init(self, *args, **kwargs)
        by_group: dict = {}
        for k, v in flat.items():
            warn(k)
            g, f = moved[k]
            by_group.setdefault(g, {})[f] = v
        for g, changes in by_group.items():
            setattr(self, g, dataclasses.replace(getattr(self, g), **changes))

    def __getattr__(self, name):
        if name in moved:
            warn(name)
            g, f = moved[name]
            return getattr(getattr(self, g), f)
        raise AttributeError(f"{type(self).__qualname__} has no attribute {name!r}")

    cls.__init__ = __init__
    cls.__getattr__ = __getattr__
    return cls
