"""The joint refiner of one object in one image, the default (docs/METHOD.md, section Refinement
on real photographs): one robust fit over region, edge (and optionally point) cues,
:mod:`gotrack_cv.fit.joint`, from the start pose and from hypotheses turned about the object's
centre (:func:`gotrack_cv.pose.hypotheses.around`) and, opt-in, from the GoTrack network's
registration (``HypothesisParams.network``), a cheap schedule each, the best finished, ranked by
:class:`gotrack_cv.pose.hypotheses.RankScore`; then a few model-to-frame registrations
(:class:`~gotrack_cv.pose.register.GoTrackRefiner`, GoTrack's render -> match -> PnP step) from
the winner, whose PnP inliers join a fine refit from the registration's pose.  Do no harm: the
score is measured at the start pose too, a hypothesis replaces the start's own fit only when it
scores clearly higher, and a refinement that does not beat the start returns the start pose with
``ok=False``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.params import check_params
from ..core.render import RaycastRenderer
from ..core.timing import Timings
from ..fit.joint import JointFit, JointParams, ScoreTerms
from .base import Refinement, RefinerBase
from .hypotheses import RankScore, ScoreParams, around
from .register import RegisterParams, GoTrackRefiner


@dataclass
class RefineResult(Refinement):
    """Outcome of :meth:`JointRefiner.refine` (fields: :class:`~gotrack_cv.pose.base.Refinement`).

    ``score`` is the ranking score (:class:`~gotrack_cv.pose.hypotheses.RankScore`: a probability
    that the pose is right) at ``pose``, ``score_start`` at the input pose, ``terms`` the joint
    fit's :class:`~gotrack_cv.fit.joint.ScoreTerms` and ``features`` the ranking score's features
    at ``pose``; ``iterations`` counts Gauss-Newton steps and registrations; ``registration`` the
    best of the registrations from the winning fit; ``hypothesis`` which start won (0: the input
    pose, k > 0: the k-th of :func:`~gotrack_cv.pose.hypotheses.around`, one past them the
    network's registration, ``Params.hypotheses.network``).  ``ok``: the best
    candidate beats ``score_start`` and scores at least ``Params.min_score``
    (``min_score_registered`` when it is the refit of a registration with q >= ``joint.trust_q``).
    """

    terms: ScoreTerms | None = None
    features: dict = field(default_factory=dict)
    hypothesis: int = 0


@dataclass
class HypothesisParams:
    """Settings of :class:`JointRefiner`'s multi-hypothesis refinement."""

    relearn: int = 2              # the start's fit: this many times its colour statistics re-learned at its result and refitted
    deg: float = 20.0             # starts turned +-this about the camera axes through the centre (0: the start only)
    scales: tuple = (8, 4)        # each hypothesis' cheap fit: these scales ...
    iterations: int = 2           # ... with this many Gauss-Newton steps per scale
    keep: int = 1                 # the best this many hypotheses are finished with the full schedule
    margin: float = 0.05          # a re-learned fit or a hypothesis replaces the first fit only when it ranks this much higher
    network: int = 0              # registrations with the GoTrack network (matcher "gotrack") from the start, their pose one more hypothesis (0: off)
    network_kwargs: dict = field(default_factory=dict)  # keyword arguments of that matcher (model=: a decoder ONNX; default: the shipped one)
    network_min_q: float = 0.1    # ... their pose counts only when their q reaches this (shipped decoder: renders 0.09-0.95 where converged, < 0.01 not; first 4 LM-O dev photos <= 0.05)

    def __post_init__(self):
        check_params(self, at_least={"network": 0, "network_min_q": 0}, where="JointRefiner.Params.hypotheses")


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

        joint: JointParams = field(default_factory=JointParams)  # the joint fit's cues, scales, registrations
        hypotheses: HypothesisParams = field(default_factory=HypothesisParams)  # the turned starts and their schedule
        rank: ScoreParams = field(default_factory=ScoreParams)  # the ranking score (score, ok, which candidate wins)
        min_score: float = 0.53            # ok needs the ranking score >= this (the contour agreement >= 0.65, as before) ...
        min_score_registered: float = 0.28  # ... or this for the refit of a registration with q >= joint.trust_q (0.4)

        def __post_init__(self):
            super().__post_init__()
            check_params(self, at_least={"min_score": 0, "min_score_registered": 0})

    def __init__(self, model, camera, params: "JointRefiner.Params | None" = None, renderer=None):
        super().__init__(model, camera, params, "GoTrack's registration loop is gotrack_cv.GoTrackRefiner")
        p = self.params
        self.registrar = GoTrackRefiner(model, camera, GoTrackRefiner.Params(**p.registration_settings()),
                                             renderer)
        self._joint: JointFit | None = None
        self._network: GoTrackRefiner | None = None
        self.rank: RankScore | None = None  # the ranking score of the last refinement's image

    @property
    def joint(self) -> JointFit:
        """The joint fit (region + edge cues), built on first use (the region cue renders a
        sparse set of views of the model once)."""
        if self._joint is None:
            self._joint = JointFit(self.model, self.camera, self.params.joint, renderer=RaycastRenderer(self.model))
        return self._joint

    @property
    def network(self) -> GoTrackRefiner:
        """The registrations of the network hypothesis (``hypotheses.network``): this refiner's
        registration settings with ``matcher="gotrack"`` and ``hypotheses.network_kwargs`` (e.g. the
        decoder ``model=``), built on first use (it loads the DINOv2 encoder and the decoder)."""
        if self._network is None:
            self._network = self.registrar.with_matcher("gotrack", self.params.hypotheses.network_kwargs)
        return self._network

    def start(self, img, T) -> None:
        """Bind ``img`` (validated BGR) to the joint fit with its statistics learned at ``T``."""
        self.joint.start(img, T)

    def candidates(self, T, iterations=None, timings: dict | None = None) -> list:
        """The fitted candidates from ``T`` in the image of :meth:`start`: [(k, pose)], k = 0 the
        start's own fits (the full schedule from ``T``; then, ``hypotheses.relearn`` times, its
        colour statistics re-learned at the last result and the fit repeated from there:
        statistics learned at a wrong start are what limits the fit from far), then the turned starts of
        :func:`~gotrack_cv.pose.hypotheses.around` (``k`` their place there) fitted cheaply
        (``hypotheses.scales``) with those statistics, then, with ``hypotheses.network`` > 0, the
        pose of the network's registrations from ``T`` (:attr:`network`, ``k`` one past the turned
        starts) fitted the same way, when their q reaches ``hypotheses.network_min_q``.
        Afterwards :attr:`rank` is the ranking score of poses in this image (the joint fit's
        statistics as they are then); ``timings``: a dict the network's stage ms are added to."""
        hp, j = self.params.hypotheses, self.joint
        fit = j.run(T, iterations=iterations)
        out = [(0, fit)]
        for _ in range(hp.relearn):
            if not (np.isfinite(fit).all() and self._in_view(fit) and j.region.start(j.frame, fit)):
                break
            fit = j.run(fit, iterations=iterations)
            out.append((0, fit))
        starts = around(T, self.model.center, hp.deg)[1:]
        if hp.network > 0:
            reg = self.network.run(j.frame.bgr, T, hp.network, timings=timings)
            if reg.registration is not None and reg.score >= hp.network_min_q and self._in_view(reg.pose):
                starts.append(reg.pose)
        for k, H in enumerate(starts, 1):
            P = j.run(H, scales=hp.scales, iterations=hp.iterations)
            if np.isfinite(P).all() and self._in_view(P):
                out.append((k, P))
        self.rank = RankScore(j, T, self.params.rank)
        return out

    def _refine(self, img, T, iterations, mask) -> RefineResult:
        """Joint fit from ``T`` and from the turned hypotheses (:meth:`candidates`); the
        ``hypotheses.keep`` best-ranked hypotheses are finished (the full schedule's finer
        scales); a hypothesis wins only when it then ranks ``hypotheses.margin`` above the fit
        from ``T``.  Then ``registrations`` model-to-frame registrations (render -> match -> PnP)
        from the winner and, when their q reaches ``refit_min_q`` (on real photos of a model that
        does not look like them the matches are mostly wrong: no refit, less time), a fine refit
        with its PnP inliers as a low-weight robust point cue, from the fitted pose, or, after a
        registration with q >= ``trust_q`` of a textured model, from the registration's pose with
        ``trusted_point_weight``.  The
        better-scoring of fit and refit is kept when it beats the start (ties: the fit); after a
        registration with q of at least ``trust_q`` of a
        :attr:`~gotrack_cv.ObjectModel.textured` model the refit wins when it scores within
        ``refit_tolerance`` of the best (the score cannot rank sub-pixel differences; such a
        registration can: it is what takes the demo's frame from 4 deg to under 1; for a grey
        model the matcher matches shading, which pulls the refit off: the synthetic grey blob)."""
        p, jp, hp = self.params, self.params.joint, self.params.hypotheses
        out = RefineResult(T.copy())
        tm = Timings(out.timings)
        if self._joint is None:
            with tm.stage("viewpoints"):  # first use: the joint fit and its sparse viewpoint model (once per mesh)
                self.joint  # noqa: B018
        with tm.stage("fit"):
            self.start(img, T)
            cands = self.candidates(T, iterations, out.timings)
        with tm.stage("score"):
            rank = self.rank
            rank.among([P for _, P in cands])
            out.score = out.score_start = _finite(rank(T))
            scored = [(rank(P), k, P) for k, P in cands]
        s0, k0, pose = scored[0]
        bar = s0 + hp.margin          # what a re-learned fit or a hypothesis must rank above to replace the first fit
        for s, k, P in scored[1:]:
            if k == 0 and s > max(bar, s0):
                s0, pose = s, P
        finish = tuple(s for s in jp.scales if s < min(hp.scales)) or None
        for _, k, P in sorted([x for x in scored if x[1] > 0], key=lambda x: -x[0])[:hp.keep]:
            with tm.stage("fit"):
                P = self.joint.run(P, scales=finish, iterations=iterations)
            if np.isfinite(P).all() and self._in_view(P):
                with tm.stage("score"):
                    s = rank(P)
                if s > max(bar, s0, out.score_start):
                    k0, pose, s0 = k, P, s
        out.hypothesis = k0
        out.iterations = len(jp.scales) * (iterations or jp.iterations_per_scale)
        candidates, trusted = [(pose, s0)], False
        if jp.registrations > 0 and self._in_view(pose):
            reg = self.registrar.run(img, pose, jp.registrations, mask, out.timings)
            c = reg.correspondences
            out.registration = reg.registration
            out.iterations += reg.iterations
            if reg.registration is not None and reg.registration.pose is not None and reg.score >= jp.refit_min_q:
                if jp.point_weight > 0:
                    trusted = reg.score >= jp.trust_q and self.model.textured
                    with tm.stage("fit"):
                        pts = (c.points3d[c.inliers], c.points2d[c.inliers], c.weights[c.inliers])
                        refit = self.joint.run(reg.pose if trusted else pose, pts, scales=jp.refit_scales,
                                               iterations=jp.refit_iterations,
                                               point_weight=jp.trusted_point_weight if trusted else jp.point_weight)
                    with tm.stage("score"):
                        if np.isfinite(refit).all() and self._in_view(refit):
                            candidates.append((refit, _finite(rank(refit))))
                        else:
                            trusted = False
        best, score = max(candidates, key=lambda x: x[1])
        is_refit = len(candidates) > 1 and (best is candidates[1][0] or (trusted and candidates[1][1] >= score - jp.refit_tolerance))
        if is_refit:   # the score saturates within a px or two: a good registration's precision wins
            best, score = candidates[1]
        min_score = p.min_score_registered if is_refit and trusted else p.min_score
        if score <= out.score_start:
            out.reason = "no improvement over the start pose (returned unchanged)"
        elif score < min_score:
            out.reason = f"score {score:.2f} below min_score {min_score:g} (returned unchanged)"
        else:
            out.pose, out.score, out.ok = best, score, True
        with tm.stage("score"):
            out.terms = self.joint.score_terms(out.pose)
            out.features = rank.features(out.pose)
        return out


Refiner = JointRefiner  # the old name, kept for one release (gotrack_cv.Refiner warns)
