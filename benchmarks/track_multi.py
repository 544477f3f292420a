"""MultiTracker: small LM-O objects crossing and covering one another, and its cost against one object.

LM-O's ape (obj 1), can (obj 5) and duck (obj 9) meshes (mm) move along
``gotrack_cv.data.motion.crossing_trajectories``: each swings back and forth across the view in its
own lane at its own depth, so that objects in neighbouring lanes pass in front of one another
(z-buffered together: real partial occlusions), ~4 mm and 1.5 deg per frame with RBOT-like bursts,
over a drifting real photo, on the RBOT camera; every frame goes through JPEG (quality 95).
``MultiTracker`` tracks all three from the ground truth at frame 0, never reset; one
``TrackerGoTrack`` per object tracks it alone in the same frames, interleaved frame by frame (a
shared machine's load hits all alike).  Reports per object the share of frames within 5 cm /
5 deg (all frames, and the frames where another object covers > 10 % of it), the ok share and
ok=success agreement, for both; ms per update and the ratio of three objects to one (the single
trackers' mean; target: <= 2.5x).  Two seeds: 0 (development) and 1 (held out).

    python benchmarks/track_multi.py --doc docs/BENCHMARKS.md     # ~5 min: 2 seeds x 150 frames
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from real_data import lmo_models  # noqa: E402
from gotrack_cv.core.metrics import cm_deg_success  # noqa: E402
from gotrack_cv.data import motion, synthetic  # noqa: E402

HEADING = "Tracking several objects (benchmarks/track_multi.py)"
OBJECTS = {"ape": 1, "can": 5, "duck": 9}
COVERED = 0.9  # visible share below which a frame counts as covered (another object hides > 10 %)


def sequence(models, camera, n, seed):
    """(frames after a JPEG q95 round trip, poses per object, visible share (n, K))."""
    frames, poses, visible = motion.crossing_sequence(models, camera, n, seed)
    jpeg = [cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 95])[1], cv2.IMREAD_COLOR)
            for f in frames]
    return jpeg, poses, visible


def run(models, camera, frames, poses):
    """MultiTracker and one TrackerGoTrack per object, interleaved: per object (n - 1, 2) arrays of
    (success, ok) for each, and the ms per update of the MultiTracker and of each single tracker."""
    mt = gt.MultiTracker.create(camera)
    for m, P in zip(models, poses):
        mt.add(m, frames[0], P[0])
    singles = [gt.TrackerGoTrack.create(m, camera) for m in models]
    for t, P in zip(singles, poses):
        t.init(frames[0], P[0])
    K, n = len(models), len(frames) - 1
    multi, alone = np.zeros((K, n, 2), bool), np.zeros((K, n, 2), bool)
    ms_multi, ms_single = np.zeros(n), np.zeros((K, n))
    for i in range(1, len(frames)):
        t0 = time.perf_counter()
        res = mt.update(frames[i])
        ms_multi[i - 1] = (time.perf_counter() - t0) * 1e3
        for k, t in enumerate(singles):
            t0 = time.perf_counter()
            ok, pose = t.update(frames[i])
            ms_single[k, i - 1] = (time.perf_counter() - t0) * 1e3
            alone[k, i - 1] = cm_deg_success(pose, poses[k][i]), ok
        for k, (ok, pose) in enumerate(res):
            multi[k, i - 1] = cm_deg_success(pose, poses[k][i]), ok
    return multi, alone, ms_multi, ms_single


def pct(x) -> str:
    return f"{100 * np.mean(x):.1f}" if len(x) else "-"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per sequence")
    ap.add_argument("--seeds", default="0,1", help="sequence seeds (0: development, 1: held out)")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    camera = synthetic.rbot_camera()
    lmo = lmo_models()
    names = list(OBJECTS)
    models = [lmo[OBJECTS[k]] for k in names]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    rows, succ_all, ms_m, ms_s, stats = [], {k: [] for k in names}, [], [], []
    t_start = time.perf_counter()
    for seed in seeds:
        t0 = time.perf_counter()
        frames, poses, visible = sequence(models, camera, args.frames, seed)
        t1 = time.perf_counter()
        multi, alone, mm, ms = run(models, camera, frames, poses)
        ms_m.append(mm)
        ms_s.append(ms)
        for k, name in enumerate(names):
            vis = visible[1:, k]
            cov = vis < COVERED
            st = motion.motion_stats(poses[k], models[k].center)
            stats.append(st)
            succ_all[name].append(multi[k, :, 0])
            rows.append([seed, name, f"{st['distance_mean']:.0f}", f"{100 * cov.mean():.0f} / {100 * (vis < 0.5).mean():.0f}",
                         f"{vis.min():.2f}",
                         pct(multi[k, :, 0]), pct(multi[k, cov, 0]), pct(multi[k, :, 1]),
                         pct(multi[k, :, 0] == multi[k, :, 1]),
                         pct(alone[k, :, 0]), pct(alone[k, cov, 0]), pct(alone[k, :, 1])])
        print(f"seed {seed}: rendered in {t1 - t0:.0f} s, tracked in {time.perf_counter() - t1:.0f} s; "
              + ", ".join(f"{n} {pct(multi[k, :, 0])} % (alone {pct(alone[k, :, 0])} %)" for k, n in enumerate(names))
              + f"; {mm.mean():.1f} ms vs {ms.mean():.1f} ms per object", flush=True)
    ms_m, ms_s = np.concatenate(ms_m), np.concatenate(ms_s, axis=1)
    one = float(ms_s.mean())  # one object: the single trackers' mean
    ratio = float(ms_m.mean()) / one
    table = markdown_table(
        ["seed", "object", "mean distance mm", "frames covered > 10 / > 50 % (%)", "min visible share",
         "MultiTracker: within 5 cm / 5 deg %", "... on covered frames %", "ok %", "ok=success %",
         "alone: within 5 cm / 5 deg %", "... on covered frames %", "ok %"], rows)
    cost = markdown_table(["tracker", "ms per update", "x one object"], [
        [f"1 object (TrackerGoTrack alone; {' / '.join(f'{v:.2f}' for v in ms_s.mean(1))} ms for "
         f"{' / '.join(names)})", f"{one:.2f}", "1.00"],
        ["3 objects (MultiTracker)", f"{ms_m.mean():.2f}", f"{ratio:.2f}"]])
    worst = min((100 * np.mean(s), f"{n} (seed {seed})") for n in names for seed, s in zip(seeds, succ_all[n]))
    targets = markdown_table(["target (issue 18)", "value", "met"], [
        ["each object within 5 cm / 5 deg on >= 95 % of frames without reset (MultiTracker)",
         f"worst {worst[0]:.1f} % ({worst[1]})", "yes" if worst[0] >= 95 else "no"],
        ["3 objects <= 2.5x one object", f"{ratio:.2f}x", "yes" if ratio <= 2.5 else "no"]])
    st = {k: np.mean([s[k] for s in stats]) for k in ("trans_mean", "rot_mean", "trans_max", "rot_max")}
    notes = [f"Data: LM-O ape / can / duck meshes (diameters {' / '.join(f'{m.diameter:.0f}' for m in models)} mm), "
             f"{args.frames} frames per seed (seeds {', '.join(map(str, seeds))}: 0 development, the others held out) "
             f"of {camera.width}x{camera.height} (RBOT camera) over a drifting photo, JPEG q95; each object in its own "
             f"lane at its own depth, neighbouring lanes overlapping, so the objects cross in front of one another "
             f"(motion.crossing_trajectories); per frame mean {st['trans_mean']:.1f} mm / {st['rot_mean']:.1f} deg, "
             f"bursts up to {st['trans_max']:.1f} mm / {st['rot_max']:.1f} deg. Covered: another object hides "
             f"> 10 % of the silhouette (visible share from the z-buffer).",
             "MultiTracker and the three single trackers start at the ground truth of frame 0 and are never reset; "
             "all run interleaved frame by frame on the same frames; ms per update include the loss detector and "
             "re-acquisition while lost.",
             f"Wall time {time.perf_counter() - t_start:.0f} s."]
    publish(args.doc, HEADING, notes, [table, cost, "Targets:", targets])


if __name__ == "__main__":
    main()
