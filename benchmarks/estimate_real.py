"""Pose from a 2D box (issues 11, 28) on real LM-O photos and on synthetic scenes.

Real part: LM-O test scene 000002, development split (im_id < 600), every object with visible
fraction >= 0.3, given (a) its visible box from the ground truth and (b) that box jittered by up to
10 % of its size in position and 0.85-1.15 in scale (fixed seed).  ``PoseEstimator`` defaults
(retrieval over the onboarded templates at boxes around the given one, top-k screened by a cheap
refinement (the best one also turned by 180 deg: rivals for ok), the best ``n_full`` refined fully, ranked by the
refiner's score and colour agreement).  Reported: ADD(-S) < 0.1 d (ADD-S for eggbox 10 and glue
11), AR_MSPD, median rotation error, ms per estimate, the retrieval alone (before refinement), the
best of the refined hypotheses (an oracle, to show how well the ranking picks), ``ok`` (how often,
how often more than 30 deg off: issue 28's target is none), each refined hypothesis's candidate
scores' AUROC against its success; onboarding seconds per object (built, and loaded from the cache).
``--methods before,classical`` adds the A/B baseline in the same run: the classical stage with issue
28's starting settings (one box placement, top_k 10, no flips, n_full 1, ok = the refiner's).

Synthetic part: textured and untextured meshes of ``gotrack_cv.data.meshes`` rendered at random
poses over real photos, GT boxes, ADD < 0.1 d (and ADD-S: the grey box looks the same at its
180-degree turns, so its target is counted in ADD-S, as LM-O's symmetric objects).

    python benchmarks/estimate_real.py --methods before,classical --max-targets 40 --seed 2 --synthetic 0 --no-learned-score --doc docs/BENCHMARKS.md
    python benchmarks/estimate_real.py --untextured --max-targets 100 --synthetic 0 --doc docs/BENCHMARKS.md

Both coarse stages in one run (issue 19): ``--methods classical,dinov2`` gives a row per method and
box, with the DINOv2 stage's retrieval recall (its templates' rotations), the share of targets whose
first / any PnP hypothesis is within 15 deg, the encoder's ms, and the learned score (DINOv2 feature
agreement of render and photo, pose/learned_score.py) re-ranking the three best refined hypotheses:

    python benchmarks/estimate_real.py --methods classical,dinov2 --objects 1,5,6,8 --max-targets 40 --synthetic 0 --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import real_data  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from refine_real import auroc, symmetries, untextured  # noqa: E402

import gotrack_cv as gt  # noqa: E402
from gotrack_cv.data.images import background  # noqa: E402
from gotrack_cv.data.meshes import textured_blob, textured_box  # noqa: E402
from gotrack_cv.data.synthetic import random_pose, rbot_camera  # noqa: E402
from gotrack_cv.core.geometry import rotation_error_deg, translation_error  # noqa: E402
from gotrack_cv.core.metrics import add, adds, mspd, mspd_recall, mssd, mssd_recall  # noqa: E402
from gotrack_cv.learned.dinov2 import Encoder  # noqa: E402
from gotrack_cv.pose.estimate import RefinementParams, RetrievalParams, far_start_params  # noqa: E402
from gotrack_cv.pose.refine import HypothesisParams  # noqa: E402
from gotrack_cv.pose.foundpose import box_crop  # noqa: E402
from gotrack_cv.pose.learned_score import FeatureAgreement  # noqa: E402

HEADING = "Pose from a box (benchmarks/estimate_real.py)"
RETRIEVAL_DEG = 15.0  # a retrieved template this close to the ground truth's rotation counts as found
SYN_METRIC = lambda name: "ADD-S" if name == "untextured box" else "ADD"  # noqa: E731  (see the docstring)
TARGETS = dict(gt_ar=0.75, gt_add=50.0, jit_ar=0.70, ms=1000.0, onboard_s=60.0, cache_s=2.0,
               syn_textured=90.0, syn_untextured=70.0)
TARGETS_28 = dict(gt_ar=0.55, jit_ar=0.48, gt_add=30.0, ms=1500.0, false_ok=0)  # issue 28
BEFORE = "before"  # a --methods entry: the classical stage with issue 28's starting settings (the A/B baseline)
OK_DEG = 30.0  # an estimate further off than this (deg, least over the symmetries) must not be ok=True
CAND_SCORES = ("q", "contour", "chamfer", "separation", "region", "colour", "retrieval")  # per refined hypothesis, AUROC
SCORE_TOP, SCORE_WEIGHTS = 3, (0.5, 1.0, 2.0)  # learned score: re-ranks the best 3 by q + w x agreement


def syn_target(name: str) -> float:
    return TARGETS["syn_untextured" if "untex" in name else "syn_textured"]


def jitter(box, rng, shift=0.10, scale=(0.85, 1.15)):
    """A detector-like box: centre moved by up to ``shift`` of the size, size scaled in ``scale``."""
    x, y, w, h = box
    s = rng.uniform(*scale)
    cx, cy = x + w / 2 + rng.uniform(-shift, shift) * w, y + h / 2 + rng.uniform(-shift, shift) * h
    return (cx - s * w / 2, cy - s * h / 2, s * w, s * h)


def rotation_error_sym(P, t, sym) -> float:
    """Rotation error (deg) to the ground truth, the least over the object's symmetries."""
    return min(rotation_error_deg(P, t.pose_gt @ S) for S in sym)


def errors(P, t, model, camera, pts):
    sym = symmetries(t.obj_id, model)
    e = (adds if t.obj_id in real_data.LMO_SYMMETRIC else add)(P, t.pose_gt, pts)
    return dict(add=e / model.diameter, mspd=mspd(P, t.pose_gt, pts, camera.K, sym),
                mssd=mssd(P, t.pose_gt, pts, sym), rot=rotation_error_deg(P, t.pose_gt),
                tr=translation_error(P, t.pose_gt))


def summary(rows, camera, diam) -> dict:
    def col(k, which="final"):
        return np.array([r[which][k] for r in rows])
    ok = col("add") < 0.1
    return dict(n=len(rows), add=100 * ok.mean(), ar_mspd=mspd_recall(col("mspd"), camera.width),
                ar_mssd=mssd_recall(col("mssd"), diam), rot=np.median(col("rot")), tr=np.median(col("tr")),
                ms=np.mean([r["ms"] for r in rows]), auroc=auroc([r["score"] for r in rows], ok),
                ret_ar=mspd_recall(col("mspd", "retrieval"), camera.width),
                oracle_ar=mspd_recall(col("mspd", "oracle"), camera.width),
                q_best=100 * np.mean([r["q_picked_best"] for r in rows]),
                screen_ar=mspd_recall(col("mspd", "screen"), camera.width),
                ret_first=100 * np.mean([r["retrieved_rot"][0] < RETRIEVAL_DEG for r in rows]),
                ret_any=100 * np.mean([min(r["retrieved_rot"]) < RETRIEVAL_DEG for r in rows]),
                stage_ms={k: float(np.mean([r["timings"].get(k, 0.0) for r in rows]))
                          for k in ("crop_ms", "encoder_ms", "retrieval_ms", "pnp_ms", "screen_ms", "refine_ms")},
                ok=100 * np.mean([r["ok"] for r in rows]),
                false_ok=int(sum(r["ok"] and r["rot"] > OK_DEG for r in rows)),
                right_ok=100 * np.mean([r["ok"] for r in rows if r["rot"] <= OK_DEG] or [np.nan]),
                cand_auroc={k: auroc([c[k] for r in rows for c in r["cands"]], [c["success"] for r in rows for c in r["cands"]])
                            for k in CAND_SCORES},
                pnp_first=100 * np.mean([r.get("pnp_first", np.nan) for r in rows]),
                pnp_any=100 * np.mean([r.get("pnp_any", np.nan) for r in rows]),
                learned={w: (mspd_recall(np.array([r["learned"][w]["mspd"] for r in rows]), camera.width),
                             100 * np.mean([r["learned"][w]["add"] < 0.1 for r in rows]))
                         for w in (rows[0].get("learned") or {})})


def candidates(est, img, box, res, t, m, camera, pts) -> list[dict]:
    """Per refined hypothesis: its candidate scores (q and its terms, the colour agreement, the
    retrieval score) and whether it succeeds (ADD(-S) < 0.1 d)."""
    if not res.refined:
        return []
    crop = est.box_crop(box)
    crop_img = crop.warp(img)
    out = []
    for i, (c, r) in enumerate(zip(res.retrieved, res.refined)):
        e = errors(r.pose, t, m, camera, pts)
        out.append(dict({k: r.features.get(k, 0.0) for k in CAND_SCORES[1:5]}, q=r.score, retrieval=c.score,
                        colour=est.colour_agreement(crop, crop_img, r.pose), success=e["add"] < 0.1, mspd=e["mspd"],
                        full=i in res.full))
    return out


def learned_rerank(scorer, img, box, res, t, m, camera, pts) -> dict:
    """Errors of the pick among the best ``SCORE_TOP`` refined hypotheses by q + w x the learned
    score, for each w of ``SCORE_WEIGHTS``, by q alone (w = 0) and by the learned score alone."""
    crop = box_crop(camera, box, 224, 1.2)
    hyp = res.hypotheses[:SCORE_TOP]
    a = scorer.score(img, [P for P, _ in hyp], crop, crop.warp(img))
    q = np.array([s for _, s in hyp])
    out = {w: errors(hyp[int(np.argmax(q + w * a))][0], t, m, camera, pts) for w in (0.0,) + SCORE_WEIGHTS}
    out["alone"] = errors(hyp[int(np.argmax(a))][0], t, m, camera, pts)
    return out


def feature_stage(est, res, t, m) -> dict:
    """Retrieval recall of the DINOv2 templates and PnP recall of its hypotheses (method dinov2)."""
    st, sym = res.features, symmetries(t.obj_id, m)
    Tg = st.crop.pose_to_crop(t.pose_gt)
    top = np.argsort(-st.scores)[:max(len(res.retrieved), 1)]
    ret = [min(rotation_error_deg(est.features.templates.poses[j], Tg @ S) for S in sym) for j in top]
    pnp = [rotation_error_sym(h.pose, t, sym) for h in st.hypotheses if h.pose is not None] or [180.0]
    return dict(retrieved_rot=ret, pnp_first=pnp[0] < RETRIEVAL_DEG, pnp_any=min(pnp) < RETRIEVAL_DEG)


def estimator_params(name: str, folder: str, params: dict) -> gt.PoseEstimator.Params:
    """The estimator of a --methods entry: a coarse stage (its defaults, with the run's top_k /
    n_full), or ``before``: one box placement, top_k 10, q + colour ranking and ok = the refiner's
    (the settings before issue 28)."""
    if name != BEFORE:
        return gt.PoseEstimator.Params(cache_dir=folder, method=name, **params)
    return gt.PoseEstimator.Params(cache_dir=folder, progress=False, top_k=10,
                                   retrieval=RetrievalParams(box_scales=(1.0,), box_shift=0.0),
                                   refinement=RefinementParams(n_full=1, n_flip=0, ok_margin=0.0, ok_box=0.0, min_score=None,
                                                                 screen=before_screen()))


def before_screen() -> gt.JointRefiner.Params:
    """The screening before issue 28: the estimator's full refiner without registrations (and, since
    the refiner has them, without turned starts)."""
    p = far_start_params()
    return replace(p, joint=replace(p.joint, registrations=0), hypotheses=HypothesisParams(deg=0.0))


def run_real(args):
    targets = real_data.lmo_targets(min_visib=0.3, max_frames=args.frames, split="dev")
    if args.objects:
        targets = [t for t in targets if t.obj_id in {int(o) for o in args.objects.split(",")}]
    rng = np.random.default_rng(args.seed)
    if args.max_targets and len(targets) > args.max_targets:
        targets = [targets[i] for i in sorted(rng.choice(len(targets), args.max_targets, replace=False))]
    models, camera = real_data.lmo_models(), real_data.lmo_camera()
    if args.untextured:
        models = {k: untextured(m) for k, m in models.items()}
    params = dict(top_k=args.top_k, refinement=RefinementParams(n_full=args.n_full), progress=False)
    methods = args.methods.split(",")
    ests, onboard = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for meth in methods:
            folder = args.feature_cache if meth != "classical" and args.feature_cache else tmp
            for oid in sorted({t.obj_id for t in targets}):
                mp = estimator_params(meth, folder, params)
                t0 = time.perf_counter()
                first = gt.PoseEstimator.create(models[oid], camera, mp)
                t1 = time.perf_counter()
                ests[meth, oid] = gt.PoseEstimator.create(models[oid], camera, mp)
                # a --feature-cache built in an earlier run: its build time is stored with it
                built = t1 - t0
                if first.features is not None and first.features.templates.from_cache:
                    built = first.features.templates.build_s + (built if meth == "combined" else 0.0)
                onboard[meth, oid] = (built, time.perf_counter() - t1)
                print(f"[estimate_real] onboarded {meth} {oid}: {built:.1f} s built, {onboard[meth, oid][1]:.2f} s "
                      "cached", file=sys.stderr, flush=True)
    scorer = {}
    if not args.no_learned_score:
        enc = Encoder(block=8)
        scorer = {oid: FeatureAgreement(models[oid], camera, enc) for oid in {t.obj_id for t in targets}}
    out = {(meth, name): [] for meth in methods for name in ("GT box", "jittered box")}
    jit_rng = np.random.default_rng(args.seed + 1)
    images = {}
    for k, t in enumerate(targets):
        if t.im_id not in images:
            images = {t.im_id: real_data.lmo_image(t.im_id)}
        m = models[t.obj_id]
        pts = m.sample_points(1000)
        boxes = (("GT box", t.box), ("jittered box", jitter(t.box, jit_rng)))
        for meth in methods:
            est = ests[meth, t.obj_id]
            for name, box in boxes:
                t0 = time.perf_counter()
                res = est.estimate(images[t.im_id], box)
                ms = (time.perf_counter() - t0) * 1e3
                hyp = [errors(P, t, m, camera, pts) for P, _ in res.hypotheses]
                best = min(range(len(hyp)), key=lambda i: hyp[i]["mspd"])
                scr = max(res.screened, key=lambda r: r.score).pose if res.screened else res.pose
                row = dict(final=errors(res.pose, t, m, camera, pts), score=res.score, ms=ms,
                           timings=res.timings, screen=errors(scr, t, m, camera, pts),
                           retrieval=errors(res.retrieved[0].pose, t, m, camera, pts),
                           oracle=hyp[best], q_picked_best=hyp[best]["mspd"] >= hyp[0]["mspd"] - 1e-9,
                           retrieved_rot=[rotation_error_sym(c.pose, t, symmetries(t.obj_id, m))
                                          for c in res.retrieved],
                           ok=res.ok, rot=rotation_error_sym(res.pose, t, symmetries(t.obj_id, m)), margin=res.margin,
                           colour=res.colour, obj=t.obj_id, im=t.im_id,
                           cands=candidates(est, images[t.im_id], box, res, t, m, camera, pts))
                if est.features is not None:
                    row.update(feature_stage(est, res, t, m))
                if scorer:
                    row["learned"] = learned_rerank(scorer[t.obj_id], images[t.im_id], box, res, t, m, camera, pts)
                out[meth, name].append(row)
        print(f"[estimate_real] {k + 1}/{len(targets)}", file=sys.stderr, flush=True)
    if args.rows:
        with open(args.rows, "w") as fh:
            json.dump({f"{k[0]}, {k[1]}": [{c: r[c] for c in ("ok", "rot", "margin", "colour", "score", "obj", "im", "cands")}
                                           | dict(add=r["final"]["add"]) for r in v] for k, v in out.items()}, fh,
                      default=float)
    diam = np.array([models[t.obj_id].diameter for t in targets])
    return {key: summary(rows, camera, diam) for key, rows in out.items()}, onboard, len(targets)


def run_synthetic(n, seed, top_k, n_full):
    camera = rbot_camera()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        objs = {"textured box": textured_box(seed=0), "textured blob": textured_blob(triangles=8000, seed=1),
                "untextured blob": textured_blob(triangles=8000, seed=2, textured=False),
                "untextured box": untextured(textured_box(seed=0))}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, m in objs.items():
            est = gt.PoseEstimator.create(m, camera, gt.PoseEstimator.Params(cache_dir=tmp, progress=False, top_k=top_k,
                                                                             refinement=RefinementParams(n_full=n_full)))
            rend = gt.RaycastRenderer(m)
            rng = np.random.default_rng(seed)
            pts = m.sample_points(1000)
            ok, ok_s, ok_ret, ms = [], [], [], []
            for k in range(n):
                T = random_pose(m, camera, rng)
                r = rend.render(T, camera)
                img = np.where(r.mask[..., None], r.bgr, background(camera.width, camera.height, seed=k))
                ys, xs = np.nonzero(r.mask)
                box = (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
                t0 = time.perf_counter()
                res = est.estimate(np.ascontiguousarray(img), box)
                ms.append((time.perf_counter() - t0) * 1e3)
                ok.append(add(res.pose, T, pts) < 0.1 * m.diameter)
                ok_s.append(adds(res.pose, T, pts) < 0.1 * m.diameter)
                ok_ret.append(add(res.retrieved[0].pose, T, pts) < 0.1 * m.diameter)
            rows.append((name, 100 * np.mean(ok), 100 * np.mean(ok_s), 100 * np.mean(ok_ret), np.mean(ms)))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=None, help="first N dev frames (default: all)")
    ap.add_argument("--max-targets", type=int, default=120, help="random subset of the targets (0: all)")
    ap.add_argument("--objects", default="", help="only these LM-O object ids, e.g. 1,5,6,8 (default: all)")
    ap.add_argument("--methods", default="classical", help="coarse stages to compare in the same run: "
                                                             "classical,dinov2,combined")
    ap.add_argument("--feature-cache", default=None, help="keep the DINOv2 templates in this folder (default: a "
                                                          "temporary one: built and timed in the run)")
    ap.add_argument("--top-k", type=int, default=gt.PoseEstimator.Params.top_k, help="hypotheses retrieved and screened")
    ap.add_argument("--n-full", type=int, default=RefinementParams.n_full, help="of them, refined fully")
    ap.add_argument("--untextured", action="store_true", help="grey LM-O models (the CAD case)")
    ap.add_argument("--no-learned-score", action="store_true", help="skip the DINOv2 re-ranking table (no encoder runs)")
    ap.add_argument("--synthetic", type=int, default=20, help="synthetic scenes per mesh (0: skip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", default=None, help="write each target's result (ok, rotation error, margin, colour, "
                                                 "score, ADD) to this JSON file")
    ap.add_argument("--doc", default=None, help="write the results section into this markdown file")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    real, onboard, n = run_real(args)
    syn = run_synthetic(args.synthetic, args.seed, args.top_k, args.n_full) if args.synthetic else []
    f = lambda x, s=".3f": "-" if x is None or (isinstance(x, float) and np.isnan(x)) else format(x, s)  # noqa: E731
    methods = args.methods.split(",")
    label = (lambda k: f"{k[0]}, {k[1]}") if len(methods) > 1 else (lambda k: k[1])
    t1 = markdown_table(
        ["box", "n", "ADD(-S)<0.1d %", "AR_MSPD", "median rot deg", "ms/estimate", "AR_MSPD retrieval only",
         "AR_MSPD best hypothesis (oracle)", "ranking picks the best hypothesis %",
         f"retrieval within {RETRIEVAL_DEG:g} deg: first / any of top_k %", "ok %",
         f"ok=True but > {OK_DEG:g} deg off (count)", f"ok among those within {OK_DEG:g} deg %"]
        + ([f"PnP hypothesis within {RETRIEVAL_DEG:g} deg: first / any %"] if set(methods) & {"dinov2", "combined"} else []),
        [[label(k), r["n"], f(r["add"], ".1f"), f(r["ar_mspd"]), f(r["rot"], ".1f"), f(r["ms"], ".0f"), f(r["ret_ar"]),
          f(r["oracle_ar"]), f(r["q_best"], ".0f"), f"{r['ret_first']:.0f} / {r['ret_any']:.0f}", f(r["ok"], ".0f"),
          r["false_ok"], f(r["right_ok"], ".0f")]
         + ([f"{f(r['pnp_first'], '.0f')} / {f(r['pnp_any'], '.0f')}"] if set(methods) & {"dinov2", "combined"} else [])
         for k, r in real.items()])
    rows2 = []
    for meth in methods:
        g, j = real[meth, "GT box"], real[meth, "jittered box"]
        rows2 += [[meth, "GT boxes AR_MSPD >= 0.55", f(g["ar_mspd"]), g["ar_mspd"] >= TARGETS_28["gt_ar"]],
                  [meth, "jittered boxes AR_MSPD >= 0.48", f(j["ar_mspd"]), j["ar_mspd"] >= TARGETS_28["jit_ar"]],
                  [meth, "GT boxes ADD(-S)<0.1d >= 30 %", f(g["add"], ".1f"), g["add"] >= TARGETS_28["gt_add"]],
                  [meth, "<= 1500 ms per estimate (2 cores, incl. refinement)", f(max(g["ms"], j["ms"]), ".0f"),
                   max(g["ms"], j["ms"]) <= TARGETS_28["ms"]],
                  [meth, f"no ok=True more than {OK_DEG:g} deg off (both boxes)", g["false_ok"] + j["false_ok"],
                   g["false_ok"] + j["false_ok"] <= TARGETS_28["false_ok"]]]
    t2 = markdown_table(["method", "target (issue 28)", "measured", "met"], rows2
                        + [["-", f"synthetic {name} {SYN_METRIC(name)}<0.1d >= {syn_target(name):g} %", f(v, ".0f"),
                            v >= syn_target(name)]
                           for name, a, a_s, _, _ in syn for v in [a_s if SYN_METRIC(name) == "ADD-S" else a]])
    t_cand = markdown_table(["box: AUROC of each refined hypothesis's score against its success"] + list(CAND_SCORES)
                            + ["result's score"],
                            [[label(k)] + [f(r["cand_auroc"][c]) for c in CAND_SCORES] + [f(r["auroc"])]
                             for k, r in real.items()])
    stages = ("crop_ms", "encoder_ms", "retrieval_ms", "pnp_ms", "screen_ms", "refine_ms")
    tables = [t1, markdown_table(["box: mean ms per stage", "crop + response maps", "DINOv2 encoder (224 px crop)",
                                  "retrieval", "PnP", f"screening {args.top_k}",
                                  f"screening + full refinement of {args.n_full}"],
                                 [[label(k)] + [f(r["stage_ms"][s], ".0f") for s in stages] for k, r in real.items()]),
              t_cand, t2]
    learned = [(k, r) for k, r in real.items() if r["learned"]]
    if learned:
        ws = list(learned[0][1]["learned"])
        tables.append(markdown_table(
            ["box: pick among the best %d refined by q" % SCORE_TOP]
            + [("q alone" if w == 0 else "learned score alone" if w == "alone" else f"q + {w:g} x learned score")
               + ": AR_MSPD / ADD(-S) %" for w in ws],
            [[label(k)] + [f"{f(r['learned'][w][0])} / {f(r['learned'][w][1], '.1f')}" for w in ws] for k, r in learned]))
    if syn:
        tables.append(markdown_table(["synthetic mesh (over photos, GT box)", "ADD<0.1d %", "ADD-S<0.1d %",
                                      "retrieval only (ADD) %", "ms/estimate"],
                                     [[a, f(b, ".0f"), f(c, ".0f"), f(d, ".0f"), f(e, ".0f")] for a, b, c, d, e in syn]))
    ob_txt = "; ".join(f"{meth}: built {np.mean([v[0] for (mm, _), v in onboard.items() if mm == meth]):.1f} s, "
                       f"from the cache {np.mean([v[1] for (mm, _), v in onboard.items() if mm == meth]):.2f} s"
                       for meth in methods)
    notes = [f"LM-O scene 000002 dev split (im_id < 600), {n} targets with visible fraction >= 0.3"
             f"{' of objects ' + args.objects if args.objects else ''}"
             f"{' (random subset, seed %d)' % args.seed if args.max_targets else ''};"
             f" {'grey (untextured) models' if args.untextured else 'vertex-coloured models'}; top_k {args.top_k}, n_full {args.n_full}",
             f"onboarding per object (mean): {ob_txt}"
             + ("; the DINOv2 templates' build time is the one stored with them (--feature-cache)" if args.feature_cache else ""),
             "success = ADD(-S) < 0.1 d; AUROC of res.score against it; 'q picks the best hypothesis': the "
             "refined hypothesis ranked first (q + the colour term, PoseEstimator.order) is also the one with the lowest MSPD",
             "screening only: the best by q of the top_k retrieved after the cheap refinement (joint fit, no "
             "registrations); final: ranked by PoseEstimator.order after the n_full best screened (if any) are "
             "refined fully from their retrieved poses",
             f"retrieval within {RETRIEVAL_DEG:g} deg: the first / any of the top_k retrieved templates' rotation is "
             f"that close to the ground truth's (the least over the object's symmetries; classical templates ~16 deg "
             f"apart, DINOv2 templates 24 views x 6 in-plane, ~40 / 60 deg apart: their rotation in the query crop); "
             f"PnP hypothesis: the first by inliers x similarity / any of the PnP poses",
             f"learned score: mean cosine of DINOv2 block-8 tokens of the render at the pose and of the photo "
             f"inside the silhouette (224 px box crop), re-ranking the best {SCORE_TOP} refined hypotheses by q",
             f"synthetic: {args.synthetic} random poses per mesh over real photos, rbot camera"]
    head = HEADING + (", classical and DINOv2 (issue 19)" if set(methods) & {"dinov2", "combined"} else "")
    publish(args.doc, head + (", untextured LM-O models" if args.untextured else ""), notes, tables)


if __name__ == "__main__":
    main()
