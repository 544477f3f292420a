"""The joint refiner of one object in one image, the default (docs/METHOD.md, section Refinement
on real photographs): one robust fit over region, edge (and optionally point) cues,
:mod:`gotrack_cv.fit.joint`, then a few model-to-frame registrations
(:class:`~gotrack_cv.pose.register.GoTrackRefiner`, GoTrack's render -> match -> PnP step) whose
PnP inliers join a fine refit.  Do no harm: the score is measured at the start pose too, and a
refinement that does not beat it returns the start pose with ``ok=False``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.params import check_params
from ..core.render import RaycastRenderer
from ..core.timing import Timings
from ..fit.joint import JointFit, JointParams, ScoreTerms
from .base import Refinement, RefinerBase
from .register import RegisterParams, GoTrackRefiner


@dataclass
class RefineResult(Refinement):
    """Outcome of :meth:`JointRefiner.refine` (fields: :class:`~gotrack_cv.pose.base.Refinement`).

    ``score`` is the contour orientation agreement (:meth:`gotrack_cv.fit.joint.JointFit.score`) at
    ``pose``, ``score_start`` at the input pose, ``terms`` its :class:`~gotrack_cv.fit.joint.ScoreTerms`
    at ``pose``; ``iterations`` counts Gauss-Newton steps and registrations; ``registration`` the
    best of the registrations from the fitted pose.  ``ok``: the best candidate beats
    ``score_start`` and scores at least ``Params.min_score`` (``min_score_registered`` when it is
    the refit of a registration with q >= ``joint.trust_q``).
    """

    terms: ScoreTerms | None = None


def _finite(score: float) -> float:
    """A score that cannot be measured (NaN: e.g. an object a fraction of a mm from the camera,
    a pose in metres with a mesh in mm) counts as 0, so it can never look like an improvement."""
    return float(score) if np.isfinite(score) else 0.0


class JointRefiner(RefinerBase):
    """Refines a coarse pose of one object in one image: the joint region + edge fit
    (:mod:`gotrack_cv.fit.joint`, no appearance match, so it survives the render-to-photo gap),
    then ``joint.registrations`` model-to-frame registrations from the fitted pose and a refit
    with their PnP inliers as a point cue.  GoTrack's registration loop alone (the paper's
    refiner, render -> match -> PnP) is :class:`~gotrack_cv.pose.register.GoTrackRefiner`.

    ``refine(image, pose0, iterations)``: ``iterations`` = Gauss-Newton steps per scale (default
    ``joint.iterations_per_scale``).

    >>> refiner = JointRefiner.create(model, camera, JointRefiner.Params(matcher="flow"))
    >>> res = refiner.refine(image_bgr, pose0)   # res.pose, res.score, res.ok, res.timings
    """

    Result = RefineResult

    @dataclass
    class Params(RegisterParams):
        """Settings of :class:`JointRefiner` (its registrations': :class:`~gotrack_cv.pose.register.RegisterParams`)."""

        joint: JointParams = field(default_factory=JointParams)  # the joint fit's cues, scales, registrations, score
        min_score: float = 0.65            # ok needs JointFit.score >= this (best ok=success on LM-O dev) ...
        min_score_registered: float = 0.4  # ... or this for the refit of a registration with q >= joint.trust_q

        def __post_init__(self):
            super().__post_init__()
            check_params(self, at_least={"min_score": 0, "min_score_registered": 0})

    def __init__(self, model, camera, params: "JointRefiner.Params | None" = None, renderer=None):
        super().__init__(model, camera, params, "GoTrack's registration loop is gotrack_cv.GoTrackRefiner")
        p = self.params
        self.registrar = GoTrackRefiner(model, camera, GoTrackRefiner.Params(**p.registration_settings()),
                                             renderer)
        self._joint: JointFit | None = None

    @property
    def joint(self) -> JointFit:
        """The joint fit (region + edge cues), built on first use (the region cue renders a
        sparse set of views of the model once)."""
        if self._joint is None:
            self._joint = JointFit(self.model, self.camera, self.params.joint, renderer=RaycastRenderer(self.model))
        return self._joint

    def _refine(self, img, T, iterations, mask) -> RefineResult:
        """Joint fit from ``T``; then ``registrations`` model-to-frame registrations (render ->
        match -> PnP) from the fitted pose and, when their q reaches ``refit_min_q`` (on real
        photos of a model that does not look like them the matches are mostly wrong: no refit,
        less time), a fine refit of the fitted pose with their PnP inliers as a low-weight robust
        point cue.  The better-scoring of fit and refit is kept when it beats the start (ties: the
        fit); after a registration with q of at least ``trust_q`` of a
        :attr:`~gotrack_cv.ObjectModel.textured` model the refit wins when it scores within
        ``refit_tolerance`` of the best (the score cannot rank sub-pixel
        differences; such a registration can; for a grey model the matcher matches shading,
        which pulls the refit off: the synthetic grey blob)."""
        p, jp = self.params, self.params.joint
        out = RefineResult(T.copy())
        tm = Timings(out.timings)
        if self._joint is None:
            with tm.stage("viewpoints"):  # first use: the joint fit and its sparse viewpoint model (once per mesh)
                self.joint  # noqa: B018
        with tm.stage("score"):
            self.joint.start(img, T)
            out.terms = self.joint.score_terms(T)
            out.score = out.score_start = _finite(self.joint.score(T, out.terms))
        with tm.stage("fit"):
            pose = self.joint.run(T, iterations=iterations)
        out.iterations = len(jp.scales) * (iterations or jp.iterations_per_scale)
        candidates, trusted = [pose], False
        if jp.registrations > 0 and self._in_view(pose):
            reg = self.registrar.run(img, pose, jp.registrations, mask, out.timings)
            c = reg.correspondences
            out.registration = reg.registration
            out.iterations += reg.iterations
            if reg.registration is not None and reg.registration.pose is not None and reg.score >= jp.refit_min_q:
                if jp.point_weight > 0:
                    with tm.stage("fit"):
                        pts = (c.points3d[c.inliers], c.points2d[c.inliers], c.weights[c.inliers])
                        candidates.append(self.joint.run(pose, pts, scales=jp.refit_scales,
                                                         iterations=jp.refit_iterations))
                        trusted = reg.score >= jp.trust_q and self.model.textured
        with tm.stage("score"):
            scored = []
            for i, P in enumerate(candidates):
                if np.isfinite(P).all() and self._in_view(P):
                    terms = self.joint.score_terms(P)
                    scored.append((_finite(self.joint.score(P, terms)), i, P, terms))
        score, _, best, terms = max(scored, key=lambda x: (x[0], -x[1]), default=(0.0, 0, None, None))
        refit = [x for x in scored if x[1] == len(candidates) - 1 and trusted]
        if refit and refit[0][0] >= score - jp.refit_tolerance:   # the score saturates within a px or two:
            score, _, best, terms = refit[0]                         # a good registration's precision wins
        min_score = p.min_score_registered if refit and best is refit[0][2] else p.min_score
        if best is None or score <= out.score_start:
            out.reason = "no improvement over the start pose (returned unchanged)"
        elif score < min_score:
            out.reason = f"score {score:.2f} below min_score {min_score:g} (returned unchanged)"
        else:
            out.pose, out.score, out.ok, out.terms = best, score, True, terms
        return out


Refiner = JointRefiner  # the old name, kept for one release (gotrack_cv.Refiner warns)
