"""Pose refinement on real photographs: LM-O (BOP) test scene 000002, issue 9's protocol.

Every visible object (visible fraction >= 0.1) of the first ``--frames`` photos of ``--split``
(default ``dev``: im_id < 600; ``test`` is for acceptance runs only, never for tuning) has its
ground-truth pose perturbed by exactly 5 deg / 5 mm, 15 deg / 15 mm and 30 deg / 30 mm (random
axis and direction, fixed seeds: every method and model variant gets the same start poses), and
each method in ``--methods`` refines it in the same run.  Two model variants are separate rows:
the LM-O vertex-coloured meshes, and the same meshes without colours (an untextured CAD model of
a textured real object).

Per level and method: ADD(-S) < 0.1 d (ADD-S for the symmetric eggbox 10 and glue 11), BOP
AR_MSPD / AR_MSSD, median rotation / translation errors, ms per refinement (wall clock, and as a
ratio of cv2.rapid's in the same run), share of ``ok``, share where ``ok`` equals success, and
the AUROC of ``score`` for success.

    python benchmarks/refine_real.py --quick
    python benchmarks/refine_real.py --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.stats import rankdata
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from peers import RAPID_SCHEDULE_SMALL, NoRefinement, RapidRefiner  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, translation_error  # noqa: E402
from gotrack_cv.core.metrics import add, adds, mspd, mspd_recall, mssd, mssd_recall  # noqa: E402
from gotrack_cv.pose.estimate import far_start_params  # noqa: E402

HEADING = "Refinement on real photographs (benchmarks/refine_real.py)"
LEVELS = (5, 15, 30)                       # degrees and mm
TARGETS = {5: 99.0, 15: 75.0, 30: 35.0}   # ADD(-S) % (issue 28)
AUROC_TARGET, MS_TARGET = 0.80, 500.0      # score AUROC at 15 and 30 deg, ms per refinement (issue 28)
LEARNED_OK = 1.1  # --learned-score: ok also gated on score + agreement >= this (the removed Refiner.Params.learned_ok)


def _refiner(joint=None, hypotheses=None, **params):
    def make(model, camera):
        p = gt.JointRefiner.Params(**params)
        for part, changes in ((p.joint, joint), (p.hypotheses, hypotheses)):
            for k, v in (changes or {}).items():
                setattr(part, k, v)
        return gt.JointRefiner.create(model, camera, p)
    return make


def _network(n: int, decoder=None, min_q: float | None = None):
    """The defaults + ``n`` registrations of the GoTrack network as a hypothesis (``decoder``: its
    ONNX, None the shipped one; ``min_q``: its q gate, None the default)."""
    hyp = dict(network=n, network_kwargs={"model": decoder} if decoder else {})
    return _refiner(hypotheses=hyp if min_q is None else dict(hyp, network_min_q=min_q))


#: method name -> factory(model, camera) of an object with ``refine(image, pose0) -> RefineResult``.
METHODS = {
    "none": lambda model, camera: NoRefinement(),
    "rapid": lambda model, camera: RapidRefiner(model, camera, RAPID_SCHEDULE_SMALL),
    "ours": _refiner(),                                            # JointRefiner defaults (the joint refiner)
    "single": _refiner(hypotheses=dict(deg=0.0, relearn=0)),       # the start's own fit only (no re-learning, no turned starts)
    "relearn": _refiner(hypotheses=dict(deg=0.0)),                 # the start's own fits only (no turned starts)
    "pnp": lambda model, camera: gt.GoTrackRefiner.create(model, camera),  # the paper's render -> match -> PnP loop
    "region": _refiner(joint=dict(edge_weight=0.0)),               # joint fit, region cue only
    "edges": _refiner(joint=dict(region_weight=0.0)),              # joint fit, edge cue only
    "fit-only": _refiner(joint=dict(registrations=0)),             # joint fit, no registration
    "contour+interior": _refiner(joint=dict(score_weights=(1.0, 0.0, 1.0))),  # score: mean of the two terms
    "any-gain": _refiner(min_score=0.0),                           # ok whenever the score beats the start's
    "far-start": _refiner(joint=dict(region=far_start_params().joint.region)),  # the estimator's region statistics
    "ours+net": _network(1),            # defaults + the GoTrack network's registration as a hypothesis (issue 32)
    "ours+net3": _network(3),           # ... its three registrations, each from the last one's pose
}


def symmetries(obj_id: int, model: gt.ObjectModel) -> list:
    """Identity, and for the symmetric LM-O objects (eggbox 10, glue 11) the 180 deg turn about
    the model's z axis through its box centre (their BOP discrete symmetry)."""
    S = [np.eye(4)]
    if obj_id in real_data.LMO_SYMMETRIC:
        T = np.diag([-1.0, -1.0, 1.0, 1.0])
        c = model.center
        T[:2, 3] = 2.0 * c[:2]
        S.append(T)
    return S


def auroc(scores, labels) -> float | None:
    """Area under the ROC curve of ``scores`` for binary ``labels`` (Mann-Whitney U with tied
    ranks); None when only one class is present."""
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return None
    r = rankdata(s)
    return float((r[y].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def untextured(model: gt.ObjectModel) -> gt.ObjectModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gt.ObjectModel(model.vertices, model.faces, name=model.name + " (grey)")


TERMS = ("contour", "region", "interior", "dinov2")  # dinov2: the learned score (--learned-score, issue 19)


def score_terms(refiner, pose) -> dict:
    """Every candidate score term of the joint refiner at ``pose`` in the image of its last refinement (statistics
    learned at its start pose), whatever the refiner's own
    ``score_weights``: contour orientation agreement, region score, interior edge score (None for
    models without texture edges).  Empty for other methods."""
    if not isinstance(refiner, gt.JointRefiner):
        return {}
    joint = refiner.joint
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dict(contour=joint.contour_agreement(pose), region=joint.region.score(joint.frame, pose),
                    interior=joint.edges.interior_score(joint.frame, pose))


def depth_corrected(pose, gt_pose, center):
    """``pose`` with the object's centre slid along its viewing ray to the true depth: what is
    left of the error is what the image shows (the ``ideal`` score of the benchmark)."""
    c = pose[:3, :3] @ center + pose[:3, 3]
    c_gt = gt_pose[:3, :3] @ center + gt_pose[:3, 3]
    out = pose.copy()
    out[:3, 3] = c * (c_gt[2] / c[2]) - pose[:3, :3] @ center
    return out


def evaluate(res, t0s, targets, models, camera, points, terms):
    """Numbers of one (variant, level, method) cell."""
    e_add, e_mspd, e_mssd, e_rot, e_tr, diam, e_ideal = [], [], [], [], [], [], []
    for r, t in zip(res, targets):
        m, P = models[t.obj_id], points[t.obj_id]
        sym = symmetries(t.obj_id, m)
        metric = adds if t.obj_id in real_data.LMO_SYMMETRIC else add
        e_add.append(metric(r.pose, t.pose_gt, P))
        e_ideal.append(metric(depth_corrected(r.pose, t.pose_gt, m.center), t.pose_gt, P) / m.diameter)
        e_mspd.append(mspd(r.pose, t.pose_gt, P, camera.K, sym))
        e_mssd.append(mssd(r.pose, t.pose_gt, P, sym))
        e_rot.append(rotation_error_deg(r.pose, t.pose_gt))
        e_tr.append(translation_error(r.pose, t.pose_gt))
        diam.append(m.diameter)
    success = np.array(e_add) < 0.1 * np.array(diam)
    ok = np.array([bool(r.ok) for r in res])
    scores = np.array([float(r.score) for r in res])
    term_auroc = {}
    for k in TERMS:
        v = [t.get(k) for t in terms]
        if any(x is not None for x in v):
            a = np.array([np.nan if x is None else x for x in v], float)
            term_auroc[k] = auroc(np.nan_to_num(a, nan=float(np.nanmedian(a))), success)
    learned_agree = None
    if "dinov2" in term_auroc:  # the refiner's score plus the learned one, equal weights (no fitting)
        a = np.nan_to_num(np.array([t.get("dinov2", np.nan) for t in terms], float), nan=-1.0)
        term_auroc["score+dinov2"] = auroc(scores + a, success)
        # what a gate on score + agreement >= LEARNED_OK reports: the same refinement, ok also gated
        learned_agree = 100.0 * ((ok & (scores + a >= LEARNED_OK)) == success).mean()
    return dict(auroc_terms=term_auroc, auroc_ideal=auroc(-np.array(e_ideal), success), learned_agree=learned_agree,
                n=len(res), add_recall=100.0 * success.mean(), ar_mspd=mspd_recall(e_mspd, camera.width),
                ar_mssd=mssd_recall(e_mssd, np.array(diam)), rot_med=float(np.median(e_rot)),
                trans_med=float(np.median(e_tr)), ms=float(np.mean(t0s)), ok=100.0 * ok.mean(),
                agree=100.0 * (ok == success).mean(), auroc=auroc(scores, success),
                success=success.tolist(), ok_list=ok.tolist(), scores=scores.tolist(),
                score_start=[float(getattr(r, 'score_start', 0.0)) for r in res], terms=terms)


def fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=50, help="photos of the split (all visible objects of each)")
    ap.add_argument("--skip-frames", type=int, default=0, help="start after this many photos of the split (a held-out "
                                                                  "set for a threshold chosen on the first ones)")
    ap.add_argument("--split", default="dev", choices=("dev", "test"),
                    help="dev (im_id < 600, for development) or test (held out: acceptance only)")
    ap.add_argument("--methods", default="none,rapid,ours", help=f"comma list of {list(METHODS)}")
    ap.add_argument("--variants", default="textured,untextured", help="model variants: textured, untextured")
    ap.add_argument("--levels", default=",".join(map(str, LEVELS)), help="perturbation levels (deg = mm)")
    ap.add_argument("--objects", help="comma list of obj_ids to keep (default all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="10 photos, smoke test")
    ap.add_argument("--learned-score", action="store_true", help="also the DINOv2 feature agreement of render and "
                    "photo at the returned pose (gotrack_cv.pose.learned_score; needs gotrack-cv models fetch dinov2)")
    ap.add_argument("--decoder", help="GoTrack decoder ONNX of the network hypothesis (ours+net, ours+net3; default: "
                                      "the shipped one)")
    ap.add_argument("--network-min-q", type=float, default=gt.JointRefiner.Params().hypotheses.network_min_q,
                    help="its q gate (JointRefiner.Params.hypotheses.network_min_q; 0: every registration counts)")
    ap.add_argument("--json", help="write all numbers to this file")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    ap.add_argument("--section", default="", help="suffix of the doc heading (keeps several runs apart)")
    args = ap.parse_args()
    if args.quick:
        args.frames = 10
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        ap.error(f"--methods: unknown {unknown}; choose from {list(METHODS)}")
    for m, n in (("ours+net", 1), ("ours+net3", 3)):  # the network hypothesis' decoder and q gate
        METHODS[m] = _network(n, args.decoder, args.network_min_q)
    levels = [int(v) for v in args.levels.split(",")]
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]

    targets = real_data.lmo_targets(min_visib=0.1, max_frames=args.frames + args.skip_frames, split=args.split)
    skipped = sorted({t.im_id for t in targets})[:args.skip_frames]
    targets = [t for t in targets if t.im_id not in skipped]
    if args.objects:
        keep = {int(o) for o in args.objects.split(",")}
        targets = [t for t in targets if t.obj_id in keep]
    camera = real_data.lmo_camera()
    base = real_data.lmo_models()
    points = {oid: m.sample_points(1000) for oid, m in base.items()}
    images = {}
    for t in targets:
        if t.im_id not in images:
            images[t.im_id] = real_data.lmo_image(t.im_id)
    pose0 = {level: [perturb_pose(t.pose_gt, np.random.default_rng([args.seed, level, i]), level, float(level))
                     for i, t in enumerate(targets)] for level in levels}

    rows, t_start = [], time.perf_counter()
    bar = tqdm(total=len(variants) * len(levels) * len(methods) * len(targets), desc="refine", unit="pose")
    if args.learned_score:  # one encoder for every variant
        from gotrack_cv.learned.dinov2 import Encoder
        from gotrack_cv.pose.learned_score import FeatureAgreement
        enc = Encoder(block=8)
    for variant in variants:
        models = base if variant == "textured" else {oid: untextured(m) for oid, m in base.items()}
        refiners = {m: {oid: METHODS[m](mod, camera) for oid, mod in models.items()} for m in methods}
        if args.learned_score:
            agree = {oid: FeatureAgreement(mod, camera, enc) for oid, mod in models.items()}
        first = {}
        for t in targets:
            first.setdefault(t.obj_id, t)
        for m in methods:  # warm-up (one-off model preprocessing is not a refinement's cost)
            for oid, t in first.items():
                refiners[m][oid].refine(images[t.im_id], t.pose_gt)
        for level in levels:
            for method in methods:
                res, ms, terms = [], [], []
                for t, p0 in zip(targets, pose0[level]):
                    ref = refiners[method][t.obj_id]
                    t0 = time.perf_counter()
                    res.append(ref.refine(images[t.im_id], p0))
                    ms.append((time.perf_counter() - t0) * 1e3)
                    terms.append(score_terms(ref, res[-1].pose))   # untimed
                    if args.learned_score and terms[-1]:
                        terms[-1]["dinov2"] = float(agree[t.obj_id].score(images[t.im_id], [res[-1].pose])[0])
                    bar.update()
                rows.append(dict(variant=variant, level=level, method=method,
                                 **evaluate(res, ms, targets, models, camera, points, terms)))
    bar.close()
    wall = time.perf_counter() - t_start

    rapid_ms = {(r["variant"], r["level"]): r["ms"] for r in rows if r["method"] == "rapid"}
    table = markdown_table(
        ["model", "error", "method", "n", "ADD(-S)<0.1d %", "AR_MSPD", "AR_MSSD", "med rot deg", "med trans mm",
         "ms/refine", "x cv2.rapid time", "ok %", "ok=success %", "score AUROC"],
        [[r["variant"], f"{r['level']} deg / {r['level']} mm", r["method"], r["n"], fmt(r["add_recall"]),
          fmt(r["ar_mspd"], ".3f"), fmt(r["ar_mssd"], ".3f"), fmt(r["rot_med"], ".2f"), fmt(r["trans_med"], ".1f"),
          fmt(r["ms"], ".0f"),
          fmt(r["ms"] / rapid_ms[(r["variant"], r["level"])], ".1f") if (r["variant"], r["level"]) in rapid_ms else "-",
          fmt(r["ok"], ".0f") if r["method"] not in ("none", "rapid") else "-",
          fmt(r["agree"], ".0f") if r["method"] not in ("none", "rapid") else "-",
          fmt(r["auroc"], ".3f") if r["method"] not in ("none", "rapid") else "-"] for r in rows])
    trows = []
    for r in rows:
        if r["method"] in ("none", "rapid") or r["level"] not in TARGETS:
            continue
        t_add, need_auroc = TARGETS[r["level"]], r["level"] != 5
        met = [r["add_recall"] >= t_add, not need_auroc or (r["auroc"] or 0) >= AUROC_TARGET, r["ms"] <= MS_TARGET]
        trows.append([r["variant"], f"{r['level']} deg", r["method"], f"{r['add_recall']:.1f} / >= {t_add:g}",
                      f"{fmt(r['auroc'], '.3f')}" + (f" / >= {AUROC_TARGET:g}" if need_auroc else ""),
                      f"{r['ms']:.0f} / <= {MS_TARGET:g}", "yes" if all(met) else "no"])
    term_rows = [[r["variant"], f"{r['level']} deg", r["method"], fmt(r["auroc"], ".3f")]
                 + [fmt(r["auroc_terms"].get(k), ".3f") for k in TERMS + ("score+dinov2",)]
                 + [fmt(r["auroc_ideal"], ".3f"), fmt(r["agree"], ".0f"), fmt(r["learned_agree"], ".0f")]
                 for r in rows if r["auroc_terms"]]
    term_table = markdown_table(["model", "error", "method", "score", "contour agreement", "region", "interior edges",
                                 "DINOv2 feature agreement", "score + DINOv2", "ideal", "ok=success %",
                                 f"ok=success % with learned_ok {LEARNED_OK:g}"], term_rows)
    target_table = markdown_table(["model", "error", "method", "ADD(-S) %", "AUROC", "ms", "all met"], trows)
    n_frames = len({t.im_id for t in targets})
    notes = [
        f"Data: LM-O test scene 000002 (real 640x480 photos), split `{args.split}`, {n_frames} photos"
        f"{f' after its first {args.skip_frames}' if args.skip_frames else ''}, "
        f"{len(targets)} targets (visible fraction >= 0.1; objects "
        + ", ".join(f"{o}: {sum(t.obj_id == o for t in targets)}" for o in sorted({t.obj_id for t in targets}))
        + "); GT perturbed by exactly the stated rotation (random axis) and translation (random direction), "
        f"seed {args.seed}, the same start poses for every method and model.",
        "Models: `textured` = the LM-O vertex-coloured meshes; `untextured` = the same meshes without colours "
        "(renders mid-grey: a CAD model of a textured object).",
        "Success: ADD < 0.1 d (ADD-S for eggbox 10 and glue 11); AR_MSPD / AR_MSSD use the identity and, for "
        "10 and 11, the 180 deg turn about the model z axis. ok=success: share of targets where `ok` equals "
        "success; AUROC: of `score` for success. `none` returns the start pose; `rapid` is cv2.rapid.Rapid "
        "as a refiner (benchmarks/peers.py). `ours`: `JointRefiner` defaults (the joint refiner); `pnp` (when run): "
        "`GoTrackRefiner` defaults (GoTrack's render -> match -> PnP registrations alone); `far-start` (when run): the defaults with "
        "the region statistics of a far start (`gotrack_cv.pose.estimate.far_start_params`: `fg_core` 0.4, "
        "`bg_gap_px` 12), the ones `PoseEstimator` refines retrieved poses with.",
        f"ms/refine: wall clock per refinement on this machine (shared cores; see the load average), after "
        f"one warm-up refinement per object and method (one-off model preprocessing); wall {wall / 60:.1f} min.",
    ]
    tables = [table]
    if term_rows:
        tables += ["Score terms: AUROC for success of each term at the returned pose (`score` is the one the "
                   "refiner uses, `JointRefiner.Params.joint.score_weights`); `ideal`: the AUROC of minus the true "
                   "ADD(-S) / d of the returned pose with its depth set to the true one (the object slid along its "
                   "viewing ray): the ranking of a perfect image-alignment score, blind only to depth errors:",
                   term_table]
    if trows:
        tables += ["Targets (issue 28; value / target; the ms on this shared machine, see the load average):",
                   target_table]
    publish(args.doc, HEADING + (f", {args.section}" if args.section else ""), notes, tables)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(args=vars(args), wall_s=wall, rows=rows), indent=1))


if __name__ == "__main__":
    main()
