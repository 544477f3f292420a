"""Learned models run by onnxruntime (no torch at run time): XFeat, ONNX optical flow, GoTrack net.

Contracts (float32, NCHW; the toolkit feeds N = 1 or 2; H, W dynamic unless the model fixes them):

XFeat, ``matcher="xfeat"`` (:mod:`gotrack_cv.matchers.xfeat`; ``models/xfeat.onnx``, written by
``tools/export_xfeat.py``, ships with the package: :func:`shipped_model`)
  in  ``image`` (N, 1, H, W) gray (mean of R, G, B) in [0, 1], H and W multiples of 32
  out ``feats`` (N, 64, H/8, W/8) descriptors, ``keypoints`` (N, 65, H/8, W/8) logits
      (64 positions of each 8x8 cell + dustbin), ``heatmap`` (N, 1, H/8, W/8) reliability in [0, 1]

Optical flow, ``flow="onnx", model=path`` (``tools/export_raft.py`` writes RAFT in this form)
  in  ``image0``, ``image1`` (N, 3, H, W) RGB in [0, 1] (the model rescales itself, e.g. RAFT's
      [-1, 1]); H, W multiples of 8: images are edge-replicated on the right/bottom and the flow
      cropped back (a model with a fixed H, W instead gets resized images, flow resized back)
  out ``flow`` (N, 2, H, W) pixels (dx, dy): pixel (x, y) of image0 is at (x + dx, y + dy) in image1

GoTrack flow + visibility network, ``matcher="onnx", model=path`` (:mod:`gotrack_cv.matchers.onnx`;
docs/METHOD.md, section Correspondences)
  in  ``template`` (N, 3, H, W) rendered RGB and ``crop`` (N, 3, H, W) image crop, both
      (rgb / 255 - mean) / std with ImageNet mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)
      as DINOv2; optional ``template_mask`` (N, 1, H, W) 1 on the object, 0 elsewhere.  A model with
      a fixed H, W (paper: 280 x 280) gets resized inputs; otherwise H, W are padded to multiples
      of ``multiple`` (default 14, the ViT patch; images edge-replicated, mask zero-padded)
  out ``flow`` (N, 2, H, W) template -> crop in pixels, ``visibility_logits`` (N, 1, H, W);
      template pixels in the mask with sigmoid(logit) > tau_v are kept, weight = sigmoid(logit)
"""
from __future__ import annotations

import os

import cv2
import numpy as np
import onnxruntime as ort

from ..core.camera import as_bgr
from ..core.errors import InvalidInputError, ModelFileError
from ..core.flow import FlowBackend, register_flow

# a source checkout that is not installed keeps the shipped models in the top-level models/
SOURCE_MODELS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "models")
_PROVIDERS = {"cpu": ["CPUExecutionProvider"],
              "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"],
              "tensorrt": ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]}


def shipped_model(name: str) -> str:
    """Path of a model file shipped with the package, e.g. ``shipped_model("xfeat.onnx")``.

    Installed (wheel or editable), the top-level ``models/`` folder is the package
    ``gotrack_cv.models`` (setup.py ``package_dir``) and is found through
    :mod:`importlib.resources`; in a source checkout that is not installed, ``models/`` itself.
    """
    from importlib import resources

    try:
        return os.fspath(resources.files("gotrack_cv.models").joinpath(name))
    except ModuleNotFoundError:
        return os.path.join(SOURCE_MODELS, name)


def select_providers(providers="cpu") -> list[str]:
    """``"cpu"``, ``"cuda"``, ``"tensorrt"``, ``"auto"`` (best available) or a list of ORT provider names."""
    avail = ort.get_available_providers()
    if isinstance(providers, str) and providers.lower() == "auto":
        return [p for p in _PROVIDERS["tensorrt"] if p in avail]
    want = _PROVIDERS.get(providers.lower()) if isinstance(providers, str) else list(providers)
    if not want or want[0] not in avail:
        raise InvalidInputError(f"providers: {providers!r} is not available; onnxruntime has {avail}")
    return [p for p in want if p in avail]


class OnnxSession:
    """An onnxruntime session whose I/O is checked against a contract when it is created.

    ``inputs`` / ``outputs`` map names to shapes (int = fixed dim, None = any); inputs named in
    ``optional`` may be absent.  ``contract`` (text) goes into every :class:`ModelFileError`.
    ``threads``: intra-op threads (None = onnxruntime's default).
    """

    def __init__(self, path, inputs: dict, outputs: dict, contract: str, optional=(),
                 providers="cpu", threads: int | None = None):
        self.path = "<none>" if path is None else os.fspath(path)

        def fail(why):
            raise ModelFileError(f"{self.path}: {why}; expected {contract}")

        if path is None or not os.path.isfile(self.path):
            fail("model file not found" if path is not None else "no model file given (model=path)")
        so = ort.SessionOptions()
        so.log_severity_level = 3  # errors only (no "unused initializer" chatter)
        if threads:
            so.intra_op_num_threads = int(threads)
        # idle workers sleep instead of spinning: a spinning pool takes the core that the matching after
        # each run needs (~60 ms of CPU burnt after a DINOv2 run; benchmarks/profile_speed.py --gotrack)
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        prov = select_providers(providers)
        try:
            self.session = ort.InferenceSession(self.path, so, providers=prov)
        except Exception as exc:  # onnxruntime raises its own Fail / InvalidGraph / InvalidProtobuf
            fail(f"onnxruntime cannot load it ({type(exc).__name__}: {str(exc)[:300]})")
        got_in = {a.name: a.shape for a in self.session.get_inputs()}
        got_out = {a.name: a.shape for a in self.session.get_outputs()}
        if ([n for n in inputs if n not in got_in and n not in optional] + [n for n in outputs if n not in got_out]
                or [n for n in got_in if n not in inputs]):
            fail(f"the model has inputs {list(got_in)} and outputs {list(got_out)}")
        for name, want in (*inputs.items(), *outputs.items()):
            have = got_in.get(name, got_out.get(name))
            if have is not None and (len(have) != len(want) or any(
                    isinstance(w, int) and isinstance(h, int) and h != w for h, w in zip(have, want))):
                fail(f"{name!r} has shape {have}, the contract says {want}")
        self.input_shapes, self.outputs = got_in, list(outputs)

    def fixed_hw(self, name: str):
        """(H, W) when input ``name`` has a fixed spatial size, else None."""
        hw = self.input_shapes[name][2:]
        return tuple(hw) if all(isinstance(d, int) and d > 0 for d in hw) else None

    def run(self, feeds: dict) -> dict:
        """Feeds the model's inputs from ``feeds`` (extra keys ignored) -> {output name: array}."""
        out = self.session.run(self.outputs, {k: v for k, v in feeds.items() if k in self.input_shapes})
        return dict(zip(self.outputs, out))


class FitToModel:
    """Brings (H, W[, C]) images to a model's fixed (H', W') by resizing, or pads them to multiples."""

    def __init__(self, hw, fixed, multiple: int):
        self.h, self.w = hw
        self.fixed, self.mult = fixed, multiple

    def __call__(self, img, nearest=False, zero=False):
        if self.fixed:
            return cv2.resize(img, self.fixed[::-1], interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)
        return cv2.copyMakeBorder(img, 0, -self.h % self.mult, 0, -self.w % self.mult,
                                  cv2.BORDER_CONSTANT if zero else cv2.BORDER_REPLICATE)

    def back(self, x, is_flow=False):
        """(C, H', W') model output -> (H, W, C) on the input grid (flow rescaled to input pixels)."""
        x = x.transpose(1, 2, 0)
        if not self.fixed:
            return np.ascontiguousarray(x[:self.h, :self.w], dtype=np.float32)
        x = cv2.resize(x, (self.w, self.h), interpolation=cv2.INTER_LINEAR).reshape(self.h, self.w, -1)
        return x * np.float32([self.w / self.fixed[1], self.h / self.fixed[0]]) if is_flow else x


FLOW_CONTRACT = ("optical flow: inputs 'image0', 'image1' (N,3,H,W) float32 RGB in [0,1], H,W multiples of 8; "
                 "output 'flow' (N,2,H,W) float32 pixels image0->image1 (gotrack_cv/learned/onnx.py, models/README.md)")


class OnnxFlow(FlowBackend):
    """Dense flow from an ONNX model following the optical-flow contract (module docstring)."""

    name = "onnx"

    def __init__(self, model=None, providers="cpu", threads: int | None = None):
        self.net = OnnxSession(model, {"image0": (None, 3, None, None), "image1": (None, 3, None, None)},
                               {"flow": (None, 2, None, None)}, FLOW_CONTRACT, providers=providers, threads=threads)
        self.fixed = self.net.fixed_hw("image0")

    def calc(self, img0, img1):
        a, b = as_bgr(img0, "img0"), as_bgr(img1, "img1")
        if a.shape != b.shape:
            raise InvalidInputError(f"flow: image sizes differ: {a.shape[:2]} vs {b.shape[:2]}")
        fit = FitToModel(a.shape[:2], self.fixed, 8)
        feeds = {k: (fit(cv2.cvtColor(im, cv2.COLOR_BGR2RGB)).astype(np.float32) / 255).transpose(2, 0, 1)[None]
                 for k, im in (("image0", a), ("image1", b))}
        return fit.back(self.net.run(feeds)["flow"][0], is_flow=True)


register_flow("onnx", OnnxFlow)
