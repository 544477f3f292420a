"""Swap optical-flow backends and matchers: by name, by object, and with your own class.

    python examples/swap_backends.py [--frames N]

* Frame-to-frame flow of the tracker: ``TrackerGoTrack.Params(flow=...)``, a name from
  ``gotrack_cv.available_flows()`` or any object with ``calc(img0, img1) -> (H, W, 2) flow``
  (subclass ``gotrack_cv.FlowBackend``); ``register_flow`` makes your class selectable by name.
* Model-to-frame matcher of the refiner: ``JointRefiner.Params(matcher=...)``, a name from
  ``gotrack_cv.available_matchers()`` or a ``gotrack_cv.Matcher`` instance, e.g. a FlowMatcher
  on another flow backend.
Each variant tracks the same generated clip; the table shows accuracy and speed.
"""
import argparse
import time

import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv.data.synthetic import make_sequence
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.core.geometry import rotation_error_deg, translation_error
from gotrack_cv.matchers import FlowMatcher


class HalfResDIS(gt.FlowBackend):
    """A user flow backend: DIS on half-resolution images, flow scaled back up."""

    name = "half_res_dis"

    def __init__(self):
        self.dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_FAST)

    def calc(self, img0, img1):
        g0, g1 = (cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) if i.ndim == 3 else i for i in (img0, img1))
        h, w = g0.shape
        small = self.dis.calc(cv2.pyrDown(g0), cv2.pyrDown(g1), None)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR) * 2.0


ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--frames", type=int, default=20, help="length of the generated clip (default 20)")
args = ap.parse_args()
if args.frames < 2:
    ap.error(f"--frames: need at least 2, got {args.frames}")

gt.register_flow("half_res_dis", lambda **kw: HalfResDIS())   # now also selectable by name

print("flow backends:", ", ".join(gt.available_flows()))
print("matchers:     ", ", ".join(gt.available_matchers()))

model = meshes.textured_box()
camera = synthetic.rbot_camera().scaled(0.5)
frames = list(make_sequence(model, camera, args.frames, seed=2))
default = gt.TrackerGoTrack.Params()

variants = {
    # name -> (flow, flow_kwargs, matcher)
    f"default ({default.points.flow} + {default.refiner.matcher})": (default.points.flow, {}, default.refiner.matcher),
    "flow by name: dis": ("dis", {}, "flow"),
    "flow by name: farneback": ("farneback", {}, "flow"),
    "flow by object: HalfResDIS()": (HalfResDIS(), {}, "flow"),
    "flow registered: 'half_res_dis'": ("half_res_dis", {}, "flow"),
    "matcher by name: xfeat+flow (ONNX)": ("dis", {}, "xfeat+flow"),
    "matcher by object: FlowMatcher(dis_fast)": ("dis", {}, FlowMatcher(flow="dis_fast")),
}
print(f"\n{'variant':44s} {'rot deg':>8s} {'trans mm':>9s} {'ms/frame':>9s} {'registrations':>13s}")
for name, (flow, flow_kwargs, matcher) in variants.items():
    params = gt.TrackerGoTrack.Params(points=gt.TrackerGoTrack.PointParams(flow=flow, flow_kwargs=flow_kwargs),
                                      refiner=gt.JointRefiner.Params(matcher=matcher))
    tracker = gt.TrackerGoTrack.create(model, camera, params)
    tracker.init(frames[0].bgr, frames[0].pose)
    err = []
    for f in frames[1:]:
        ok, pose = tracker.update(f.bgr)
        err.append((rotation_error_deg(pose, f.pose), translation_error(pose, f.pose)))
    e = np.mean(err, axis=0)
    st = tracker.stats
    print(f"{name:44s} {e[0]:8.2f} {e[1]:9.2f} {st.mean_ms:9.1f} {st.registrations:6d} in {st.frames:3d}")

# the refiner alone, matcher by name or object
f = frames[len(frames) // 2]
pose0 = gt.geometry.perturb_pose(f.pose, np.random.default_rng(0), 10.0, 10.0)
for matcher in ("flow", "xfeat+flow", FlowMatcher(flow="farneback")):
    refiner = gt.JointRefiner.create(model, camera, gt.JointRefiner.Params(matcher=matcher))
    t0 = time.perf_counter()
    res = refiner.refine(f.bgr, pose0)
    label = matcher if isinstance(matcher, str) else f"{type(matcher).__name__}(farneback)"
    print(f"refine with {label:26s} ok={res.ok!s:5s} q={res.score:.2f} rot err {rotation_error_deg(res.pose, f.pose):5.2f} deg "
          f"({1e3 * (time.perf_counter() - t0):.0f} ms; from 10 deg / 10 mm)")
