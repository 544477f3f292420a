"""What limits the refiner on real photographs: the measurements behind issue 9's missed targets.

LM-O test scene 000002, development split (im_id < 600), every ``--step``-th visible object
(visible fraction >= 0.1) of the first ``--frames`` photos, ground truth perturbed by exactly
d deg / d mm (the start poses of ``refine_real.py``).  ``JointRefiner`` defaults.  Three measurements:

1. **Basin**: the joint fit alone (``JointFit.run``, no do-no-harm) from each start, its region
   colour statistics learned at the start pose (what the refiner does) and at the ground truth
   (an oracle no method has): ADD(-S) < 0.1 d.  The oracle shows how far right statistics alone
   would carry the fit.
2. **Score cues**: AUROC for success (ADD(-S) < 0.1 d) of the refined pose's q and of other
   agreement measures at the same pose: the region score (colour statistics learned at the start),
   the interior edge score, and the ranking score's (gotrack_cv.pose.hypotheses.RankScore) chamfer
   (mean exp(-d^2 / 2 sigma^2) over the rendered silhouette's contour pixels, d = distance to the
   nearest Canny edge of the photo, sigma 2 px: it does not saturate as q does), its colour
   separation with statistics learned away from the contour, and the ranking score itself.
3. **Why ok is False**: the refiner's reasons (no improvement over the start pose / q below
   ``min_score``), split by whether the returned pose is a success.  The issue requires
   ``ok=False`` when no iteration beats the start, so where the start already is a success and
   q does not rise, ``ok`` and success disagree by construction.

    python benchmarks/refine_limits.py --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import collections
import sys
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from refine_real import auroc, untextured  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402
from gotrack_cv.core.metrics import add, adds  # noqa: E402

HEADING = "What limits the refiner on real photographs (benchmarks/refine_limits.py)"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=50, help="first N dev photos")
    ap.add_argument("--step", type=int, default=3, help="every N-th target")
    ap.add_argument("--levels", default="5,15,30", help="start errors, deg (and mm)")
    ap.add_argument("--untextured", action="store_true", help="grey LM-O models (the CAD case)")
    ap.add_argument("--doc", default=None, help="write the results section into this markdown file")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    targets = list(enumerate(real_data.lmo_targets(0.1, args.frames, "dev")))[::args.step]
    models, camera = real_data.lmo_models(), real_data.lmo_camera()
    if args.untextured:
        models = {k: untextured(m) for k, m in models.items()}
    refiners = {k: gt.JointRefiner.create(m, camera) for k, m in models.items()}
    levels = [int(x) for x in args.levels.split(",")]
    images, rows = {}, []
    for d in levels:
        for i, t in tqdm(targets, desc=f"{d} deg", file=sys.stderr):
            if t.im_id not in images:
                images[t.im_id] = real_data.lmo_image(t.im_id)
            img, m, ref = images[t.im_id], models[t.obj_id], refiners[t.obj_id]
            pts = m.sample_points(1000)
            metric = adds if t.obj_id in real_data.LMO_SYMMETRIC else add
            success = lambda P: bool(metric(P, t.pose_gt, pts) < 0.1 * m.diameter)  # noqa: E731
            T0 = perturb_pose(t.pose_gt, np.random.default_rng([0, d, i]), d, float(d))  # refine_real.py's starts
            res = ref.refine(img, T0)
            j = ref.joint                                 # its statistics: learned at T0 by refine()
            row = dict(deg=d, start=success(T0), final=success(res.pose), ok=res.ok, reason=res.reason,
                       q=j.contour_agreement(res.pose), interior=j.edges.interior_score(j.frame, res.pose) or 0.0,
                       **{k: res.features[k] for k in ("region", "chamfer", "separation")}, rank=res.score,
                       fit=success(j.run(T0)))
            frame = j.start(img, T0)
            j.region.start(frame, t.pose_gt)              # the oracle: only the colour statistics change
            row["fit_oracle"] = success(j.run(T0))
            rows.append(row)
    pct = lambda v: f"{100 * np.mean(v):.1f}"  # noqa: E731
    fa = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    t_basin, t_cues, t_ok = [], [], []
    for d in levels:
        rs = [r for r in rows if r["deg"] == d]
        y = [r["final"] for r in rs]
        t_basin.append([f"{d}", len(rs), pct([r["start"] for r in rs]), pct([r["fit"] for r in rs]),
                        pct([r["fit_oracle"] for r in rs]), pct(y)])
        t_cues.append([f"{d}", pct(y)] + [fa(auroc([r[k] for r in rs], y))
                                          for k in ("q", "region", "interior", "chamfer", "separation", "rank")])
        c = collections.Counter(("ok" if r["ok"] else "no improvement" if "no improvement" in r["reason"]
                                 else "below min_score", r["final"]) for r in rs)
        agree = np.mean([r["ok"] == r["final"] for r in rs])
        t_ok.append([f"{d}"] + [f"{100 * c[(k, s)] / len(rs):.1f}" for k in ("ok", "no improvement", "below min_score")
                                  for s in (True, False)] + [f"{100 * agree:.1f}"])
    tables = [
        markdown_table(["start deg / mm", "targets", "start ADD(-S)<0.1d %", "fit, statistics at the start %",
                        "fit, statistics at the ground truth (oracle) %", "JointRefiner defaults %"], t_basin),
        markdown_table(["start deg / mm", "success %", "AUROC q (contour agreement)", "AUROC region score",
                        "AUROC interior edge score", "AUROC chamfer score", "AUROC separation (away statistics)",
                        "AUROC ranking score (the refiner's)"], t_cues),
        markdown_table(["start deg / mm", "ok, success %", "ok, failure %", "no improvement, success %",
                        "no improvement, failure %", "below min_score, success %", "below min_score, failure %",
                        "ok = success %"], t_ok)]
    notes = [f"LM-O scene 000002 dev split (im_id < 600), every {args.step}th target with visible fraction >= 0.1 "
             f"of the first {args.frames} photos; {'grey' if args.untextured else 'vertex-coloured'} models; "
             "success = ADD(-S) < 0.1 d (ADD-S for eggbox 10 and glue 11)",
             "fit: JointFit.run alone from the start (no do-no-harm); oracle: its region statistics learned at "
             "the ground truth instead of the start pose",
             "cue AUROCs at the refined pose; the region score uses the statistics learned at the start pose"]
    publish(args.doc, HEADING, notes, tables)


if __name__ == "__main__":
    main()
