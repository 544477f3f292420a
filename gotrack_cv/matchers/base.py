"""The matcher interface and its data: :class:`Template`, :class:`Matches`, :func:`quality`.

A matcher implements docs/METHOD.md, section Correspondences: for template pixels inside the
mask it predicts where the same surface point is in the crop and how likely it is visible
there.  All coordinates are pixels of the crop camera (template and crop share it).

Plug-in interface: subclass :class:`Matcher`, implement ``match`` and register a factory with
:func:`register_matcher` to make it selectable by name.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np

from ..core.camera import as_bgr
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.registry import Registry


@dataclass
class Template:
    """A rendering of the model seen by the crop camera.

    ``bgr`` (H, W, 3) uint8, ``depth`` (H, W) float32 z in model units (0 off the object),
    ``mask`` (H, W) bool, ``camera`` the crop :class:`~gotrack_cv.core.camera.Camera`,
    ``pose`` the 4x4 model->crop-camera pose it was rendered at.
    """

    bgr: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    camera: object
    pose: np.ndarray


@dataclass
class Matches:
    """``template_xy`` (N, 2) and ``crop_xy`` (N, 2) float32 pixels, ``weights`` (N,) in (0, 1].

    ``n_candidates``: how many template pixels the matcher considered (0 = unknown).  Those it
    rejected count as full-weight outliers in the quality score (see :func:`quality`).
    ``flow`` (H, W, 2) template -> crop and ``visibility`` (H, W) weights: dense maps of a
    flow-based matcher, for visualisation (None otherwise); :meth:`subset` keeps them.
    """

    template_xy: np.ndarray
    crop_xy: np.ndarray
    weights: np.ndarray
    n_candidates: int = 0
    flow: np.ndarray | None = None
    visibility: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.template_xy.shape[0])

    @staticmethod
    def empty() -> "Matches":
        z = np.zeros((0, 2), np.float32)
        return Matches(z, z.copy(), np.zeros(0, np.float32))

    def subset(self, idx) -> "Matches":
        return Matches(self.template_xy[idx], self.crop_xy[idx], self.weights[idx], self.n_candidates,
                       self.flow, self.visibility)

    @staticmethod
    def concat(parts) -> "Matches":
        """The parts' matches one after the other; ``n_candidates``: sum over the parts of
        max(n_candidates, matches) (a part that does not know counts its matches); the first
        dense ``flow`` / ``visibility`` found is kept."""
        parts = list(parts)
        n_cand = sum(max(p.n_candidates, len(p)) for p in parts)
        flow = next((p.flow for p in parts if p.flow is not None), None)
        vis = next((p.visibility for p in parts if p.visibility is not None), None)
        full = [p for p in parts if len(p)]
        if not full:
            out = Matches.empty()
        else:
            out = Matches(np.concatenate([p.template_xy for p in full]), np.concatenate([p.crop_xy for p in full]),
                          np.concatenate([p.weights for p in full]))
        out.n_candidates, out.flow, out.visibility = n_cand, flow, vis
        return out


def quality(weights: np.ndarray, inliers: np.ndarray, n_candidates: int = 0) -> float:
    """GoTrack's quality q = inlier weight / total weight, in [0, 1] (docs/METHOD.md, section Quality).

    Deviation for matchers without a learned visibility prior: template pixels the matcher
    considered but rejected (``n_candidates - len(weights)``) count as outliers of weight 1,
    so a pose supported by a small, scattered set of matches scores low.
    """
    w = np.asarray(weights, np.float64)
    total = w.sum() + max(int(n_candidates) - len(w), 0)
    return float(w[inliers].sum() / total) if total > 0 else 0.0


class Matcher(ABC):
    """Template + crop -> :class:`Matches`."""

    name = "matcher"

    @abstractmethod
    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        """``crop_bgr`` is the (H, W, 3) uint8 image warped into ``template.camera``."""


def checked_arrays(template: Template, crop_bgr):
    """Validated (template BGR, bool mask, crop BGR) of a matcher's inputs (learned matchers)."""
    tpl, crop = as_bgr(template.bgr, "template.bgr"), as_bgr(crop_bgr, "crop_bgr")
    mask = np.asarray(template.mask).astype(bool)
    if mask.shape != tpl.shape[:2]:
        raise InvalidInputError(f"template.mask: shape {mask.shape} differs from template.bgr {tpl.shape[:2]}")
    return tpl, mask, crop


def make_params(cls, params, overrides: dict, who: str):
    """``params`` (an instance of the dataclass ``cls``, or None for the defaults) with the
    fields in ``overrides`` replaced; unknown names raise :class:`InvalidInputError`."""
    if params is None:
        params = cls()
    elif not isinstance(params, cls):
        raise InvalidTypeError(f"{who}: params must be a {cls.__qualname__}, got {type(params).__name__}")
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise InvalidInputError(f"{who}: unknown option(s) {unknown}; {cls.__qualname__} has {names}")
    return replace(params, **overrides)


MATCHERS = Registry("matcher", "matcher", lambda obj: isinstance(obj, Matcher), "a Matcher instance")


def register_matcher(name: str, factory: Callable[..., Matcher], /, **preset) -> None:
    """Make ``factory(**preset, **kwargs)`` selectable as ``matcher=name``."""
    MATCHERS.register(name, factory, **preset)


def available_matchers() -> list[str]:
    """Names accepted by :func:`create_matcher`."""
    return MATCHERS.available()


def create_matcher(spec="flow", **kwargs) -> Matcher:
    """A matcher from a name in :func:`available_matchers` or a :class:`Matcher` instance."""
    return MATCHERS.create(spec, **kwargs)
