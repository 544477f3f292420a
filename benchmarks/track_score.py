"""How honest the tracker's ``ok`` and ``score`` are, on synthetic sequences with known ground truth.

- Tracker outputs: ours (``TrackerGoTrack`` defaults) tracks each sequence once without reset;
  per frame ``ok`` and ``score`` are compared with 5 cm / 5 deg success (ok = success %, score AUROC
  where both outcomes occur).
- The per-frame check itself: on every second frame the ground truth is perturbed (0-10 deg,
  0-80 mm, so that both halves of the criterion matter) and the tracker's check (:class:`gotrack_cv.cues.edges.EdgeModality` with the tracker's settings:
  share of the silhouette contour on image edges) scores the perturbed pose; AUROC against the
  perturbed pose's success.  This is the number that says whether ``score`` ranks good poses above
  bad ones.
- The embedded demo (``gotrack-cv demo`` defaults: textured box, 120 frames, seed 0, initial error
  5 deg / 5 mm): ok = success %, and the worst rotation error and ok share on frames 33-43 (where
  the tracker used to report ok at q 0.99 while drifting to 9.9 deg).

Sequences: those of ``benchmarks/track_synthetic.py`` (its four RBOT-like variants and the domain gap).

    python benchmarks/track_score.py --frames 40 --objects box           # quick look
    python benchmarks/track_score.py --cache /tmp/track_cache --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from refine_real import auroc  # noqa: E402
from track_synthetic import VARIANTS, load_sequence, objects  # noqa: E402
from gotrack_cv.data import meshes, synthetic  # noqa: E402
from gotrack_cv.data.images import PHOTOS  # noqa: E402
from gotrack_cv.tracking.f2f import Frame, object_roi  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg  # noqa: E402
from gotrack_cv.core.metrics import cm_deg_success  # noqa: E402
from gotrack_cv.cues.edges import EdgeModality  # noqa: E402

HEADING = "Tracking: ok and score against success (benchmarks/track_score.py)"


def track(model, camera, bgr, poses):
    """Ours without reset: per-frame (ok, score, success)."""
    tr = gt.TrackerGoTrack.create(model, camera)
    tr.init(bgr[0], poses[0])
    out = []
    for img, T in zip(bgr[1:], poses[1:]):
        ok, pose = tr.update(img)
        out.append((ok, tr.score, cm_deg_success(pose, T)))
    return np.array(out, float)


def perturbed(model, camera, bgr, poses, seed):
    """The check at perturbed ground truths: (score, success) on every second frame."""
    params = gt.TrackerGoTrack.Params().joint.edge_params
    check = EdgeModality(model, camera, params)
    rng = np.random.default_rng(seed)
    out = []
    for img, T in zip(bgr[::2], poses[::2]):
        P = perturb_pose(T, rng, rng.uniform(0, 10), rng.uniform(0, 80))  # mm: both criteria matter
        roi = object_roi(model, P, camera, 2 * params.search)
        if roi is None:
            out.append((0.0, cm_deg_success(P, T)))
            continue
        out.append((check.score(Frame(Frame(img, camera).grey, camera, roi=roi), P), cm_deg_success(P, T)))
    return np.array(out, float)


def demo():
    """The ``gotrack-cv demo`` run: (ok = success %, max rotation error and ok share on frames 33-43)."""
    model, camera = meshes.textured_box(seed=0), synthetic.rbot_camera()
    frames = list(synthetic.make_sequence(model, camera, 120, 0, background_name=PHOTOS[0]))
    pose0 = perturb_pose(frames[0].pose, np.random.default_rng(0), 5.0, 5.0)
    tr = gt.TrackerGoTrack.create(model, camera)
    tr.init(frames[0].bgr, pose0)
    rows = []
    for f in frames[1:]:
        ok, pose = tr.update(f.bgr)
        rows.append((f.index, ok, cm_deg_success(pose, f.pose), rotation_error_deg(pose, f.pose)))
    rows = np.array(rows, float)
    win = (rows[:, 0] >= 33) & (rows[:, 0] <= 43)
    return 100 * np.mean(rows[:, 1] == rows[:, 2]), rows[win, 3].max(), 100 * rows[win, 1].mean()


def fmt(x, spec=".3f"):
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else format(x, spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per sequence")
    ap.add_argument("--objects", default="box,blob 20k")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", help="folder for rendered sequences (.npy), shared with track_synthetic.py")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    warnings.filterwarnings("ignore", message=".*renders mid-grey.*")
    camera = synthetic.rbot_camera()
    objs = {k: m for k, m in objects().items() if k in args.objects.split(",")}
    rows, pooled_t, pooled_p = [], [], []
    for variant in args.variants.split(","):
        t_all, p_all = [], []
        for i, (name, model) in enumerate(objs.items()):
            seed = args.seed + 10 * i
            bgr, poses = load_sequence(model, camera, name, variant, args.frames, seed, args.cache)
            t_all.append(track(model, camera, bgr, poses))
            p_all.append(perturbed(model, camera, bgr, poses, seed))
            print(variant, name, "done", file=sys.stderr, flush=True)
        t, p = np.vstack(t_all), np.vstack(p_all)
        pooled_t.append(t), pooled_p.append(p)
        rows.append([variant, len(t), fmt(100 * t[:, 2].mean(), ".1f"), fmt(100 * (t[:, 0] == t[:, 2]).mean(), ".1f"),
                     fmt(auroc(t[:, 1], t[:, 2] > 0)), len(p), fmt(100 * p[:, 1].mean(), ".0f"),
                     fmt(auroc(p[:, 0], p[:, 1] > 0))])
    t, p = np.vstack(pooled_t), np.vstack(pooled_p)
    rows.append(["all", len(t), fmt(100 * t[:, 2].mean(), ".1f"), fmt(100 * (t[:, 0] == t[:, 2]).mean(), ".1f"),
                 fmt(auroc(t[:, 1], t[:, 2] > 0)), len(p), fmt(100 * p[:, 1].mean(), ".0f"),
                 fmt(auroc(p[:, 0], p[:, 1] > 0))])
    table = markdown_table(["variant", "tracked frames", "success %", "ok = success %", "score AUROC (tracker)",
                            "perturbed poses", "of them successes %", "check AUROC (perturbed)"], rows)
    agree, worst, ok_share = demo()
    auc_p = auroc(p[:, 0], p[:, 1] > 0)
    targets = markdown_table(["target", "value", "met"], [
        ["score AUROC against 5cm-5deg success >= 0.95 (perturbed poses, all variants)", fmt(auc_p),
         "yes" if auc_p >= 0.95 else "no"],
        ["demo: ok agrees with success >= 99 %", fmt(agree, ".1f"), "yes" if agree >= 99 else "no"],
        ["demo frames 33-43: drift corrected (max rotation error < 5 deg) or flagged (ok share)",
         f"{worst:.2f} deg, ok on {ok_share:.0f} %", "yes" if worst < 5 or ok_share == 0 else "no"]])
    notes = [f"Objects: {', '.join(objs)}; {args.frames} frames per sequence and variant (seed {args.seed}); "
             "ours = `TrackerGoTrack` defaults, one run per sequence without reset.",
             "Success: 5 cm / 5 deg. Score AUROC (tracker): the tracker's own `score` against the success of "
             "its own estimate ('-' where every frame succeeded: no failures to rank). Check AUROC (perturbed): "
             "the same check scoring ground truths perturbed by 0-10 deg and 0-80 mm.",
             "Demo: the `gotrack-cv demo` recipe (textured box, 120 frames, seed 0, photo background, initial "
             "error 5 deg / 5 mm)."]
    publish(args.doc, HEADING, notes, [table, "Targets:", targets])


if __name__ == "__main__":
    main()
