"""Pose refinement of one object in one image (docs/METHOD.md, sections Registration and
Refinement on real photographs).

Method ``joint`` (default): one robust fit over region, edge (and optionally point) cues,
:mod:`gotrack_cv.fit.joint`.  Method ``pnp``: GoTrack's model-to-frame registration, each iteration a
virtual-camera crop at the current pose -> render a template in that crop -> matcher (flow +
visibility) template -> crop -> lift template pixels to 3D with the template depth -> RANSAC PnP +
LM in the crop camera -> quality q = inlier weight / total weight.  Both do no harm: the score is
measured at the start pose too, and a refinement that does not beat it returns the start pose
with ``ok=False``.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..core.camera import Camera, as_bgr
from ..core.crop import VirtualCrop, make_crop
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.geometry import as_pose, invert, rotated_about_center, rotation_error_deg, transform_points
from ..fit.joint import JointFit, JointParams, ScoreTerms
from ..matchers import Matches, Template, create_matcher, quality
from ..core.model import ObjectModel
from ..core.pnp import PnPParams, solve_pnp
from ..core.render import Light, RaycastRenderer
from ..core.timing import Timings


@dataclass
class Correspondences:
    """2D-3D correspondences in the *original* image: ``points3d`` (N, 3) model units,
    ``points2d`` (N, 2) image pixels, ``weights`` (N,), ``inliers`` (N,) bool."""

    points3d: np.ndarray
    points2d: np.ndarray
    weights: np.ndarray
    inliers: np.ndarray

    def __len__(self):
        return len(self.points3d)

    @staticmethod
    def empty() -> "Correspondences":
        return Correspondences(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros(0, bool))


@dataclass
class Registration:
    """One model-to-frame registration (:meth:`Refiner.register`, the paper's step): ``pose`` the
    PnP pose (4x4) or None when PnP failed, ``q`` its quality in [0, 1] (0 when it failed),
    ``correspondences`` (image coordinates), the virtual ``crop``, the rendered ``template``, the
    image warped into the crop ``crop_bgr``, the matcher's ``matches`` (crop coordinates) and
    ``timings`` ms per stage of this registration."""

    pose: np.ndarray | None
    q: float
    correspondences: Correspondences
    crop: VirtualCrop
    template: Template
    crop_bgr: np.ndarray
    matches: Matches
    timings: dict = field(default_factory=dict)


@dataclass
class RefineResult:
    """Outcome of :meth:`Refiner.refine`.

    ``pose`` 4x4 model->camera; ``ok`` True means: the refinement found a pose that scores
    better than the input pose by the refiner's own score AND scores at least
    ``Params.min_score`` (``min_score_registered`` when a registration with q >= ``trust_q``
    supports it; method ``pnp``: q >= ``min_q`` with ``min_inliers`` PnP inliers), and
    ``pose`` is that pose.  ``ok`` False means the refiner cannot vouch for any pose it found, and
    ``pose`` is then exactly the input pose (do no harm: a failed refinement never returns a pose
    worse than it was given, by its own score).  ``score`` in [0, 1] is the score at ``pose``
    (``joint``: contour orientation agreement, :meth:`gotrack_cv.fit.joint.JointFit.score`;
    ``pnp``: the paper's q), ``score_start`` the same score at the input pose.  ``n_matches`` / ``n_inliers`` of the
    last registration, ``iterations`` run, ``timings`` ms per stage (summed), ``correspondences``
    of the last registration (image coordinates), ``reason`` why not ok, ``registration`` the
    last :class:`Registration` (None when no registration ran), ``debug`` the last template /
    crop as a dict (for ``gotrack-cv`` drawing), ``candidates`` all results of
    :meth:`Refiner.refine_hypotheses`, ``terms`` (``joint``) the score's
    :class:`gotrack_cv.fit.joint.ScoreTerms` at ``pose``.
    """

    pose: np.ndarray
    score: float = 0.0
    ok: bool = False
    n_matches: int = 0
    n_inliers: int = 0
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    correspondences: Correspondences = field(default_factory=Correspondences.empty)
    reason: str = ""
    score_start: float = 0.0
    registration: Registration | None = None
    debug: dict = field(default_factory=dict)
    candidates: list = field(default_factory=list)
    terms: ScoreTerms | None = None


class Refiner:
    """Refines a coarse pose of one object in one image.

    Two methods (``Params.method``): ``"joint"`` (default) - one robust fit over the region and
    edge cues (and optionally the matcher's correspondences), :mod:`gotrack_cv.fit.joint`, which needs
    no appearance match and so survives the render-to-photo gap; ``"pnp"`` - GoTrack's
    model-to-frame registration (render a template, match it to the crop, lift, RANSAC-PnP, q).
    Both measure their score at the start pose too and never return a worse-scoring pose.

    >>> refiner = Refiner.create(model, camera)
    >>> res = refiner.refine(image_bgr, pose0)   # res.pose, res.score, res.ok
    """

    @dataclass
    class Params:
        """Settings of :class:`Refiner`."""

        method: str = "joint"              # "joint" (region + edge fit) or "pnp" (render -> match -> PnP)
        joint: JointParams = field(default_factory=JointParams)  # the joint fit's cues, scales, score
        crop_size: int = 224               # registration crop (px, square; the paper uses 280)
        margin: float = 1.15               # registration crop padding around the bounding sphere
        iterations: int = 5                # pnp: registrations (paper: 5)
        matcher: object = "flow"           # matcher name or object (registrations; joint with point_weight > 0)
        matcher_kwargs: dict = field(default_factory=dict)  # keyword arguments of the matcher
        pnp: PnPParams = field(default_factory=PnPParams)   # RANSAC-PnP settings (threshold in crop px)
        min_score: float = 0.65            # joint: ok needs JointFit.score >= this (best ok=success on LM-O dev) ...
        min_score_registered: float = 0.4  # ... or this for the refit of a registration with q >= joint.trust_q
        min_q: float = 0.5                 # pnp: ok needs q >= this ...
        min_inliers: int = 30              # ... and this many PnP inliers
        stop_rot_deg: float = 0.1          # pnp: stop when an update rotates less than this (deg) ...
        stop_trans: float = 0.001          # ... and moves less than this (fraction of the diameter)
        coarse_size: int = 0               # pnp: first registration on a crop this big (0 = off) ...
        coarse_margin: float = 1.6         # ... with this margin (more context, larger search range)
        hypotheses_deg: float = 20.0       # pnp: when not ok, try 6 starts rotated this much (0 = off) ...
        hypotheses_iterations: int = 2     # ... with this many registrations each
        light: Light = field(default_factory=Light)  # template light
        seed: int = 0                      # RANSAC seed

    def __init__(self, model: ObjectModel, camera: Camera, params: "Refiner.Params | None" = None,
                 renderer=None):
        if not isinstance(model, ObjectModel):
            raise InvalidTypeError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected gotrack_cv.Camera, got {type(camera).__name__}")
        self.model, self.camera = model, camera
        self.params = params or Refiner.Params()
        if self.params.iterations < 1:
            raise InvalidInputError(f"iterations: must be >= 1, got {self.params.iterations}")
        if self.params.method not in ("joint", "pnp"):
            raise InvalidInputError(f"method: expected 'joint' or 'pnp', got {self.params.method!r}")
        self.renderer = renderer or RaycastRenderer(model, light=self.params.light)
        self.matcher = create_matcher(self.params.matcher, **self.params.matcher_kwargs)
        self._joint: JointFit | None = None
        self.rng = np.random.default_rng(self.params.seed)

    @property
    def textured(self) -> bool:
        """True when the model has a texture image or vertex colours that vary (a uniformly
        coloured model is a grey CAD model to the matchers: they can only match its shading)."""
        m = self.model
        return m.texture is not None or (m.vertex_colors is not None and float(np.ptp(m.vertex_colors, 0).max()) > 0.05)

    @property
    def joint(self) -> JointFit:
        """The joint fit (region + edge cues), built on first use (the region cue renders a
        sparse set of views of the model once)."""
        if self._joint is None:
            self._joint = JointFit(self.model, self.camera, self.params.joint, renderer=RaycastRenderer(self.model))
        return self._joint

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params: "Refiner.Params | None" = None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    # -- one model-to-frame registration step ----------------------------------------------------
    def register(self, image: np.ndarray, pose: np.ndarray, size: int | None = None,
                 margin: float | None = None, mask: np.ndarray | None = None,
                 timings: dict | None = None) -> Registration:
        """One registration at ``pose`` (crop, render, match, lift, RANSAC-PnP, q).

        ``image`` must be validated BGR uint8 of the camera's size; ``mask`` an optional (H, W)
        object mask (matches outside it are dropped); ``timings``: a dict the stage ms are added to.
        """
        p = self.params
        tm = Timings()
        with tm.stage("crop"):
            crop = make_crop(self.model, pose, self.camera, size or p.crop_size, margin or p.margin)
            T_c = crop.pose_to_crop(pose)
            crop_img = crop.warp(image)
        with tm.stage("render"):
            r = self.renderer.render(T_c, crop.camera)
            tmpl = Template(r.bgr, r.depth, r.mask, crop.camera, T_c)
        with tm.stage("match"):
            m = self.matcher.match(tmpl, crop_img)
            if mask is not None and len(m):
                cm = crop.warp(mask.astype(np.uint8), interpolation=0) > 0
                xi = np.clip(np.round(m.crop_xy).astype(int), 0, crop.camera.width - 1)
                m = m.subset(cm[xi[:, 1], xi[:, 0]])
        with tm.stage("pnp"):
            X = self.lift(m, tmpl)
            good = np.isfinite(X).all(1)
            m, X = m.subset(good), X[good]
            res = solve_pnp(X, m.crop_xy, crop.camera.K, p.pnp, self.rng)
        if timings is not None:
            Timings(timings).merge(tm)
        q = quality(m.weights, res.inliers, m.n_candidates) if res.ok else 0.0
        corr = Correspondences(X, crop.crop_to_image(m.crop_xy), m.weights, res.inliers)
        return Registration(crop.pose_from_crop(res.pose) if res.ok else None, float(q), corr, crop, tmpl,
                            crop_img, m, tm.ms)

    @staticmethod
    def lift(m: Matches, tmpl: Template) -> np.ndarray:
        """Back-project template pixels with the template depth into model coordinates, (N, 3);
        NaN where the pixel is off the object."""
        if not len(m):
            return np.zeros((0, 3))
        H, W = tmpl.depth.shape
        xi = np.clip(np.round(m.template_xy[:, 0]).astype(int), 0, W - 1)
        yi = np.clip(np.round(m.template_xy[:, 1]).astype(int), 0, H - 1)
        z = tmpl.depth[yi, xi].astype(np.float64)
        z[~tmpl.mask[yi, xi]] = np.nan
        P = tmpl.camera.backproject(m.template_xy, z)
        return transform_points(invert(tmpl.pose), P)

    # -- public API --------------------------------------------------------------------------------
    def validate(self, image, pose, name: str = "pose"):
        """(BGR uint8 image of the camera's size, 4x4 float64 pose); raises InvalidInputError /
        InvalidTypeError naming the argument otherwise, or when the object is behind the camera."""
        img = as_bgr(image, "image", self.camera)
        T = as_pose(pose, name)
        c = transform_points(T, self.model.center)[0]
        if c[2] <= 0:
            raise InvalidInputError(f"{name}: the object is behind the camera (z = {c[2]:.4g})")
        return img, T

    def in_view(self, pose) -> bool:
        """True when the object's bounding sphere at ``pose`` overlaps the image."""
        c = transform_points(pose, self.model.center)[0]
        if c[2] <= self.model.radius:
            return c[2] > 0
        uv = self.camera.project(c[None])[0]
        r = self.model.radius * self.camera.K[0, 0] / c[2]
        return bool(-r < uv[0] < self.camera.width + r and -r < uv[1] < self.camera.height + r)

    def refine(self, image, pose0, iterations: int | None = None, mask=None) -> RefineResult:
        """Refine ``pose0`` (4x4 model->camera) in ``image`` (BGR/gray/BGRA uint8 of the camera's size).

        ``iterations``: pnp registrations (default ``Params.iterations``); joint: Gauss-Newton
        steps per scale (default ``Params.joint.iterations_per_scale``).  ``mask``: optional
        (H, W) object mask in the image; matches outside it are dropped (pnp and point cue).
        Never raises for a pose that cannot be refined: returns ``ok=False`` with the input pose
        (``score`` 0 when the object is out of view).  See :class:`RefineResult` for ``ok``.
        """
        img, T = self.validate(image, pose0, "pose0")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != img.shape[:2]:
                raise InvalidInputError(f"mask: expected shape {img.shape[:2]}, got {mask.shape}")
        if iterations is not None and iterations < 1:
            raise InvalidInputError(f"iterations: must be >= 1, got {iterations}")
        t_start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if not self.in_view(T):
                out = RefineResult(T.copy(), reason="object out of view")
            elif self.params.method == "joint":
                out = self._refine_joint(img, T, iterations, mask)
            else:
                out = self._refine_pnp(img, T, iterations or self.params.iterations, mask)
        out.timings["total"] = (time.perf_counter() - t_start) * 1e3
        return out

    def _refine_joint(self, img, T, iterations, mask) -> RefineResult:
        """Joint fit from ``T``; then ``registrations`` model-to-frame registrations (render ->
        match -> PnP) from the fitted pose and, when their q reaches ``refit_min_q`` (on real
        photos of a model that does not look like them the matches are mostly wrong: no refit,
        less time), a fine refit of the fitted pose with their PnP inliers as a low-weight robust
        point cue.  The best-scoring of fit, refit (and, with ``keep_registration``, the
        registration's own pose) is kept when it beats the start (ties: the earlier one); after a
        registration with q of at least ``trust_q`` of a :attr:`textured` model the refit wins when it
        scores within ``refit_tolerance`` of the best (the score cannot rank sub-pixel
        differences; such a registration can; for a grey model the matcher matches shading,
        which pulls the refit off: the synthetic grey blob)."""
        p, jp = self.params, self.params.joint
        out = RefineResult(T.copy())
        tm = Timings(out.timings)
        with tm.stage("score"):
            self.joint.start(img, T)
            out.terms = self.joint.score_terms(img, T)
            out.score = out.score_start = self.joint.score(img, T, out.terms)
        with tm.stage("fit"):
            pose = self.joint.run(img, T, iterations=iterations)
        out.iterations = len(jp.scales) * (iterations or jp.iterations_per_scale)
        candidates, trusted = [pose], False
        if jp.registrations > 0 and self.in_view(pose):
            reg = self._iterate(img, pose, jp.registrations, mask, out.timings)
            c = reg.correspondences
            out.registration, out.correspondences, out.n_matches, out.n_inliers, out.debug = \
                reg.registration, c, reg.n_matches, reg.n_inliers, reg.debug
            out.iterations += reg.iterations
            if reg.registration is not None and reg.registration.pose is not None and reg.score >= jp.refit_min_q:
                if jp.keep_registration:
                    candidates.append(reg.pose)
                if jp.point_weight > 0:
                    with tm.stage("fit"):
                        pts = (c.points3d[c.inliers], c.points2d[c.inliers], c.weights[c.inliers])
                        candidates.append(self.joint.run(img, pose, pts, scales=jp.refit_scales,
                                                         iterations=jp.refit_iterations))
                        trusted = reg.score >= jp.trust_q and self.textured
        with tm.stage("score"):
            scored = []
            for i, P in enumerate(candidates):
                if np.isfinite(P).all() and self.in_view(P):
                    terms = self.joint.score_terms(img, P)
                    scored.append((self.joint.score(img, P, terms), i, P, terms))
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

    def _refine_pnp(self, img, T, iterations, mask) -> RefineResult:
        p = self.params
        start = self.register(img, T, mask=mask)
        s0 = start.q
        out = self._iterate(img, T, iterations, mask)
        if not out.ok and p.hypotheses_deg > 0 and out.reason != "object out of view":
            tries = [self._iterate(img, H, p.hypotheses_iterations, mask, out.timings)
                     for H in rotated_about_center(T, self.model.center, p.hypotheses_deg)]
            best = max(tries, key=lambda r: r.score)
            if best.score > out.score:
                more = self._iterate(img, best.pose, iterations, mask, out.timings)
                out = more if more.score >= best.score else best
                out.iterations += p.hypotheses_iterations * len(tries)
        Timings(out.timings).merge(start.timings)
        out.score_start = s0
        out.ok = bool(out.score > s0 and out.score >= p.min_q and out.n_inliers >= p.min_inliers
                      and self.in_view(out.pose))
        if not out.ok:  # do no harm: a pose the refiner cannot vouch for is not returned
            out.reason = out.reason or ("no improvement over the start pose" if out.score <= s0 else
                                        f"q {out.score:.2f} / {out.n_inliers} inliers below min_q / min_inliers")
            out.reason += " (returned unchanged)"
            out.pose, out.score = T.copy(), s0
        return out

    def _iterate(self, img, T, iterations, mask, timings=None) -> RefineResult:
        """Up to ``iterations`` registrations from ``T``; keeps the best-scoring estimate."""
        p = self.params
        out = RefineResult(T.copy())
        out.timings = timings if timings is not None else {}
        if not self.in_view(T):
            out.reason = "object out of view"
            return out
        cur = T
        for it in range(iterations):
            coarse = it == 0 and p.coarse_size > 0 and iterations > 1
            try:
                reg = self.register(img, cur, p.coarse_size if coarse else None, p.coarse_margin if coarse else None,
                                    mask, out.timings)
            except InvalidInputError as exc:  # the estimate went behind the camera
                out.reason = str(exc)
                break
            out.iterations = it + 1
            if reg.pose is None:
                out.reason = "PnP failed (too few or degenerate correspondences)"
                break
            step_r = rotation_error_deg(reg.pose, cur)
            step_t = np.linalg.norm(reg.pose[:3, 3] - cur[:3, 3])
            cur = reg.pose
            if reg.q >= out.score:
                c = reg.correspondences
                out.pose, out.score, out.correspondences, out.registration = cur, reg.q, c, reg
                out.debug = dict(template=reg.template, crop=reg.crop, crop_bgr=reg.crop_bgr, matches=reg.matches)
                out.n_matches, out.n_inliers = len(c), int(c.inliers.sum())
            if not self.in_view(cur):
                out.reason = "estimate left the image"
                break
            if not coarse and step_r < p.stop_rot_deg and step_t < p.stop_trans * self.model.diameter:
                break
        out.ok = bool(out.score >= p.min_q and out.n_inliers >= p.min_inliers)
        return out

    def refine_hypotheses(self, image, poses, iterations: int | None = None, mask=None) -> RefineResult:
        """Refine each pose hypothesis and return the best by (ok, score); all results are in
        ``result.candidates`` (same order as ``poses``)."""
        if len(poses) == 0:
            raise InvalidInputError("poses: expected at least one hypothesis")
        results = [self.refine(image, P, iterations, mask) for P in poses]
        best = max(results, key=lambda r: (r.ok, r.score))
        best.candidates = results
        return best
