"""Picture of the DINOv2 coarse stage on real LM-O photos (docs/dinov2_matches.jpg): per target, the
query crop, the five best retrieved templates, and the PnP inlier matches of the best hypothesis
between the crop and its template (lines), with the rotation errors to the ground truth.

    python benchmarks/sheet_dinov2.py --out docs/dinov2_matches.jpg --feature-cache /tmp/dino/cache
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import real_data  # noqa: E402
from refine_real import symmetries  # noqa: E402

from gotrack_cv.core.camera import Camera  # noqa: E402
from gotrack_cv.core.geometry import rotation_error_deg  # noqa: E402
from gotrack_cv.core.render import RaycastRenderer  # noqa: E402
from gotrack_cv.pose.foundpose import FeatureEstimator, FeatureParams  # noqa: E402


def template_image(renderer, est, k: int) -> np.ndarray:
    n = est.params.crop_px
    return renderer.render(est.templates.poses[k], Camera(est.templates.Ks[k], n, n)).bgr


def row(t, img, est, renderer) -> np.ndarray:
    st = est.hypotheses(img, t.box, {})
    sym = symmetries(t.obj_id, est.model)
    n = est.params.crop_px
    Tg = st.crop.pose_to_crop(t.pose_gt)
    top = np.argsort(-st.scores)[:5]
    thumbs = []
    for j in top:
        im = cv2.resize(template_image(renderer, est, int(j)), (n // 2, n // 2))
        e = min(rotation_error_deg(est.templates.poses[j], Tg @ S) for S in sym)
        cv2.putText(im, f"{e:.0f} deg", (3, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1, cv2.LINE_AA)
        thumbs.append(im)
    grid = np.vstack([np.hstack(thumbs[:3]), np.hstack(thumbs[3:] + [np.zeros_like(thumbs[0])])])
    h = next((h for h in st.hypotheses if h.pose is not None), None)
    tpl = template_image(renderer, est, h.template) if h else np.zeros((n, n, 3), np.uint8)
    pair = np.hstack([st.crop_img, tpl])
    if h is not None:
        rng = np.random.default_rng(0)
        for qx, qy, tx, ty in h.matches:
            c = tuple(int(v) for v in rng.integers(80, 256, 3))
            cv2.line(pair, (int(qx), int(qy)), (int(tx) + n, int(ty)), c, 1, cv2.LINE_AA)
            cv2.circle(pair, (int(qx), int(qy)), 2, c, -1)
        e = min(rotation_error_deg(h.pose, t.pose_gt @ S) for S in sym)
        label = f"obj {t.obj_id}: best PnP {h.inliers} inliers, {e:.0f} deg"
    else:
        label = f"obj {t.obj_id}: no PnP pose"
    cv2.putText(pair, label, (4, n - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
    return np.hstack([pair, cv2.resize(grid, (int(grid.shape[1] * n / grid.shape[0]), n))])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="docs/dinov2_matches.jpg")
    ap.add_argument("--objects", default="5,8,1", help="one target of each (the first dev target, visible >= 0.8)")
    ap.add_argument("--feature-cache", default=None)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    models, camera = real_data.lmo_models(), real_data.lmo_camera()
    targets = real_data.lmo_targets(min_visib=0.8, max_frames=None, split="dev")
    rows = []
    for oid in (int(o) for o in args.objects.split(",")):
        t = next(t for t in targets if t.obj_id == oid)
        est = FeatureEstimator(models[oid], camera, FeatureParams(), cache_dir=args.feature_cache, progress=False)
        rows.append(row(t, real_data.lmo_image(t.im_id), est, RaycastRenderer(models[oid], background=(0, 0, 0))))
        print(f"[sheet_dinov2] object {oid} done", file=sys.stderr, flush=True)
    cv2.imwrite(args.out, np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
