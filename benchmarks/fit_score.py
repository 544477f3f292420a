"""Fits the ranking score's logistic model (gotrack_cv.pose.hypotheses.RankScore) on LM-O development
photos and reports each feature's AUROC for success and the model's on held-out development photos.

LM-O test scene 000002, development split only (im_id < 600): the visible objects (visible fraction
>= 0.1) of the first ``--frames`` photos, every ``--step``-th, start poses as benchmarks/refine_real.py
makes them (the ground truth turned by exactly d deg and moved by d mm, seed 0).  For each start the
candidates the refiner ranks: the start and ``JointRefiner.candidates`` (the start's own fit, its
statistics re-learned, and the cheap fits of the turned starts), each labelled success (ADD(-S) < 0.1 d) or not.  The
logistic model (L2 penalty ``--l2``, deterministic L-BFGS, no randomness beyond the seeded starts) is
fitted on the candidates of the first ``--fit-frames`` photos; the AUROCs and the share of starts whose
best-ranked candidate is a success (where any is) are reported on the later photos (held out).

    python benchmarks/fit_score.py --frames 30 --fit-frames 15 --step 2
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from refine_real import auroc, untextured  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402
from gotrack_cv.core.metrics import add, adds  # noqa: E402
from gotrack_cv.pose.hypotheses import FEATURES  # noqa: E402

HEADING = "The ranking score's features on real photographs (benchmarks/fit_score.py)"


def collect(targets, models, camera, levels, seed=0) -> list[dict]:
    """One row per candidate: target index, level, im_id, features, success."""
    refiners = {k: gt.JointRefiner.create(m, camera) for k, m in models.items()}
    rows, images = [], {}
    for d in levels:
        for i, t in tqdm(targets, desc=f"{d} deg", file=sys.stderr):
            if t.im_id not in images:
                images[t.im_id] = real_data.lmo_image(t.im_id)
            m, ref = models[t.obj_id], refiners[t.obj_id]
            pts = m.sample_points(500)
            metric = adds if t.obj_id in real_data.LMO_SYMMETRIC else add
            T0 = perturb_pose(t.pose_gt, np.random.default_rng([seed, d, i]), d, float(d))
            ref.start(images[t.im_id], T0)
            cands = ref.candidates(T0)
            ref.rank.among([P for _, P in cands])
            cands = [(-1, T0)] + cands
            for k, P in cands:
                if not np.isfinite(P).all():
                    continue
                f = ref.rank.features(P)
                rows.append(dict(target=(d, i), level=d, im_id=t.im_id, kind=k, x=[f[n] for n in FEATURES],
                                 y=bool(metric(P, t.pose_gt, pts) < 0.1 * m.diameter)))
    return rows


def fit_logistic(X, y, l2: float) -> np.ndarray:
    """(weights..., bias) of the L2-penalised logistic regression of ``y`` on ``X``."""
    X1 = np.c_[X, np.ones(len(X))]
    s = 2.0 * y - 1.0

    def loss(w):
        z = s * (X1 @ w)
        g = -(s / (1.0 + np.exp(z))) @ X1 / len(X) + l2 * np.r_[w[:-1], 0.0]
        return float(np.logaddexp(0.0, -z).mean() + 0.5 * l2 * w[:-1] @ w[:-1]), g

    return minimize(loss, np.zeros(X1.shape[1]), jac=True, method="L-BFGS-B").x


def report(rows, w, title) -> list:
    """Table rows of one set of photos: per level the success shares (start, its own fit, the
    best-ranked fit, any fit) and the AUROCs for success over all candidates (the model's, each feature's)."""
    out = []
    for d in sorted({r["level"] for r in rows}):
        rs = [r for r in rows if r["level"] == d]
        X, y = np.array([r["x"] for r in rs]), np.array([r["y"] for r in rs])
        z = np.c_[X, np.ones(len(X))] @ w
        groups = {}
        for r, zi in zip(rs, z):
            groups.setdefault((r["variant"], r["target"]), []).append((zi, r["y"], r["kind"]))
        g = list(groups.values())
        pct = lambda v: f"{100 * np.mean(v):.1f}"  # noqa: E731
        out.append([title, f"{d}", len(g), pct([cs[0][1] for cs in g]), pct([next(c[1] for c in cs if c[2] == 0) for cs in g]),
                    pct([max(c for c in cs if c[2] >= 0)[1] for cs in g]),
                    pct([any(c[1] for c in cs if c[2] >= 0) for cs in g]), f"{auroc(z, y):.3f}"]
                   + [f"{auroc(X[:, j], y):.3f}" for j in range(len(FEATURES))])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="first N dev photos in all")
    ap.add_argument("--fit-frames", type=int, default=15, help="the model is fitted on the first N of them")
    ap.add_argument("--step", type=int, default=2, help="every N-th target")
    ap.add_argument("--levels", default="5,15,30")
    ap.add_argument("--variants", default="textured,untextured")
    ap.add_argument("--l2", type=float, default=1e-3)
    ap.add_argument("--doc", help="write the results section into this markdown file")
    ap.add_argument("--cache", help="keep the candidates in this JSON file (read back when it exists)")
    ap.add_argument("--features", default=",".join(FEATURES), help="the features the model uses (the others weigh 0)")
    ap.add_argument("--fits-only", action="store_true", help="fit on the fitted candidates only (not the starts)")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    targets = list(enumerate(real_data.lmo_targets(0.1, args.frames, "dev")))[::args.step]
    camera, base = real_data.lmo_camera(), real_data.lmo_models()
    levels = [int(v) for v in args.levels.split(",")]
    rows = []
    if args.cache and Path(args.cache).exists():
        rows = [dict(r, target=tuple(r["target"])) for r in json.loads(Path(args.cache).read_text())]
    else:
        for v in args.variants.split(","):
            models = base if v == "textured" else {k: untextured(m) for k, m in base.items()}
            rows += [dict(r, variant=v) for r in collect(targets, models, camera, levels)]
        if args.cache:
            Path(args.cache).write_text(json.dumps(rows))
    photos = sorted({r["im_id"] for r in rows})
    fit_ids = set(photos[:args.fit_frames])
    fit_rows = [r for r in rows if r["im_id"] in fit_ids and (r["kind"] >= 0 or not args.fits_only)]
    held = [r for r in rows if r["im_id"] not in fit_ids]
    use = [FEATURES.index(f) for f in args.features.split(",")]
    w_used = fit_logistic(np.array([r["x"] for r in fit_rows])[:, use], np.array([r["y"] for r in fit_rows], float),
                          args.l2)
    w = np.zeros(len(FEATURES) + 1)
    w[use], w[-1] = w_used[:-1], w_used[-1]
    coef = f"weights ({', '.join(FEATURES)}) = ({', '.join(f'{v:.2f}' for v in w[:-1])}), bias {w[-1]:.2f}"
    table = markdown_table(["photos", "start deg / mm", "starts", "success % start", "its own fit",
                            "best-ranked fit", "any fit", "AUROC model"] + [f"AUROC {f}" for f in FEATURES],
                           report(fit_rows, w, f"fit ({len(fit_ids)}, im_id {min(fit_ids)}-{max(fit_ids)})")
                           + report(held, w, f"held out ({len(photos) - len(fit_ids)}, im_id {min(set(photos) - fit_ids)}"
                                             f"-{max(photos)})"))
    notes = [f"LM-O scene 000002 dev split (im_id < 600), every {args.step}th target (visible fraction >= 0.1) of the "
             f"first {args.frames} photos, {args.variants} models; candidates: the start, `JointRefiner.candidates` "
             "(its own fits: the first, then with statistics re-learned; the cheap fits of the 6 turned starts); "
             "success: ADD(-S) < 0.1 d", f"logistic model on `{args.features}` (L2 {args.l2:g}): {coef}",
             "AUROCs over all candidates of a level (the start too); `best-ranked fit`: the share of starts whose "
             "best-ranked fitted candidate is a success"]
    publish(args.doc, HEADING, notes, [table])


if __name__ == "__main__":
    main()
