"""GoTrack's model-to-frame registration (docs/METHOD.md, section Registration) and the refiner
that iterates it.

One registration (:meth:`GoTrackRefiner.register`): a virtual-camera crop at the current pose
-> render a template in that crop -> matcher (flow + visibility) template -> crop -> lift template
pixels to 3D with the template depth -> RANSAC PnP + LM in the crop camera -> quality q = inlier
weight / total weight.  :class:`GoTrackRefiner` runs up to ``iterations`` of them (the
paper's 5), one per iteration, each from the last one's pose, and keeps the best q; the tracker
uses its single registrations, the joint refiner (:class:`gotrack_cv.pose.refine.JointRefiner`) a
few from its fitted pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from ..core.crop import VirtualCrop, make_crop
from ..core.errors import InvalidInputError
from ..core.geometry import invert, rotated_about_center, rotation_error_deg, transform_points
from ..core.params import check_params
from ..core.pnp import PnPParams, reprojection_errors, solve_pnp
from ..core.render import Light, RaycastRenderer
from ..core.timing import Timings
from ..matchers import Matches, Template, create_matcher, quality
from .base import Correspondences, Refinement, RefinerBase


@dataclass
class Registration:
    """One model-to-frame registration (:meth:`GoTrackRefiner.register`, the paper's step):
    ``pose`` the PnP pose (4x4) or None when PnP failed, ``q`` its quality in [0, 1] (0 when it
    failed), ``correspondences`` (image coordinates), the virtual ``crop``, the rendered
    ``template``, the image warped into the crop ``crop_bgr``, the matcher's ``matches`` (crop
    coordinates, one per correspondence) and ``timings`` ms per stage of this registration."""

    pose: np.ndarray | None
    q: float
    correspondences: Correspondences
    crop: VirtualCrop
    template: Template
    crop_bgr: np.ndarray
    matches: Matches
    timings: dict = field(default_factory=dict)

    def quality_at(self, pose: np.ndarray, threshold_px: float) -> float:
        """q of these correspondences at ``pose`` (4x4 model->camera) instead of the PnP pose:
        the inliers are the correspondences that ``pose`` reprojects within ``threshold_px``
        crop pixels (the PnP threshold)."""
        m = self.matches
        if not len(m):
            return 0.0
        e = reprojection_errors(self.crop.pose_to_crop(pose), self.correspondences.points3d, m.crop_xy,
                                self.crop.camera.K)
        return quality(m.weights, e < threshold_px, m.n_candidates)


def lift(m: Matches, tmpl: Template) -> np.ndarray:
    """Back-project the template pixels of ``m`` with the template depth into model coordinates,
    (N, 3); NaN where the pixel is off the object."""
    if not len(m):
        return np.zeros((0, 3))
    H, W = tmpl.depth.shape
    xi = np.clip(np.round(m.template_xy[:, 0]).astype(int), 0, W - 1)
    yi = np.clip(np.round(m.template_xy[:, 1]).astype(int), 0, H - 1)
    z = tmpl.depth[yi, xi].astype(np.float64)
    z[~tmpl.mask[yi, xi]] = np.nan
    P = tmpl.camera.backproject(m.template_xy, z)
    return transform_points(invert(tmpl.pose), P)


@dataclass
class RegisterParams:
    """Settings of the model-to-frame registrations, the same in both refiners (their ``Params``
    add their own)."""

    crop_size: int = 224               # registration crop (px, square; the paper uses 280)
    margin: float = 1.15               # registration crop padding around the bounding sphere
    matcher: object = "flow"           # matcher name or object (template -> crop)
    matcher_kwargs: dict = field(default_factory=dict)  # keyword arguments of the matcher
    pnp: PnPParams = field(default_factory=PnPParams)   # RANSAC-PnP settings (threshold in crop px)
    stop_rot_deg: float = 0.1          # registrations stop when one rotates the pose less than this (deg) ...
    stop_trans: float = 0.001          # ... and moves it less than this (fraction of the diameter)
    light: Light = field(default_factory=Light)  # template light
    seed: int = 0                      # RANSAC seed

    def __post_init__(self):
        check_params(self, at_least={"crop_size": 32, "stop_rot_deg": 0, "stop_trans": 0}, positive=("margin",))

    def registration_settings(self) -> dict:
        """The :class:`RegisterParams` fields of these settings (e.g. a joint
        ``JointRefiner.Params``' matcher and crop) as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in fields(RegisterParams)}


@dataclass
class RegistrationResult(Refinement):
    """Outcome of :meth:`GoTrackRefiner.refine` (fields: :class:`~gotrack_cv.pose.base.Refinement`).

    ``score`` is the paper's q of the best registration, ``score_start`` the q of the first
    registration's correspondences at the input pose (:meth:`Registration.quality_at`);
    ``iterations`` counts registrations.  ``ok``: q beats ``score_start``, q >= ``min_q``, at
    least ``min_inliers`` PnP inliers, and the pose is in view.
    """


class GoTrackRefiner(RefinerBase):
    """GoTrack's refinement by model-to-frame registration: each iteration one registration
    (render a template at the current pose, match it to the crop, lift, RANSAC-PnP, q) from the
    last one's pose; the best q wins when it beats the input pose's q (do no harm).  When not ok,
    up to 6 starts rotated by ``hypotheses_deg`` are tried too.  Precise where the template looks
    like the photo (textured models, rendered frames); the joint :class:`~gotrack_cv.JointRefiner` is
    the default for real photos.

    >>> refiner = GoTrackRefiner.create(model, camera)
    >>> res = refiner.refine(image_bgr, pose0)   # res.pose, res.score (q), res.ok, res.registration
    """

    Result = RegistrationResult

    @dataclass
    class Params(RegisterParams):
        """Settings of :class:`GoTrackRefiner` (the registrations' own: :class:`RegisterParams`)."""

        iterations: int = 5                # registrations per refinement (paper: 5)
        min_q: float = 0.5                 # ok needs q >= this ...
        min_inliers: int = 30              # ... and this many PnP inliers
        coarse_size: int = 0               # first registration on a crop this big (0 = off) ...
        coarse_margin: float = 1.6         # ... with this margin (more context, larger search range)
        hypotheses_deg: float = 20.0       # when not ok, try 6 starts rotated this much (0 = off) ...
        hypotheses_iterations: int = 2     # ... with this many registrations each

        def __post_init__(self):
            super().__post_init__()
            check_params(self, at_least={"iterations": 1, "min_q": 0, "min_inliers": 0, "coarse_size": 0,
                                         "hypotheses_deg": 0, "hypotheses_iterations": 1}, positive=("coarse_margin",))

    def __init__(self, model, camera, params: "GoTrackRefiner.Params | None" = None, renderer=None):
        super().__init__(model, camera, params, "the joint refiner's settings belong to gotrack_cv.JointRefiner")
        p = self.params
        self.renderer = renderer or RaycastRenderer(model, light=p.light)
        self.matcher = create_matcher(p.matcher, **p.matcher_kwargs)
        self.rng = np.random.default_rng(p.seed)

    def with_matcher(self, matcher, matcher_kwargs: dict | None = None) -> "GoTrackRefiner":
        """A refiner with these settings and this renderer but another matcher (name or object) and
        its keyword arguments, e.g. the GoTrack network's ``"gotrack"`` for a hypothesis."""
        p = replace(self.params, matcher=matcher, matcher_kwargs=dict(matcher_kwargs or {}))
        return GoTrackRefiner(self.model, self.camera, p, self.renderer)

    def register(self, image: np.ndarray, pose: np.ndarray, size: int | None = None,
                 margin: float | None = None, mask: np.ndarray | None = None,
                 timings: dict | None = None) -> Registration:
        """One registration at ``pose`` (crop, render, match, lift, RANSAC-PnP, q).

        ``image`` must be validated BGR uint8 of the camera's size; ``size`` / ``margin`` of the
        crop (default ``crop_size`` / ``margin``); ``mask`` an optional (H, W) object mask
        (matches outside it are dropped); ``timings``: a dict the stage ms are added to.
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
            X = lift(m, tmpl)
            good = np.isfinite(X).all(1)
            m, X = m.subset(good), X[good]
            res = solve_pnp(X, m.crop_xy, crop.camera.K, p.pnp, self.rng)
        if timings is not None:
            Timings(timings).merge(tm)
        q = quality(m.weights, res.inliers, m.n_candidates) if res.ok else 0.0
        corr = Correspondences(X, crop.crop_to_image(m.crop_xy), m.weights, res.inliers)
        return Registration(crop.pose_from_crop(res.pose) if res.ok else None, float(q), corr, crop, tmpl,
                            crop_img, m, tm.ms)

    def run(self, img, T, iterations: int, mask=None, timings: dict | None = None) -> RegistrationResult:
        """Up to ``iterations`` registrations, the first at ``T``, each next one at the last one's
        pose; returns the best-q estimate (``pose`` = ``T`` when none succeeded), ``score_start``
        the q of the first one's correspondences at ``T``, ``ok`` by ``min_q`` / ``min_inliers``
        alone (no comparison with the start: :meth:`refine` adds it).  ``timings``: a dict the
        stage ms are added to (the result's own)."""
        p = self.params
        out = RegistrationResult(T.copy(), timings=timings if timings is not None else {})
        if not self._in_view(T):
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
            if it == 0:
                out.score_start = reg.quality_at(T, p.pnp.threshold)
            if reg.pose is None:
                out.reason = "PnP failed (too few or degenerate correspondences)"
                break
            step_r = rotation_error_deg(reg.pose, cur)
            step_t = np.linalg.norm(reg.pose[:3, 3] - cur[:3, 3])
            cur = reg.pose
            if reg.q >= out.score:
                out.pose, out.score, out.registration = cur, reg.q, reg
            if not self._in_view(cur):
                out.reason = "estimate left the image"
                break
            if not coarse and step_r < p.stop_rot_deg and step_t < p.stop_trans * self.model.diameter:
                break
        out.ok = bool(out.score >= p.min_q and out.n_inliers >= p.min_inliers)
        return out

    def _refine(self, img, T, iterations, mask) -> RegistrationResult:
        p = self.params
        iterations = iterations or p.iterations
        out = self.run(img, T, iterations, mask)
        s0 = out.score_start
        if not out.ok and p.hypotheses_deg > 0 and out.reason != "object out of view":
            tries = [self.run(img, H, p.hypotheses_iterations, mask, out.timings)
                     for H in rotated_about_center(T, self.model.center, p.hypotheses_deg)]
            best = max(tries, key=lambda r: r.score)
            if best.score > out.score:
                more = self.run(img, best.pose, iterations, mask, out.timings)
                out = more if more.score >= best.score else best
                out.iterations += p.hypotheses_iterations * len(tries)
        out.score_start = s0
        out.ok = bool(out.score > s0 and out.score >= p.min_q and out.n_inliers >= p.min_inliers
                      and self._in_view(out.pose))
        if not out.ok:  # do no harm: a pose the refiner cannot vouch for is not returned
            out.reason = out.reason or ("no improvement over the start pose" if out.score <= s0 else
                                        f"q {out.score:.2f} / {out.n_inliers} inliers below min_q / min_inliers")
            out.reason += " (returned unchanged)"
            out.pose, out.score = T.copy(), s0
        return out


RegistrationRefiner = GoTrackRefiner  # the old name, kept for one release (gotrack_cv.RegistrationRefiner warns)
