"""Flow backends and matchers on a rendered crop pair with known motion (accuracy and speed).

    python benchmarks/flow_match.py --doc docs/BENCHMARKS.md

Flow: the textured box over a photo, rendered at two poses ~2 deg / 1% of the diameter apart and
warped into one 160 px virtual crop (the tracker's setting); ground-truth flow comes from the
first frame's depth.  Reports median / 90th-percentile end-point error (px) on object pixels
and median ms.  Matchers: one template -> crop call at 224 px from a 5 deg perturbation, median
ms and the median error of their matches against the true crop positions of the template's
surface points (for silhouette matches, which slide along the surface, this is not their error).
Held-out renders (issue 32): ``--pairs`` training-like pairs (gotrack_cv.data.pairs: generated
meshes and a seed the decoder never saw, the full photo gap, 0-35 deg start errors) at 224 px: the
median over pairs of each matcher's median match error on visible template pixels, and of the
GoTrack decoder's own dense flow error (rows that need the DINOv2 model are left out without it).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import gotrack_cv as g
from gotrack_cv.data.meshes import textured_box
from gotrack_cv.data.synthetic import make_sequence, rbot_camera
from gotrack_cv.core.geometry import invert, perturb_pose, transform_points
from gotrack_cv.data.pairs import PairGenerator, photo_gap_params, training_objects
from gotrack_cv.learned import dinov2
from gotrack_cv.pose.register import lift

from common import markdown_table, publish

HEADING = "Flow backends and matchers (benchmarks/flow_match.py)"
FLOWS = [("dis (default: ultrafast, finest scale 0)", "dis", {}), ("dis_ultrafast (preset)", "dis_ultrafast", {}),
         ("dis_medium (preset)", "dis_medium", {}), ("rlof", "rlof", {})]
MATCHERS = ["flow", "contour", "shading", "xfeat", "xfeat+flow"] + (["gotrack"] if dinov2.model_path().is_file() else [])
HELD_OUT_SEED = 1000  # meshes and pairs of this seed: the decoder was trained on seed 0
EPE_TARGET = 4.0  # px, issue 32: flow error on held-out renders


def held_out(n_pairs: int, decoders=(), gap: str = "v1") -> list:
    """Rows (what, pairs, median of per-pair median errors px, same for starts > 15 deg) on held-out
    pairs; ``decoders`` (name, path) add the hybrid and the decoder alone with that file; ``gap``
    "photo": the pairs carry the stronger photo gap of the issue-32 recipe."""
    params = photo_gap_params() if gap == "photo" else None
    gen = PairGenerator(training_objects(8, seed=HELD_OUT_SEED), params, seed=HELD_OUT_SEED)
    names = [m for m in ("flow", "gotrack") if m in MATCHERS]
    matchers = {m: g.create_matcher(m) for m in names}
    if "gotrack" in names:
        matchers.update({f"gotrack@{n}": g.create_matcher("gotrack", model=path) for n, path in decoders})
    errs = {m: [] for m in matchers}
    errs.update({f"decoder alone{m[7:]} (dense)": [] for m in matchers if m.startswith("gotrack")})
    rot = []
    for i in range(n_pairs):
        p = gen.pair(i)
        tmpl = g.Template(p.template, p.template_depth, p.template_mask, g.Camera(p.K, *p.crop.shape[1::-1]), p.pose0)
        rot.append(p.rot_deg)
        for m, matcher in matchers.items():
            got = matcher.match(tmpl, p.crop)
            xi, yi = np.round(got.template_xy).astype(int).T
            vis = p.visible[yi, xi]
            e = np.linalg.norm(got.crop_xy - got.template_xy - p.flow[yi, xi], axis=1)[vis]
            errs[m].append(np.median(e) if len(e) else np.nan)
            if m.startswith("gotrack"):
                pred, _ = matcher.predict(tmpl, p.crop)
                errs[f"decoder alone{m[7:]} (dense)"].append(np.median(np.linalg.norm(pred.flow - p.flow, axis=2)[p.visible]))
    big = np.array(rot) > 15
    return [[k, len(v), f"{np.nanmedian(v):.2f}", f"{np.nanmedian(np.array(v)[big]):.2f}"] for k, v in errs.items()]


def timed(fn, repeats):
    out = fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return out, float(np.median(ts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--pairs", type=int, default=30, help="held-out render pairs (0: skip that table)")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    ap.add_argument("--decoder", action="append", default=[], metavar="NAME=PATH",
                    help="held-out table: also the gotrack matcher / decoder alone with this decoder file")
    ap.add_argument("--gap", choices=("v1", "photo"), default="v1",
                    help="held-out pairs' appearance: v1 (the shipped decoder's training gap) or photo (issue 32's)")
    ap.add_argument("--held-out-only", action="store_true", help="only the held-out table, printed")
    args = ap.parse_args()
    decoders = [tuple(d.split("=", 1)) for d in args.decoder]
    if args.held_out_only:
        rows = held_out(args.pairs, decoders, args.gap)
        print(markdown_table(["held-out pairs (" + args.gap + ")", "pairs", "median px", "starts > 15 deg"], rows))
        return
    model, cam = textured_box(), rbot_camera()
    f0, f1 = list(make_sequence(model, cam, n_frames=2, seed=7))
    V = g.make_crop(model, f0.pose, cam, 160)
    a, b = V.warp(f0.bgr), V.warp(f1.bgr)
    r = g.RaycastRenderer(model).render(V.pose_to_crop(f0.pose), V.camera)
    v, u = np.nonzero(r.mask & (g.core.camera.as_gray(a) > 0))
    X = transform_points(invert(V.pose_to_crop(f0.pose)), V.camera.backproject(np.c_[u, v], r.depth[v, u]))
    gt = V.camera.project(transform_points(V.pose_to_crop(f1.pose), X)) - np.c_[u, v]
    rows = []
    for label, name, kw in FLOWS:
        backend = g.create_flow(name, **kw)
        fl, ms = timed(lambda: backend.calc(a, b), args.repeats if name.startswith("dis") else 3)
        epe = np.linalg.norm(fl[v, u] - gt, axis=1)
        rows.append([label, f"{np.median(epe):.2f}", f"{np.percentile(epe, 90):.2f}", f"{ms:.2f}"])
    motion = np.median(np.linalg.norm(gt, axis=1))
    flow_table = markdown_table(["flow (160 px crop)", "median EPE px", "p90 EPE px", "median ms"], rows)

    rng = np.random.default_rng(0)
    P = perturb_pose(f0.pose, rng, 5.0, 3.0)
    C = g.make_crop(model, P, cam, 224)
    Tc = C.pose_to_crop(P)
    t = g.RaycastRenderer(model).render(Tc, C.camera)
    tmpl = g.Template(t.bgr, t.depth, t.mask, C.camera, Tc)
    crop = C.warp(f0.bgr)
    rows = []
    for name in MATCHERS:
        matcher = g.create_matcher(name)
        m, ms = timed(lambda: matcher.match(tmpl, crop), 5)
        err = "-"
        if len(m):
            Xm = lift(m, tmpl)
            ok = np.isfinite(Xm).all(1)
            true = C.camera.project(transform_points(C.pose_to_crop(f0.pose), Xm[ok]))
            err = f"{np.median(np.linalg.norm(true - m.crop_xy[ok], axis=1)):.2f}"
        rows.append([name, len(m), err, f"{ms:.1f}"])
    match_table = markdown_table(["matcher (224 px, 5 deg / 3 mm off)", "matches", "median error px", "median ms"], rows)
    notes = [f"Median true motion in the flow pair: {motion:.2f} px."]
    if args.pairs:  # the page keeps two tables: held-out renders as a note
        rows = held_out(args.pairs, decoders, args.gap)
        notes.append(f"Held-out renders ({rows[0][1]} pairs, seed {HELD_OUT_SEED}, {args.gap} gap; issue 32: <= {EPE_TARGET:g} px): median "
                     "match error " + ", ".join(f"{r[0]} {r[2]}" for r in rows) + " px (starts > 15 deg: "
                     + " / ".join(r[3] for r in rows) + ").")
    publish(args.doc, HEADING, notes, [flow_table, match_table])


if __name__ == "__main__":
    main()
