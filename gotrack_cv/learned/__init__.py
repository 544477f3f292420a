"""Learned models through onnxruntime: the session and model contracts (:mod:`.onnx`), and the
"onnx" flow backend it registers."""
from .onnx import FitToModel, OnnxFlow, OnnxSession, select_providers, shipped_model

__all__ = ["FitToModel", "OnnxFlow", "OnnxSession", "select_providers", "shipped_model"]
