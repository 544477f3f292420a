"""Matchers: template (rendered at the current pose) + image crop -> weighted 2D-2D matches.

docs/METHOD.md, section Matchers, says what each does and when to use it.  Built-in presets
(name -> class + preset options, like hloc's confs; ``create_matcher(name, **options)``
overrides them):

=================  ===========================================================================
``flow``           :class:`FlowMatcher`: DIS flow on textured pixels + :class:`ShadingMatcher` on
                   the untextured rest (the default)
``contour``        :class:`ContourMatcher`: silhouette edges only
``shading``        :class:`ShadingMatcher`: silhouette + shading alignment on all pixels
``flow+contour``   :class:`CombinedMatcher` of flow (without its shading part) and contour
``combined``       :class:`CombinedMatcher` of ``matchers=(...)`` (default xfeat + flow)
``xfeat``          :class:`XFeatMatcher`: learned sparse keypoints (shipped ONNX model)
``xfeat+flow``     :class:`CombinedMatcher` of xfeat and flow
``onnx``           :class:`OnnxFlowVisibilityMatcher`: the paper's network from your ONNX file
``gotrack``        :class:`GoTrackMatcher`: the GoTrack network (DINOv2 + shipped decoder) proposes,
                   DIS from its flow and from zero refines, fb + NCC + network visibility weigh
=================  ===========================================================================

Plug-ins: subclass :class:`Matcher` and :func:`register_matcher` a factory.
"""
from .base import (MATCHERS, Matcher, Matches, Template, available_matchers, create_matcher, quality,
                   register_matcher)
from .combined import CombinedMatcher
from .contour import ContourMatcher, ContourResult
from .flow import FlowMatcher, FlowResult
from .gotrack import GoTrackMatcher
from .onnx import OnnxFlowVisibilityMatcher
from .shading import Motion, ShadingMatcher, ShadingResult
from .xfeat import XFeatMatcher

register_matcher("flow", FlowMatcher)
register_matcher("contour", ContourMatcher)
register_matcher("shading", ShadingMatcher)
register_matcher("flow+contour", CombinedMatcher, matchers=("flow", "contour"), flow={"shading": False})
register_matcher("combined", CombinedMatcher)
register_matcher("xfeat", XFeatMatcher)
register_matcher("xfeat+flow", CombinedMatcher, matchers=("xfeat", "flow"))
register_matcher("onnx", OnnxFlowVisibilityMatcher)
register_matcher("gotrack", GoTrackMatcher)

__all__ = ["MATCHERS", "CombinedMatcher", "ContourMatcher", "ContourResult", "FlowMatcher", "FlowResult",
           "GoTrackMatcher", "Matcher",
           "Matches", "Motion", "OnnxFlowVisibilityMatcher", "ShadingMatcher", "ShadingResult", "Template",
           "XFeatMatcher", "available_matchers", "create_matcher", "quality", "register_matcher"]
