"""Drawing: pose overlays, flow colours, template panels and contact sheets (:mod:`.draw`), error
plots (:mod:`.plot`) and video files (:mod:`.video`), all with OpenCV.  Imports only :mod:`gotrack_cv.core`."""
from .draw import (as_renderer, contact_sheet, draw_axes, draw_contour, draw_pose, draw_status, flow_to_color,
                   frame_status, render_mask, template_panel)
from .plot import plot_errors
from .video import BROWSER_FOURCCS, VideoOut, browser_fourcc, write_video

__all__ = ["draw_pose", "draw_axes", "draw_contour", "draw_status", "frame_status", "render_mask", "as_renderer",
           "flow_to_color", "template_panel", "contact_sheet", "plot_errors", "write_video", "VideoOut",
           "browser_fourcc", "BROWSER_FOURCCS"]
