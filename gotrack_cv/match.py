"""Matchers: template (rendered at the current pose) + image crop -> weighted 2D-2D matches.

A matcher implements METHOD.md section 1 step 3: for template pixels inside the mask it
predicts where the same surface point is in the crop and how likely it is visible there.
All coordinates are pixels of the crop camera (template and crop share it).

Plug-in interface: subclass :class:`Matcher` and implement ``match``; register a factory with
:func:`register_matcher` to make it selectable by name.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import InvalidInputError


@dataclass
class Template:
    """A rendering of the model seen by the crop camera.

    ``bgr`` (H, W, 3) uint8, ``depth`` (H, W) float32 z in model units (0 off the object),
    ``mask`` (H, W) bool, ``camera`` the crop :class:`~gotrack_cv.camera.Camera`,
    ``pose`` the 4x4 model->crop-camera pose it was rendered at.
    """

    bgr: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    camera: object
    pose: np.ndarray


@dataclass
class Matches:
    """``template_xy`` (N, 2) and ``crop_xy`` (N, 2) float32 pixels, ``weights`` (N,) in (0, 1]."""

    template_xy: np.ndarray
    crop_xy: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return int(self.template_xy.shape[0])

    @staticmethod
    def empty() -> "Matches":
        z = np.zeros((0, 2), np.float32)
        return Matches(z, z.copy(), np.zeros(0, np.float32))

    def subset(self, idx) -> "Matches":
        return Matches(self.template_xy[idx], self.crop_xy[idx], self.weights[idx])

    @staticmethod
    def concat(parts) -> "Matches":
        parts = [p for p in parts if len(p)]
        if not parts:
            return Matches.empty()
        return Matches(np.concatenate([p.template_xy for p in parts]),
                       np.concatenate([p.crop_xy for p in parts]),
                       np.concatenate([p.weights for p in parts]))


class Matcher(ABC):
    """Template + crop -> :class:`Matches`."""

    name = "matcher"

    @abstractmethod
    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        """``crop_bgr`` is the (H, W, 3) uint8 image warped into ``template.camera``."""


_MATCHERS: dict[str, Callable[..., Matcher]] = {}


def register_matcher(name: str, factory: Callable[..., Matcher]) -> None:
    """Make ``factory(**kwargs)`` selectable as ``matcher=name``."""
    _MATCHERS[name.lower()] = factory


def available_matchers() -> list[str]:
    return sorted(_MATCHERS)


def create_matcher(spec="flow", **kwargs) -> Matcher:
    """A matcher from a name in :func:`available_matchers` or a :class:`Matcher` instance."""
    if isinstance(spec, Matcher):
        return spec
    if not isinstance(spec, str) or spec.lower() not in _MATCHERS:
        raise InvalidInputError(f"matcher: unknown matcher {spec!r}; available: {available_matchers()}")
    return _MATCHERS[spec.lower()](**kwargs)
