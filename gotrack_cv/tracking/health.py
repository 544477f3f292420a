"""The tracker's loss detector: is the pose it just fitted still on the object? (docs/METHOD.md,
section Tracking).

Built from what the fit sees at its pose, every tracked frame (:class:`Health`): the region cue's
separation (the colour statistics inside the projected contour against outside), the edge cue's
agreement (share of the contour on image edges), the share of tracked points that stay fit
inliers, and how far the separation fell below its running level while tracking went well.  A
logistic model of these (:class:`LossParams`, weights set by hand: fitted on the failures of
benchmarks/track_rbot.py ``--calibrate`` they degenerate to a constant, docs/METHOD.md) gives the
tracker's ``score`` in [0, 1]; ``ok`` is
``score >= threshold``; ``lose_after`` frames not ok in a row declare the object lost, so that
re-acquisition starts within a few frames of a misalignment.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Health:
    """What the fit saw at the tracked pose of one frame (each in [0, 1] but ``drop``)."""

    edge: float = 0.0     # share of the silhouette's contour samples with an image edge within 2 px
    region: float = 0.0   # region separation: foreground probability inside minus outside the contour
    points: float = 0.0   # share of the visible tracked points that are fit inliers
    drop: float = 0.0     # running level of ``region`` over the ok frames minus ``region`` (> 0: it fell)

    def features(self) -> np.ndarray:
        return np.array([self.edge, self.region, self.points, self.drop])


@dataclass
class LossParams:
    """Settings of :class:`LossDetector` (weights set by hand; benchmarks/track_rbot.py --calibrate fits them)."""

    weights: tuple = (4.0, 6.0, 2.0, -6.0)  # logistic weights of (edge, region, points, drop)
    bias: float = -5.0            # ... and its bias
    threshold: float = 0.5        # score for ok
    lose_after: int = 3           # frames not ok in a row that declare the object lost
    level_rate: float = 0.1       # learning rate of the running region level over ok frames


class LossDetector:
    """Turns each frame's :class:`Health` into (score, ok, lost)."""

    def __init__(self, params: LossParams | None = None):
        self.params = params or LossParams()
        self.reset()

    def reset(self, health: Health | None = None) -> None:
        """Start over (a new start pose); ``health`` at that pose sets the running level."""
        self.level = None if health is None else health.region
        self.bad = 0

    def score(self, h: Health) -> float:
        p = self.params
        z = float(np.dot(p.weights, h.features()) + p.bias)
        return float(1.0 / (1.0 + np.exp(-np.clip(z, -30, 30))))

    def is_ok(self, score: float) -> bool:
        """Whether a loss-detector ``score`` calls the pose ok (``threshold``)."""
        return score >= self.params.threshold

    def update(self, h: Health) -> tuple[float, bool, bool]:
        """(score, ok, lost) of a tracked frame; fills ``h.drop`` from the running level."""
        p = self.params
        h.drop = 0.0 if self.level is None else max(self.level - h.region, 0.0)
        s = self.score(h)
        ok = self.is_ok(s)
        self.bad = 0 if ok else self.bad + 1
        if ok:
            self.level = h.region if self.level is None else (1 - p.level_rate) * self.level + p.level_rate * h.region
        return s, ok, self.bad >= p.lose_after
