"""Pose refinement on synthetic images: objects rendered over real photos.

``--data gap`` (the main benchmark): test images drawn differently from the templates
(:mod:`gotrack_cv.data.domain_gap`: Phong + coloured light, albedo jitter, white balance,
look-alike clutter, blur, noise).  ``--data plain``: drawn like the templates (Lambert), a sanity
check only - it flatters appearance matchers.

For each object x perturbation level, the same perturbed poses go to every method: no refinement
(pose0 itself), each gotrack_cv refiner in ``--refiners`` (joint: ``JointRefiner``, pnp:
``GoTrackRefiner``) with each matcher in
``--matchers``, and ``cv2.rapid.Rapid`` used as a refiner.  Prints a markdown table (ADD / ADD-S <
0.1 d recall, median errors, ok-rate, timings), a speed line (one 224 px registration on the
50k-triangle mesh) and the issue's targets.

    python benchmarks/refine_synthetic.py --quick
    python benchmarks/refine_synthetic.py --samples 10 --doc docs/BENCHMARKS.md
    python benchmarks/refine_synthetic.py --data plain --samples 30 --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, provenance, write_section  # noqa: E402
from peers import RAPID_SCHEDULE, NoRefinement, RapidRefiner  # noqa: E402
from gotrack_cv.data import domain_gap, meshes, synthetic  # noqa: E402
from gotrack_cv.core.geometry import (perturb_pose, rotation_error_deg,  # noqa: E402
                                 translation_error)
from gotrack_cv.core.metrics import add, adds  # noqa: E402

HEADING = "Refinement (benchmarks/refine_synthetic.py)"
GAP_HEADING = "Refinement across a domain gap (benchmarks/refine_synthetic.py --data gap)"
LEVELS = (5, 15, 30)                 # degrees, and mm for a 150 mm object
REF_DIAMETER = 150.0                 # translation = level mm * diameter / REF_DIAMETER
RECALL_TARGETS = {5: 99.0, 15: 95.0, 30: 75.0}   # ADD < 0.1 d recall, textured objects
SPEED_TARGET_MS = 15.0               # one iteration, 224 px crop, 50k-triangle mesh
def objects():
    """name -> (model, textured?); sizes in mm."""
    return {"box 100x70x50": (meshes.textured_box(), True),
            "blob 50k tris": (meshes.textured_blob(triangles=50000), True),
            "blob untextured": (meshes.textured_blob(textured=False), False)}


def summarize(res, model, frames, points, ours):
    d = model.diameter
    e_add = np.array([add(r.pose, f.pose, points) for r, f in zip(res, frames)])
    e_adds = np.array([adds(r.pose, f.pose, points) for r, f in zip(res, frames)])
    success = e_add < 0.1 * d
    ok = np.array([r.ok for r in res])
    iters = sum(r.iterations for r in res)
    per_iter = {k: sum(r.timings.get(k, 0.0) for r in res) / max(iters, 1) for k in ("render", "match", "pnp", "total")}
    return dict(add_recall=100 * success.mean(), adds_recall=100 * (e_adds < 0.1 * d).mean(),
                rot_med=float(np.median([rotation_error_deg(r.pose, f.pose) for r, f in zip(res, frames)])),
                trans_med=float(np.median([translation_error(r.pose, f.pose) for r, f in zip(res, frames)])),
                ok_rate=100 * ok.mean() if ours else None, ok_agree=100 * (ok == success).mean() if ours else None,
                ms_refine=float(np.mean([r.timings["total"] for r in res])), ms_iter=per_iter["total"] if iters else None,
                split=[per_iter[k] for k in ("render", "match", "pnp")] if ours else None,
                iterations=iters / len(res))


#: --refiners name -> refiner class (each called with its own Params(matcher=..., seed=...))
REFINERS = {"joint": gt.JointRefiner, "pnp": gt.GoTrackRefiner}


def speed(model, camera, frames, matcher, n):
    """Median ms per stage of one 224 px iteration (no hypotheses) from a 5 deg error."""
    ref = gt.GoTrackRefiner.create(model, camera, gt.GoTrackRefiner.Params(
        matcher=matcher, crop_size=224, iterations=1, hypotheses_deg=0))
    rng = np.random.default_rng(1)
    ref.refine(frames[0].bgr, frames[0].pose)  # warm-up
    tms = [ref.refine(f.bgr, perturb_pose(f.pose, rng, 5, 5 * model.diameter / REF_DIAMETER)).timings
           for f in (frames * n)[:n]]
    return {k: float(np.median([t[k] for t in tms])) for k in ("crop", "render", "match", "pnp", "total")}


def fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=30, help="frames per object (each is tried at every level)")
    ap.add_argument("--matchers", default="flow", help=f"comma list of {gt.available_matchers()}")
    ap.add_argument("--refiners", default="joint,pnp", help=f"comma list of {list(REFINERS)}")
    ap.add_argument("--data", default="gap", choices=("gap", "plain"),
                    help="gap: test images drawn differently from the templates (main); plain: drawn alike")
    ap.add_argument("--slow-samples", type=int, help="frames for the matchers after the first one (slower)")
    ap.add_argument("--speed-samples", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="3 samples, smoke test")
    ap.add_argument("--json", help="write all numbers to this file")
    ap.add_argument("--doc", help=f"replace the '## {GAP_HEADING}' (--data gap) or '## {HEADING}' section of this file")
    args = ap.parse_args()
    if args.quick:
        args.samples, args.speed_samples, args.slow_samples = 3, 3, None
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # decimation warns on stdout (UVs dropped)
    matchers = [m.strip() for m in args.matchers.split(",") if m.strip()]
    camera = synthetic.rbot_camera()
    objs = objects()
    refiner_methods = [r.strip() for r in args.refiners.split(",") if r.strip()]
    ours = [(r, m) for r in refiner_methods for m in matchers]
    methods = ["no refinement"] + [f"ours ({r}, {m})" for r, m in ours] + ["cv2.rapid"]
    slow = min(args.slow_samples or args.samples, args.samples)
    n_frames = {m: slow if m in methods[2:-1] else args.samples for m in methods}
    bar = tqdm(total=len(objs) * len(LEVELS) * sum(n_frames.values()), desc="refine", unit="pose")
    rows, speeds = [], {}
    t_start = time.perf_counter()
    for k, (name, (model, textured)) in enumerate(objs.items()):
        if args.data == "gap":
            others = [m for n, (m, _) in objs.items() if n != name][:1]
            frames = list(domain_gap.make_gap_samples(model, camera, args.samples, args.seed + k, others=others))
        else:
            frames = list(synthetic.make_refinement_samples(model, camera, args.samples, args.seed + k))
        points = model.sample_points(1000)
        refiners = dict(zip(methods, [NoRefinement()] + [REFINERS[r].create(model, camera, REFINERS[r].Params(
            matcher=m, seed=args.seed)) for r, m in ours] + [RapidRefiner(model, camera)]))
        for ref in refiners.values():  # warm-up (one-off model preprocessing is not a refinement's cost)
            ref.refine(frames[0].bgr, frames[0].pose)
        for j, level in enumerate(LEVELS):
            rng = np.random.default_rng([args.seed, k, j])
            trans = level * model.diameter / REF_DIAMETER
            pose0s = [perturb_pose(f.pose, rng, level, trans, exact=True) for f in frames]
            for method, ref in refiners.items():
                n = n_frames[method]
                res = []
                for f, p0 in zip(frames[:n], pose0s[:n]):
                    res.append(ref.refine(f.bgr, p0))
                    bar.update()
                s = summarize(res, model, frames[:n], points, method.startswith("ours"))
                rows.append(dict(object=name, textured=textured, level=level, trans_mm=trans, method=method, n=n, **s))
        if name.startswith("blob 50k"):
            speeds = {m: speed(model, camera, frames, m, args.speed_samples) for m in matchers}
    bar.close()
    wall = time.perf_counter() - t_start
    prov = provenance()

    table = markdown_table(
        ["object", "error", "method", "n", "ADD<0.1d %", "ADD-S<0.1d %", "med rot deg", "med trans mm", "ok %",
         "ok=success %", "ms/refine", "iters", "ms/iter", "render/match/PnP ms/iter"],
        [[r["object"], f"{r['level']} deg / {r['trans_mm']:.1f} mm", r["method"], r["n"], fmt(r["add_recall"]),
          fmt(r["adds_recall"]), fmt(r["rot_med"], ".2f"), fmt(r["trans_med"], ".2f"), fmt(r["ok_rate"], ".0f"),
          fmt(r["ok_agree"], ".0f"), fmt(r["ms_refine"], ".0f"), fmt(r["iterations"]), fmt(r["ms_iter"]),
          "/".join(fmt(x) for x in r["split"]) if r["split"] else "-"] for r in rows])
    speed_table = markdown_table(
        ["matcher", "crop", "render", "match", "PnP", "total ms/iter", f"target <= {SPEED_TARGET_MS:g}", "met"],
        [[m, *(fmt(t[k]) for k in ("crop", "render", "match", "pnp", "total")), f"{SPEED_TARGET_MS:g}",
          "yes" if t["total"] <= SPEED_TARGET_MS else "no"] for m, t in speeds.items()])
    target_rows = []
    for m in methods[1:-1]:
        for level in LEVELS:
            got = {r["object"]: r["add_recall"] for r in rows if r["method"] == m and r["level"] == level and r["textured"]}
            target_rows.append([m, f"{level} deg", *(fmt(v) for v in got.values()), f">= {RECALL_TARGETS[level]:g}",
                                "yes" if min(got.values()) >= RECALL_TARGETS[level] else "no"])
    textured_names = [n for n, (_, tex) in objs.items() if tex]
    target_table = markdown_table(["method", "error", *(f"{n} ADD %" for n in textured_names), "target", "met"],
                                  target_rows)
    body = "\n".join([
        f"- Command: `{prov['command']}`",
        f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`; wall {wall / 60:.1f} min.",
        f"- Data: {args.samples} frames per object (n: those used per cell) from "
        + ("`domain_gap.make_gap_samples` (drawn differently from the templates: Blinn-Phong with specular "
           "highlights and coloured light, albedo hue/saturation/gain jitter, white-balance shift, clutter = renders "
           "of this and another mesh and photo crops, blur 0.8 px, noise 4; "
           if args.data == "gap" else "`make_refinement_samples` (drawn like the templates: Lambert; sanity check; ")
        + "RBOT camera 640x512, object "
        "spanning ~30% of the image width, random real photo background and light); every frame is perturbed "
        "once per level by exactly the stated rotation (random axis, about the object origin) and translation "
        f"(random direction). Translation = level mm x diameter / {REF_DIAMETER:g} mm (diameters: "
        + ", ".join(f"{n} {m.diameter:.0f} mm" for n, (m, _) in objs.items()) + ").",
        "- Ours: joint = `JointRefiner` defaults (region + edge fit, 2 registrations, point refit; "
        "docs/METHOD.md, section Refinement on real photographs); pnp = `GoTrackRefiner` defaults (224 px crop, 5 iterations, hypotheses "
        "at 20 deg when not ok); both return the start pose when not ok. "
        "ok=success: share of samples where `ok` equals ADD < 0.1 d. iters counts hypothesis iterations too.",
        "- Timings are wall-clock and grow with the machine's load (other jobs share the cores; see the load "
        "average above).",
        f"- cv2.rapid: decimated mesh (<= 2k triangles), schedule (search lines, radius px, calls) = "
        f"{list(RAPID_SCHEDULE)}, each call with 1 LM iteration.",
        "", table, "",
        f"Speed: one iteration at a 224 px crop, 50k-triangle blob, median of {args.speed_samples} from 5 deg "
        "(ms per stage; stage medians need not add up to the total):", "", speed_table, "",
        "Recall targets (ADD < 0.1 d on the textured objects over real photos):", "", target_table])
    print(body)
    if args.doc:
        write_section(args.doc, GAP_HEADING if args.data == "gap" else HEADING, body)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(provenance=prov, samples=args.samples, wall_s=wall,
                                                   rapid_schedule=RAPID_SCHEDULE, rows=rows, speed=speeds), indent=1))


if __name__ == "__main__":
    main()
