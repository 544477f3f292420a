"""Pictures of refinement and pose-from-a-box on real photographs (LM-O scene 000002, dev split).

For ``--n`` targets (visible fraction >= 0.3; a random one of each object in turn) each tile is the photo cropped
around the object, with the outlines of the ground truth (orange), the start (red) and the result
(green when ``ok``, yellow when not), and a label with the result's ADD(-S) in object diameters
(success: < 0.1 d):

- ``refine`` row: the ground-truth pose turned by ``--deg`` degrees and moved by as many mm, then
  ``JointRefiner`` defaults (benchmarks/refine_real.py measures the same protocol on every target);
- ``estimate`` row: ``PoseEstimator`` defaults from the object's visible ground-truth box, no start
  pose (benchmarks/estimate_real.py measures it).

    python benchmarks/sheet_real.py                          # writes docs/real_photos.jpg
    python benchmarks/sheet_real.py --doc docs/BENCHMARKS.md  # and its section there
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
from common import ROOT, publish  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402
from gotrack_cv.core.metrics import add, adds  # noqa: E402

HEADING = "Real photographs, in pictures (benchmarks/sheet_real.py)"
GT_COLOR, START_COLOR, OK_COLOR, NOT_OK_COLOR = (0, 140, 255), (0, 0, 255), (0, 200, 0), (0, 230, 230)


def tile(photo, box, outlines, label, size=200):
    """The photo cropped to a square around ``box`` (x, y, w, h; 1.6 x its larger side) with the
    outlines [(mask, colour, thickness)] drawn in, resized to ``size``, ``label`` along the bottom."""
    img = photo.copy()
    for mask, color, thick in outlines:
        img = gt.viz.draw_contour(img, mask, color, thick)
    x, y, w, h = box
    s = int(1.6 * max(w, h)) // 2
    cx, cy = int(x + w / 2), int(y + h / 2)
    pad = cv2.copyMakeBorder(img, s, s, s, s, cv2.BORDER_CONSTANT)
    crop = cv2.resize(pad[cy:cy + 2 * s, cx:cx + 2 * s], (size, size), interpolation=cv2.INTER_AREA)
    cv2.rectangle(crop, (0, size - 18), (size, size), (0, 0, 0), -1)
    cv2.putText(crop, label, (3, size - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return crop


def label(obj_id, model, pose, pose_gt):
    """'obj N: ADD(-S) x.xx d' (ADD-S for the symmetric eggbox and glue), and 'ok' for < 0.1 d."""
    metric = adds if obj_id in real_data.LMO_SYMMETRIC else add
    e = metric(pose, pose_gt, model.sample_points(500)) / model.diameter
    return f"obj {obj_id}: ADD{'-S' if metric is adds else ''} {e:.2f} d" + (" (success)" if e < 0.1 else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=8, help="targets (tiles per row)")
    ap.add_argument("--deg", type=float, default=15.0, help="start perturbation of the refine row, deg (= mm)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="docs/real_photos.jpg", help="image path (.jpg or .png), relative to the repository")
    ap.add_argument("--doc", default=None, help="write the results section into this markdown file")
    args = ap.parse_args(argv)

    camera, models = real_data.lmo_camera(), real_data.lmo_models()
    targets = real_data.lmo_targets(min_visib=0.3, max_frames=None, split="dev")
    rng = np.random.default_rng(args.seed)
    by_obj = {}
    for t in targets:
        by_obj.setdefault(t.obj_id, []).append(t)
    # one target per object in turn (objects in id order, a random target of each)
    objs = sorted(by_obj)
    pick = [by_obj[o][rng.integers(len(by_obj[o]))] for o in (objs * args.n)[:args.n]]
    refiners, estimators, renderers = {}, {}, {}
    rows = {"refine": [], "estimate": []}
    for k, t in enumerate(tqdm(pick, desc="targets", unit="target")):
        m = models[t.obj_id]
        if t.obj_id not in refiners:
            refiners[t.obj_id] = gt.JointRefiner.create(m, camera)
            estimators[t.obj_id] = gt.PoseEstimator.create(m, camera, gt.PoseEstimator.Params(progress=False))
            renderers[t.obj_id] = gt.RaycastRenderer(m)
        photo = real_data.lmo_image(t.im_id)
        mask_of = lambda T: gt.viz.render_mask(renderers[t.obj_id], camera, T)  # noqa: E731
        gt_out = (mask_of(t.pose_gt), GT_COLOR, 1)
        start = perturb_pose(t.pose_gt, np.random.default_rng([args.seed, k]), args.deg, args.deg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = refiners[t.obj_id].refine(photo, start)
            est = estimators[t.obj_id].estimate(photo, t.box)
        done = OK_COLOR if res.ok else NOT_OK_COLOR
        rows["refine"].append(tile(photo, t.box, [gt_out, (mask_of(start), START_COLOR, 1), (mask_of(res.pose), done, 2)],
                                   label(t.obj_id, m, res.pose, t.pose_gt)))
        done = OK_COLOR if est.ok else NOT_OK_COLOR
        rows["estimate"].append(tile(photo, t.box, [gt_out, (mask_of(est.pose), done, 2)],
                                     label(t.obj_id, m, est.pose, t.pose_gt)))
    sheet = np.vstack([np.hstack(rows["refine"]), np.hstack(rows["estimate"])])
    out = ROOT / args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet, [cv2.IMWRITE_JPEG_QUALITY, 85, cv2.IMWRITE_PNG_COMPRESSION, 9])
    rel = Path(args.out).name if Path(args.out).parent == Path("docs") else args.out
    notes = [f"LM-O scene 000002 dev split (im_id < 600), {len(pick)} targets with visible fraction >= 0.3 "
             f"(a random one of each object, seed {args.seed}): [{args.out}]({rel})",
             f"top row: `JointRefiner` defaults from the ground truth turned by {args.deg:g} deg and moved by "
             f"{args.deg:g} mm; bottom row: `PoseEstimator` defaults from the visible ground-truth box",
             "outlines: ground truth orange (thin), start red (thin), result green when `ok`, yellow when not; "
             "labels: the result's ADD(-S) in object diameters d (success < 0.1 d)"]
    publish(args.doc, HEADING, notes, [])
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
