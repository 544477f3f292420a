"""The GoTrack network at run time: the frozen DINOv2 ViT-S/14 encoder (:mod:`gotrack_cv.learned.dinov2`,
fetched by the set-up command) and the project's own decoder (``models/gotrack_decoder.onnx``,
trained by ``tools/train_gotrack.py``; model card in models/README.md), both through onnxruntime.

Decoder contract (``DECODER_CONTRACT``, checked at load):
  in  ``template_tokens``, ``crop_tokens`` (N, 384, h, w) float32: DINOv2 patch tokens of the
      template and of the crop (block ``dinov2_block`` of the file's metadata, default 8) as maps,
      row-major like the encoder's tokens; ``template_mask`` (N, 1, 14h, 14w) 1 on the object;
      optional ``template_image``, ``crop_image`` (N, 3, 14h, 14w) ImageNet-normalised RGB (a
      decoder with a pixel-level fine head, recipe ``photo`` of tools/train_gotrack.py, reads them)
  out ``flow`` (N, 2, 14h, 14w) template -> crop in pixels, ``visibility_logits`` and
      ``certainty_logits`` (N, 1, 14h, 14w): sigmoid = probability that the template pixel is
      visible in the crop / that its flow is within 4 px (of a 224 px crop)
A decoder with a fixed h, w (the shipped one: 12 x 12, 168 px) gets its images resized to
14h x 14w and its outputs resized back (flow rescaled); a dynamic one gets them padded to
multiples of 14.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InvalidInputError
from .dinov2 import DIM, PATCH, Encoder
from .onnx import FitToModel, OnnxSession, shipped_model

DECODER_FILE = "gotrack_decoder.onnx"
DECODER_CONTRACT = ("GoTrack decoder: inputs 'template_tokens', 'crop_tokens' (N,384,h,w) float32 DINOv2 patch tokens, "
                    "'template_mask' (N,1,14h,14w), optional 'template_image', 'crop_image' (N,3,14h,14w) "
                    "ImageNet-normalised RGB; outputs 'flow' (N,2,14h,14w) template->crop px, "
                    "'visibility_logits', 'certainty_logits' (N,1,14h,14w) (gotrack_cv/learned/gotrack.py, "
                    "models/README.md)")


@dataclass
class Prediction:
    """Dense outputs on the template grid: ``flow`` (H, W, 2) template -> crop px, ``visibility``
    and ``certainty`` (H, W) probabilities; ``ms`` encoder / decoder wall times."""

    flow: np.ndarray
    visibility: np.ndarray
    certainty: np.ndarray
    ms: dict


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -40, 40)))


class GoTrackNet:
    """DINOv2 encoder + GoTrack decoder: ``predict(template_bgr, mask, crop_bgr) -> Prediction``.

    ``decoder``: an ONNX file following ``DECODER_CONTRACT`` (None: the shipped
    ``models/gotrack_decoder.onnx``); ``encoder``: an :class:`~gotrack_cv.learned.dinov2.Encoder`,
    a DINOv2 ONNX path, or None for the fetched one.  Wrong or missing files raise
    :class:`~gotrack_cv.core.errors.ModelFileError` naming the file and the contract.
    """

    def __init__(self, decoder=None, encoder=None, providers="cpu", threads: int | None = None):
        path = shipped_model(DECODER_FILE) if decoder is None else decoder
        tok = (None, DIM, None, None)
        img = (None, 3, None, None)
        self.decoder = OnnxSession(path, {"template_tokens": tok, "crop_tokens": tok,
                                          "template_mask": (None, 1, None, None), "template_image": img,
                                          "crop_image": img},
                                   {"flow": (None, 2, None, None), "visibility_logits": (None, 1, None, None),
                                    "certainty_logits": (None, 1, None, None)},
                                   DECODER_CONTRACT, optional=("template_image", "crop_image"), providers=providers,
                                   threads=threads)
        self.reads_images = "template_image" in self.decoder.input_shapes
        meta = self.decoder.session.get_modelmeta().custom_metadata_map
        self.block = int(meta.get("dinov2_block", 8))
        grid = self.decoder.fixed_hw("template_tokens")
        self.fixed = (grid[0] * PATCH, grid[1] * PATCH) if grid else None
        self.encoder = encoder if isinstance(encoder, Encoder) else Encoder(encoder, block=self.block,
                                                                            providers=providers, threads=threads)

    def predict(self, template_bgr: np.ndarray, mask: np.ndarray, crop_bgr: np.ndarray) -> Prediction:
        """Flow, visibility and certainty of every template pixel (inputs (H, W, 3) uint8 BGR of one
        size and an (H, W) mask)."""
        if template_bgr.shape != crop_bgr.shape or mask.shape != template_bgr.shape[:2]:
            raise InvalidInputError(f"template {template_bgr.shape}, mask {mask.shape} and crop {crop_bgr.shape} "
                                    "must share one size")
        fit = FitToModel(template_bgr.shape[:2], self.fixed, PATCH)
        both = np.stack([fit(template_bgr), fit(crop_bgr)])
        tok = self.encoder.encode(both, batch=2)
        h, w = tok.grid
        maps = np.ascontiguousarray(tok.tokens.reshape(2, h, w, DIM).transpose(0, 3, 1, 2), dtype=np.float32)
        m = fit(mask.astype(np.float32), nearest=True, zero=True)[None, None]
        t0 = cv2.getTickCount()
        feeds = {"template_tokens": maps[:1], "crop_tokens": maps[1:], "template_mask": m}
        if self.reads_images:
            rgb = Encoder.normalise(both)
            feeds.update(template_image=rgb[:1], crop_image=rgb[1:])
        out = self.decoder.run(feeds)
        dec_ms = (cv2.getTickCount() - t0) / cv2.getTickFrequency() * 1e3
        flow = fit.back(out["flow"][0], is_flow=True)
        vis = _sigmoid(fit.back(out["visibility_logits"][0])[..., 0])
        cert = _sigmoid(fit.back(out["certainty_logits"][0])[..., 0])
        return Prediction(flow, vis, cert, dict(encoder=tok.ms, decoder=dec_ms))
