"""Pose from a 2D box: template retrieval over SO(3) + multi-hypothesis refinement
(docs/METHOD.md, section "Pose from a box").

1. A virtual crop camera looks through the box centre (as the refiner's crops, docs/METHOD.md,
   section 1) with a focal length that maps the box's larger side to ``Params.retrieval.box_px`` pixels.
2. LINE-2D-style response maps of the crop: gradient orientation quantised to 8 bins over 180
   degrees, spread over a neighbourhood, cosine similarity to each bin.
3. Every onboarded template (view x in-plane rotation, :mod:`gotrack_cv.pose.onboarding`) is placed in
   the crop so that its 2D box matches the given box, and matches boxes around it
   (:meth:`PoseEstimator.placements`: a detector's box is off by some per cent, an occluded object's
   visible box is smaller than its own); its feature points are looked up in the response maps, its
   mask splits the box's colours.  The best ``retrieval.n_rerank`` at the given box, and the best at
   their best placement, are searched again over a few scales and shifts with a tighter spread; the
   two lists are taken in turn.
4. Each retained template gives a pose: rotation = template rotation, turned by the ray through the
   object centre (the virtual-camera correction); distance = template distance x focal ratio / scale.
5. The top ``top_k`` poses are screened by a cheap refinement (:class:`~gotrack_cv.pose.refine.JointRefiner`,
   the joint fit without registrations or turned starts); the best ``refinement.n_full`` of them are
   refined fully from their retrieved pose; the best by :meth:`PoseEstimator.ranking` (the refiner's
   ranking score, :class:`~gotrack_cv.pose.hypotheses.RankScore`, and colour agreement where the model
   looks like the photo) wins.  ``ok`` needs the refiner to vouch for it *and* no hypothesis more than
   ``refinement.ok_gap_deg`` away to rank within ``refinement.ok_margin`` of it (an ambiguous pose,
   a grey frame of a box, a symmetric silhouette, is not ok) and its object box to agree with the
   given one (``refinement.ok_box``).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.boxes import box_agreement, box_from_pose, validate_box
from ..core.camera import Camera, as_bgr
from ..core.crop import VirtualCrop
from ..core.errors import InvalidInputError, InvalidTypeError
from ..core.geometry import rotation_error_deg, turned_about_center
from ..core.model import ObjectModel
from ..core.params import check_params
from ..core.render import Light, RaycastRenderer
from .box_cues import BoxCues, grey_bgr, is_grey, response_maps
from .foundpose import FeatureEstimator, FeatureParams
from .onboarding import OnboardingParams, Templates, onboard
from .refine import HypothesisParams, JointRefiner


@dataclass
class Candidate:
    """One retrieved template: ``view`` / ``inplane`` indices, retrieval ``score`` (higher is better),
    ``scale`` (crop px per template px), object-centre pixel ``center`` in the crop, ``pose``
    (4x4 model->camera) before refinement."""

    view: int
    inplane: int
    score: float
    scale: float
    center: tuple
    pose: np.ndarray


@dataclass
class EstimateResult:
    """Outcome of :meth:`PoseEstimator.estimate`.

    ``pose`` best hypothesis after refinement (4x4 model->camera; the best retrieved pose when
    nothing refines), ``score`` its quality q in [0, 1], ``ok`` the refiner trusts it,
    ``hypotheses`` [(pose, score), ...] best first, one per retrieved candidate, ``retrieved`` the
    retrieval candidates (before refinement, best first), ``screened`` the cheap refinement's
    result for each of them and ``refined`` the final JointRefiner result for each of them (same
    order; for the ``n_full`` refined fully the better-scoring of that and the screening; both
    empty with ``top_k=0``), ``full`` the indices (into ``retrieved``) refined fully,
    ``timings`` ms per stage; ``features`` (methods "dinov2", "combined") the learned coarse stage's
    :class:`~gotrack_cv.pose.foundpose.FeatureStage` (retrieval scores, PnP hypotheses, query crop);
    ``margin`` how much the winner out-ranks the best hypothesis more than ``refinement.ok_gap_deg``
    from it (inf: none that far; small: the pose is ambiguous), ``colour`` the winner's
    :meth:`PoseEstimator.colour_agreement` with the photo, ``flips`` the screening results of the
    best hypotheses turned by 180 deg (``refinement.n_flip``; witnesses of an ambiguity for ``ok``,
    never the winner).
    """

    pose: np.ndarray
    score: float
    ok: bool
    hypotheses: list = field(default_factory=list)
    retrieved: list = field(default_factory=list)
    refined: list = field(default_factory=list)
    screened: list = field(default_factory=list)
    full: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    features: object = None
    margin: float = float("inf")
    colour: float = -1.0
    flips: list = field(default_factory=list)


METHODS = ("classical", "dinov2", "combined")  # PoseEstimator.Params.method
SCREEN_SCALES = (8, 4)  # the screening's joint-fit scales (px; the full schedule is (8, 4, 2, 1))
FLIPS = [np.diag(d) for d in ((1.0, -1.0, -1.0), (-1.0, 1.0, -1.0), (-1.0, -1.0, 1.0))]  # 180 deg about camera x, y, z
PRESELECT = 6  # retrieval: templates scored at every placement = this x retrieval.n_rerank


def _axis_rotation(z: np.ndarray) -> np.ndarray:
    """Rotation whose rows are the axes of a camera looking along ``z`` (as :func:`make_crop`)."""
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def far_start_params() -> JointRefiner.Params:
    """The refiner settings the estimator starts from retrieved poses with: the defaults, with
    every improvement kept (``min_score`` 0: the ranking judges) and the region statistics of a far
    start (:class:`~gotrack_cv.cues.region.RegionParams` ``fg_core`` 0.4, ``bg_gap_px`` 12): a template
    tens of degrees off puts the contour's neighbourhood on the wrong side of the true contour.
    LM-O dev, 200 targets (commit 46d39a5, the refiner's q then): AR_MSPD 0.397 -> 0.405 from GT boxes
    (ADD(-S) 15.0 -> 13.5 %), 0.316 -> 0.330 from jittered ones (docs/METHOD.md, section Pose from a box)."""
    p = JointRefiner.Params(min_score=0.0, hypotheses=HypothesisParams(relearn=0))  # as measured (8fa2254)
    p.joint.region.fg_core, p.joint.region.bg_gap_px = 0.4, 12
    return p


@dataclass
class RetrievalParams:
    """The classical coarse stage (steps 1-3 of the module docstring): the box crop, LINE-2D-style
    orientation responses and the box-level colour cues, z-scored and weighted."""

    box_px: int = 96                  # the box's larger side in the retrieval crop, px
    crop_scale: float = 1.6           # retrieval crop side = box_px x this
    min_gradient: float = 10.0        # Sobel magnitude of a crop gradient that counts
    radius_coarse: int = 6            # response spread (px) of the first pass over all templates
    radius_fine: int = 3              # response spread (px) of the re-ranking pass
    sharpness: float = 1.0            # orientation similarity |cos(difference)|^sharpness (below 0.3: 0)
    interior_weight: float = 0.5      # weight of interior features vs contour features (0..1)
    grid: int = 24                    # side of the box-normalised colour grid, px
    grid_fill: float = 0.9            # the box's larger side spans this share of the grid
    separation_weight: float = 1.0    # weight of the mask/background colour separation cue (z-scored)
    colour_weight: float = 0.5        # weight of the template colour NCC cue (z-scored)
    aspect_weight: float = 0.5        # weight of the box aspect-ratio agreement cue (z-scored)
    n_rerank: int = 60                # templates re-searched over scale and shift
    scales: tuple = (0.85, 0.92, 1.0, 1.08, 1.16)  # scale factors tried in re-ranking
    shift: float = 0.06               # shift step in re-ranking, fraction of box_px (-1, 0, +1 steps)
    box_scales: tuple = (0.87, 1.0, 1.15)  # retrieval places every template in the given box scaled by these ...
    box_shift: float = 0.08           # ... each also shifted by +-this share of the box's width and height (0: not)

    def __post_init__(self):
        check_params(self, at_least={"box_px": 16, "n_rerank": 1, "radius_coarse": 0, "radius_fine": 0, "grid": 4,
                                     "min_gradient": 0, "separation_weight": 0, "colour_weight": 0, "aspect_weight": 0,
                                     "shift": 0, "box_shift": 0},
                     positive=("crop_scale", "sharpness"), ratio=("grid_fill",))
        if not 0 <= self.interior_weight <= 1:
            raise InvalidInputError(f"RetrievalParams.interior_weight: expected a number in [0, 1], got "
                                    f"{self.interior_weight!r}")


@dataclass
class RefinementParams:
    """Step 5 of the module docstring: the cheap screening of every hypothesis, the full refinement
    of the best, the ranking (the refiner's score and colour agreement, :meth:`PoseEstimator.ranking`) and ``ok``."""

    n_full: int = 2                   # of the screened hypotheses, the best are refined fully (0: screening only)
    n_flip: int = 1                   # the best screened are also screened turned 180 deg about the camera x, y, z axes: ok's rivals
    refine_iterations: int | None = None  # refiner iterations per hypothesis (None: its default)
    refiner: JointRefiner.Params | None = None  # of the full refinement (None: far_start_params(): defaults, min_score 0, far-start statistics)
    screen: JointRefiner.Params | None = None   # of the screening (None: `refiner`'s, coarse scales only, no registrations or turned starts)
    colour_weight: float = 0.5        # ranking: the refiner's score + this x (colour agreement - colour_floor, if > 0)
    colour_floor: float = 0.5         # ... colour NCC of render and photo that starts to count (LM-O dev: neutral)
    min_score: float | None = 0.7     # ok needs the winner's q >= this (None: JointRefiner.Params().min_score) ...
    ok_margin: float = 0.08           # ... and every hypothesis more than ok_gap_deg from it to rank this much lower
    ok_gap_deg: float = 30.0          # ... (a rival that far off that ranks close: the pose is ambiguous, not ok) ...
    ok_box: float = 0.3               # ... and the winner's object box to agree with the given box this well (core.boxes.box_agreement)

    def __post_init__(self):
        check_params(self, at_least={"n_full": 0, "n_flip": 0, "refine_iterations": 1, "colour_weight": 0,
                                     "ok_margin": 0, "ok_box": 0, "ok_gap_deg": 0},
                     kinds={"refiner": JointRefiner.Params, "screen": JointRefiner.Params})


class PoseEstimator:
    """6DoF pose of one object from an image and its 2D box (x, y, w, h).

    >>> est = PoseEstimator.create(model, camera)       # onboards (or loads cached templates)
    >>> res = est.estimate(image_bgr, (x, y, w, h))     # res.pose, res.score, res.ok, res.hypotheses
    """

    @dataclass
    class Params:
        """Settings of :class:`PoseEstimator`: the coarse stage, and the refinement and ranking of its hypotheses."""

        method: str = "classical"         # coarse stage: "classical" (LINE-2D + colour cues), "dinov2" (FoundPose-style, gotrack_cv.pose.foundpose) or "combined" (both)
        top_k: int = 12                   # hypotheses retrieved and screened (0: retrieval only)
        min_view_gap_deg: float = 15.0    # hypotheses kept are at least this far apart in rotation
        n_learned: int = 3                # "combined": of the top_k hypotheses, this many are DINOv2 PnP poses, the rest classical
        retrieval: RetrievalParams = field(default_factory=RetrievalParams)  # the "classical" coarse stage
        learned: FeatureParams = field(default_factory=FeatureParams)  # the "dinov2" coarse stage: its templates, retrieval and PnP
        refinement: RefinementParams = field(default_factory=RefinementParams)  # screening, full refinement and ranking of the hypotheses
        onboarding: OnboardingParams = field(default_factory=OnboardingParams)  # template set (cache key)
        light: Light = field(default_factory=Light)  # template light (part of the cache key)
        cache_dir: str | None = None      # template cache folder (None: $GOTRACK_CV_CACHE/templates or ~/.cache/gotrack_cv/templates)
        use_cache: bool = True            # read/write the template cache
        progress: bool = False            # a bar on stderr while onboarding, when it is a terminal (gotrack-cv turns it on)

        def __post_init__(self):
            check_params(self, at_least={"top_k": 0, "min_view_gap_deg": 0, "n_learned": 0}, choices={"method": METHODS},
                         where="PoseEstimator.Params")
            if self.method == "combined" and not 0 < self.n_learned < max(self.top_k, 1):
                raise InvalidInputError(f"PoseEstimator.Params.n_learned: expected 1 .. top_k - 1 for method 'combined', "
                                        f"got {self.n_learned} (top_k {self.top_k})")

    def __init__(self, model: ObjectModel, camera: Camera, params: "PoseEstimator.Params | None" = None,
                 refiner: JointRefiner | None = None):
        if not isinstance(model, ObjectModel):
            raise InvalidTypeError(f"model: expected gotrack_cv.ObjectModel, got {type(model).__name__}")
        if not isinstance(camera, Camera):
            raise InvalidTypeError(f"camera: expected gotrack_cv.Camera, got {type(camera).__name__}")
        self.model, self.camera = model, camera
        self.params = p = params or PoseEstimator.Params()
        if not isinstance(p, PoseEstimator.Params):
            raise InvalidTypeError(f"params: expected PoseEstimator.Params, got {type(p).__qualname__}")
        t0 = time.perf_counter()
        self.features: FeatureEstimator | None = None
        self.templates: Templates | None = None
        if p.method in ("dinov2", "combined"):
            self.features = FeatureEstimator(model, camera, p.learned, p.light, p.cache_dir, p.use_cache, p.progress)
        if p.method in ("classical", "combined"):
            self._classical_templates()
        self.onboarding_s = time.perf_counter() - t0
        self.refiner = refiner if refiner is not None else (
            JointRefiner.create(model, camera, p.refinement.refiner or far_start_params()) if p.top_k > 0 else None)
        self.renderer = RaycastRenderer(model, light=p.light)
        self.screener = None
        if self.refiner is not None:
            rp = self.refiner.params
            sp = p.refinement.screen or replace(rp, joint=replace(rp.joint, registrations=0, scales=SCREEN_SCALES),
                                                hypotheses=HypothesisParams(deg=0.0, relearn=0))
            self.screener = JointRefiner.create(model, camera, sp)

    @classmethod
    def create(cls, model: ObjectModel, camera: Camera, params: "PoseEstimator.Params | None" = None, **kwargs):
        """cv2-style factory."""
        return cls(model, camera, params, **kwargs)

    def _classical_templates(self):
        """Onboard (or load) the LINE-2D templates and precompute their weights and colour descriptors."""
        p = self.params
        self.templates = onboard(self.model, p.onboarding, p.light, p.cache_dir, p.use_cache, p.progress)
        self._pts, self._bins, kinds, self._box_c, self._box_wh = self.templates.rotated()
        iw = p.retrieval.interior_weight
        w = np.where(kinds == 0, 1.0 - iw, np.where(kinds == 1, iw, 0.0))
        n_c, n_i = (kinds == 0).sum(1, keepdims=True), (kinds == 1).sum(1, keepdims=True)
        # each kind's weights sum to its share (a view without interior points relies on its contour)
        w = np.where(kinds == 0, w / np.maximum(n_c, 1), np.where(kinds == 1, w / np.maximum(n_i, 1), 0.0))
        self._w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)  # (V, N)
        self._box_cues = BoxCues(self.templates, p.retrieval.grid, p.retrieval.grid_fill)

    # -- retrieval ---------------------------------------------------------------------------------
    def box_crop(self, box) -> VirtualCrop:
        """Virtual crop camera through the centre of ``box`` (x, y, w, h), larger side -> ``box_px``."""
        x, y, w, h = box
        p = self.params.retrieval
        ray = np.r_[self.camera.normalized([[x + (w - 1) / 2.0, y + (h - 1) / 2.0]])[0], 1.0]
        R = _axis_rotation(ray)
        f = p.box_px / max(w / self.camera.K[0, 0], h / self.camera.K[1, 1])
        S = int(round(p.box_px * p.crop_scale))
        c = (S - 1) / 2.0
        return VirtualCrop(Camera(np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]]), S, S), R, self.camera)

    def _scores(self, R: np.ndarray, views, inpl, scale, center) -> np.ndarray:
        """Weighted mean response of templates (views[i], inpl[i]) at ``scale`` [i] and ``center`` [i, 2]."""
        pts = self._pts[views, inpl] * scale[:, None, None] + center[:, None, :]  # (M, N, 2)
        S = R.shape[1]
        xi, yi = np.round(pts[..., 0]).astype(np.int64), np.round(pts[..., 1]).astype(np.int64)
        inside = (xi >= 0) & (xi < S) & (yi >= 0) & (yi < S)
        val = R[self._bins[views, inpl], np.clip(yi, 0, S - 1), np.clip(xi, 0, S - 1)] * inside
        return (val * self._w[views]).sum(1)

    def retrieve(self, image, box, n: int | None = None) -> list[Candidate]:
        """The best ``n`` (default ``top_k``, at least 1) templates for ``box``, best first, with poses."""
        img = as_bgr(image, "image", self.camera)
        box = validate_box(box, self.camera)
        return self._retrieve(img, box, n or max(self.params.top_k, 1), {})

    def _retrieve(self, img, box, n, tm) -> list[Candidate]:
        p = self.params
        if p.method == "classical":
            return self._retrieve_classical(img, box, n, tm)
        if p.method == "dinov2":
            return self._retrieve_learned(img, box, n, tm)
        learned = self._retrieve_learned(img, box, min(p.n_learned, n - 1), tm) if n > 1 else []
        learned_ms = tm.pop("retrieval_ms", 0.0)
        out = self._retrieve_classical(img, box, n, tm)[:max(n - len(learned), 1)]
        tm["retrieval_ms"] += learned_ms
        return out + [c for c in learned if all(rotation_error_deg(c.pose, o.pose) >= p.min_view_gap_deg for o in out)]

    def _retrieve_learned(self, img, box, n, tm) -> list[Candidate]:
        """The DINOv2 stage's PnP hypotheses (template index as view, inplane 0)."""
        p = self.params
        tm["features"] = stage = self.features.hypotheses(img, box, tm)
        c = (p.learned.crop_px - 1) / 2.0
        return [Candidate(k, 0, q, 1.0, (c, c), T) for k, q, T in self.features.poses(stage, n, p.min_view_gap_deg)]

    def placements(self, bw: float, bh: float) -> np.ndarray:
        """(J, 3) boxes tried around the given one in the retrieval crop, the given one first: scale
        factor and centre offset (px) from ``retrieval.box_scales`` x (no shift, +-``box_shift`` of the
        box's width / height): a detector's box is off by some per cent in place and size, and an
        occluded object's visible box is smaller than its own."""
        p = self.params.retrieval
        shifts = [(0.0, 0.0)] + ([(dx * p.box_shift * bw, dy * p.box_shift * bh)
                                  for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1))] if p.box_shift > 0 else [])
        out = [(f, dx, dy) for f in p.box_scales for dx, dy in shifts]
        return np.array([(1.0, 0.0, 0.0)] + [x for x in out if x != (1.0, 0.0, 0.0)])

    def _retrieve_classical(self, img, box, n, tm) -> list[Candidate]:
        """Step 3 of the module docstring: every template at the given box and (the most promising)
        at every box of :meth:`placements` (coarse spread); the best ``n_rerank`` at the given box and
        the best at their best placement searched again (:meth:`_rerank`, fine spread); the best ``n``,
        from the two lists in turn, at least ``min_view_gap_deg`` apart, with poses."""
        p, gap = self.params.retrieval, self.params.min_view_gap_deg
        t0 = time.perf_counter()
        crop = self.box_crop(box)
        crop_img = crop.warp(img)
        S = crop.camera.width
        c = (S - 1) / 2.0
        f = crop.camera.K[0, 0]
        bw, bh = box[2] * f / self.camera.K[0, 0], box[3] * f / self.camera.K[1, 1]
        Rc = response_maps(crop_img, p.radius_coarse, p.min_gradient, p.sharpness)
        Rf = response_maps(crop_img, p.radius_fine, p.min_gradient, p.sharpness)
        t1 = time.perf_counter()
        V, P = self._bins.shape[:2]
        views, inpl = np.divmod(np.arange(V * P), P)
        wt, ht = self._box_wh[views, inpl, 0], self._box_wh[views, inpl, 1]
        scale0 = np.sqrt(bw * bh / np.maximum(wt * ht, 1e-6))
        aspect = -np.abs(np.log(np.maximum(wt, 1e-6) / np.maximum(ht, 1e-6)) - np.log(bw / bh))
        # every cue z-scored over the templates at the given box (the same shift and scale for every
        # placement, so that placements compare), then weighted: orientation (templates placed at the
        # box fit) and the box-level cues.  Orientation at every placement only for the best
        # n_rerank x PRESELECT by the orientation at the given box and the box cues at any placement.
        place = self.placements(bw, bh)
        cues = self._box_cues(crop_img, np.c_[c + place[:, 1:], p.box_px * place[:, 0]])
        cues["aspect"] = np.broadcast_to(aspect, (len(place), V * P))
        line0 = self._scores(Rc, views, inpl, scale0, c - self._box_c[views, inpl] * scale0[:, None])
        norm = {k: (v[0].mean(), v[0].std() + 1e-9) for k, v in cues.items()}
        norm["line"] = (line0.mean(), line0.std() + 1e-9)
        z = {k: (v - norm[k][0]) / norm[k][1] for k, v in cues.items()}
        prior = p.separation_weight * z["separation"] + p.colour_weight * z["ncc"] + p.aspect_weight * z["aspect"]
        line_z = (line0 - norm["line"][0]) / norm["line"][1]
        pre = np.argsort(-(line_z + prior.max(0)))[:p.n_rerank * PRESELECT] if len(place) > 1 else np.arange(V * P)
        total = np.empty((len(place), len(pre)))
        total[0] = line_z[pre]
        for j, (fac, dx, dy) in enumerate(place[1:], 1):
            sc = scale0[pre] * fac
            ce = np.array([c + dx, c + dy]) - self._box_c[views[pre], inpl[pre]] * sc[:, None]
            total[j] = (self._scores(Rc, views[pre], inpl[pre], sc, ce) - norm["line"][0]) / norm["line"][1]
        total += prior[:, pre]
        where = total.argmax(0)
        keep = np.argsort(-total[where, np.arange(len(pre))])[:p.n_rerank]
        given = np.argsort(-(line_z + prior[0]))[:p.n_rerank]  # the given box alone (as one placement)
        lists = [(given, np.zeros(len(given), np.int64))] + ([(pre[keep], where[keep])] if len(place) > 1 else [])
        # re-rank each list: a few scales and shifts around each one's placement, tight spread; then
        # the candidates of the lists taken in turn (the given box's first), each at least `gap` apart
        ranked = [self._rerank(crop, Rf, views[top], inpl[top], scale0[top], place[w], prior[w, top], norm["line"])
                  for top, w in lists]
        out: list[Candidate] = []
        for k in range(max(len(r) for r in ranked)):
            for r in ranked:
                if k < len(r) and len(out) < n and all(rotation_error_deg(r[k].pose, o.pose) >= gap for o in out):
                    out.append(r[k])
        tm["crop_ms"] = (t1 - t0) * 1e3
        tm["retrieval_ms"] = (time.perf_counter() - t1) * 1e3
        return out

    def _rerank(self, crop, Rf, views, inpl, scale0, place, prior, norm) -> list[Candidate]:
        """Templates (views[i], inpl[i]) at their placement (scale factor, shift) searched over
        ``retrieval.scales`` x 3 x 3 shifts with the fine responses ``Rf``; each at its best, best first."""
        p = self.params.retrieval
        c = (crop.camera.width - 1) / 2.0
        step = p.shift * p.box_px
        offs = np.array([(a, b) for a in (-step, 0.0, step) for b in (-step, 0.0, step)])
        fac = np.asarray(p.scales, np.float64)
        M, F, O = len(views), len(fac), len(offs)
        vv, ii = np.repeat(views, F * O), np.repeat(inpl, F * O)
        sc = ((scale0 * place[:, 0])[:, None] * fac[None]).repeat(O, 1).ravel()
        ce = np.repeat(c + place[:, 1:], F * O, 0) + np.tile(offs, (M * F, 1)) - self._box_c[vv, ii] * sc[:, None]
        s2 = (self._scores(Rf, vv, ii, sc, ce).reshape(M, F * O) - norm[0]) / norm[1] + prior[:, None]
        best = s2.argmax(1)
        out = []
        for m in np.argsort(-s2[np.arange(M), best]):
            k = m * F * O + best[m]
            out.append(Candidate(int(vv[k]), int(ii[k]), float(s2[m, best[m]]), float(sc[k]), tuple(ce[k]),
                                 self._pose(crop, int(vv[k]), int(ii[k]), float(sc[k]), ce[k])))
        return out

    def _pose(self, crop: VirtualCrop, view: int, inplane: int, scale: float, center) -> np.ndarray:
        """Model->camera pose of template (view, inplane) drawn at ``scale`` with its object centre
        at crop pixel ``center``: the template rotation seen along the ray through that pixel."""
        t = self.templates
        T_t = t.pose(view, inplane)
        ray = np.r_[crop.camera.normalized(np.asarray(center, np.float64)[None])[0], 1.0]
        M = _axis_rotation(ray).T  # ray-camera -> crop-camera coordinates
        dist = t.distance * (crop.camera.K[0, 0] / t.camera.K[0, 0]) / scale
        T = np.eye(4)
        T[:3, :3] = M @ T_t[:3, :3]
        T[:3, 3] = ray / np.linalg.norm(ray) * dist - T[:3, :3] @ self.model.center
        return crop.pose_from_crop(T)

    def colour_agreement(self, crop: VirtualCrop, crop_img: np.ndarray, pose) -> float:
        """Masked colour NCC (mean over the BGR channels, in [-1, 1]) of the model rendered at
        ``pose`` with the photo warped into ``crop`` (``crop_img``); -1 when nothing is visible."""
        r = self.renderer.render(crop.pose_to_crop(pose), crop.camera)
        if r.mask.sum() < 10:
            return -1.0
        render = grey_bgr(r.bgr) if is_grey(crop_img) else r.bgr
        a, b = render[r.mask].astype(np.float64), crop_img[r.mask].astype(np.float64)
        a, b = a - a.mean(0), b - b.mean(0)
        return float(np.mean((a * b).sum(0) / np.sqrt((a * a).sum(0) * (b * b).sum(0) + 1e-6)))

    def ranking(self, crop: VirtualCrop, crop_img: np.ndarray, results: list, memo: dict | None = None) -> np.ndarray:
        """Ranking value of each refined hypothesis: its score q (the refiner's ranking score,
        :class:`~gotrack_cv.pose.hypotheses.RankScore`) + ``refinement.colour_weight`` x (colour agreement
        - ``colour_floor``, where positive): q compares contours, so it cannot tell apart the poses
        of a symmetric silhouette; a render whose colours match the photo can (a model that does
        not look like the photo stays below the floor, and q alone ranks).  ``memo``: colour
        agreements by result id, reused across calls."""
        p = self.params.refinement
        s = np.array([r.score for r in results], np.float64)
        reach = s.max() - p.colour_weight * (1.0 - p.colour_floor)  # below it, no bonus can win
        memo = {} if memo is None else memo
        if p.colour_weight > 0:
            for i, r in enumerate(results):
                if s[i] > reach:
                    if id(r) not in memo:
                        memo[id(r)] = self.colour_agreement(crop, crop_img, r.pose)
                    s[i] += p.colour_weight * max(memo[id(r)] - p.colour_floor, 0.0)
        return s

    def order(self, crop: VirtualCrop, crop_img: np.ndarray, results: list, memo: dict | None = None) -> list[int]:
        """Indices of refined hypotheses, best first, by :meth:`ranking`."""
        s = self.ranking(crop, crop_img, results, memo)
        return sorted(range(len(results)), key=lambda i: s[i], reverse=True)

    def _refine(self, img, box, cands: list[Candidate], tm: dict) -> EstimateResult:
        """Screen every candidate cheaply, and the best ``n_flip`` screened turned by 180 deg about
        the camera's axes through the centre (an object's near-symmetric silhouettes: ``ok`` sees
        the ambiguity; as winners they lost more often than they won, LM-O dev); refine the best
        ``n_full`` by :meth:`order` fully from their retrieved poses; per candidate the
        better-scoring of the two results counts, the best by :meth:`ranking` wins (docs/METHOD.md,
        section "Pose from a box")."""
        p = self.params.refinement
        t1 = time.perf_counter()
        crop = self.box_crop(box)
        crop_img = crop.warp(img)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            screened = self.screener.refine_hypotheses(img, [c.pose for c in cands], p.refine_iterations).candidates
            memo: dict = {}
            flips = [turned_about_center(screened[i].pose, self.model.center, F)
                     for i in self.order(crop, crop_img, screened, memo)[:p.n_flip] for F in FLIPS]
            flips = self.screener.refine_hypotheses(img, flips, p.refine_iterations).candidates if flips else []
            full = self.order(crop, crop_img, screened, memo)[:p.n_full]
            t2 = time.perf_counter()
            done = self.refiner.refine_hypotheses(img, [cands[i].pose for i in full], p.refine_iterations).candidates \
                if full else []
        refined = list(screened)
        for i, r in zip(full, done):
            refined[i] = max(r, screened[i], key=lambda x: x.score)
        value = self.ranking(crop, crop_img, refined + flips, memo)
        ranked = [refined[i] for i in sorted(range(len(refined)), key=lambda i: value[i], reverse=True)]
        best = ranked[0]
        min_score = JointRefiner.Params().min_score if p.min_score is None else p.min_score
        # ok: the refiner vouches for the winner, and no hypothesis (or flip) far from it ranks close to it
        rival = max((v for r, v in zip(refined + flips, value) if rotation_error_deg(r.pose, best.pose) > p.ok_gap_deg),
                    default=-np.inf)
        margin = float(value[:len(refined)].max() - rival)
        colour = memo[id(best)] if id(best) in memo else self.colour_agreement(crop, crop_img, best.pose)
        agree = box_agreement(box_from_pose(self.model, self.camera, best.pose), box)
        ok = best.ok and best.score >= min_score and margin > p.ok_margin and agree >= p.ok_box
        tm["screen_ms"] = (t2 - t1) * 1e3
        tm["refine_ms"] = (time.perf_counter() - t1) * 1e3
        return EstimateResult(best.pose, float(best.score), bool(ok),
                              [(r.pose, float(r.score)) for r in ranked], cands, refined, list(screened), full, tm,
                              margin=margin, colour=float(colour), flips=flips)

    # -- public API --------------------------------------------------------------------------------
    def estimate(self, image, box) -> EstimateResult:
        """Pose of the object inside ``box`` = (x, y, w, h) pixels of ``image`` (BGR/gray uint8 of the
        camera's size).  Raises for a malformed box or image; a box without the object gives
        ``ok=False`` with the best guess."""
        img = as_bgr(image, "image", self.camera)
        box = validate_box(box, self.camera)
        t0 = time.perf_counter()
        tm: dict = {}
        cands = self._retrieve(img, box, max(self.params.top_k, 1), tm)
        if self.refiner is None:
            res = EstimateResult(cands[0].pose, cands[0].score, False, [(c.pose, c.score) for c in cands], cands,
                                 timings=tm)
        else:
            res = self._refine(img, box, cands, tm)
        tm["total_ms"] = (time.perf_counter() - t0) * 1e3
        res.features = tm.pop("features", None)
        return res
