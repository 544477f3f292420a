"""MultiTracker cost: three objects in one synthetic video against one object alone.

Three textured meshes (box, blob, a second blob) move side by side over a photo, z-buffered
together; ``MultiTracker`` tracks all three, and one ``TrackerGoTrack`` per object tracks it alone in the
same frames, interleaved frame by frame (a shared machine's load hits all alike).  Reports ms per
``update``, the ratio to one object (the single trackers' mean; target: 3 objects <= 2.5 x one),
and 5 cm / 5 deg success per object.

    python benchmarks/track_multi.py --frames 60 --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from gotrack_cv.data import meshes, synthetic  # noqa: E402
from gotrack_cv.app.metrics import cm_deg_success  # noqa: E402

HEADING = "Tracking several objects (benchmarks/track_multi.py)"
OFFSETS = ([-170.0, 0.0, 150.0], [0.0, 0.0, 150.0], [170.0, 0.0, 150.0])  # mm, side by side


def scene(models, camera, n, seed):
    """(frames (n, H, W, 3), poses per object (n, 4, 4)): the objects z-buffered over one photo."""
    return synthetic.multi_object_sequence(models, camera, n, OFFSETS, seed, rot_speed_deg=1.5)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    camera = synthetic.rbot_camera()
    models = [meshes.textured_box(), meshes.textured_blob(triangles=8000, seed=1),
              meshes.textured_blob(triangles=8000, seed=2)]
    frames, poses = scene(models, camera, args.frames, args.seed)
    mt = gt.MultiTracker.create(camera)
    for m, P in zip(models, poses):
        mt.add(m, frames[0], P[0])
    singles = [gt.TrackerGoTrack.create(m, camera) for m in models]
    for t, P in zip(singles, poses):
        t.init(frames[0], P[0])
    ms_multi, ms_single, succ = [], [[] for _ in models], np.zeros((len(models), 2))
    for i in range(1, len(frames)):
        t0 = time.perf_counter()
        res = mt.update(frames[i])
        ms_multi.append((time.perf_counter() - t0) * 1e3)
        for t, ms in zip(singles, ms_single):
            t0 = time.perf_counter()
            t.update(frames[i])
            ms.append((time.perf_counter() - t0) * 1e3)
        for k, ((ok, pose), P) in enumerate(zip(res, poses)):
            succ[k] += [cm_deg_success(pose, P[i]), ok]
    n = len(frames) - 1
    one = float(np.mean(ms_single))  # one object: the three single-object trackers' mean
    ratio = np.mean(ms_multi) / one
    rows = [[f"1 object (TrackerGoTrack alone; {' / '.join(f'{np.mean(m):.2f}' for m in ms_single)} ms per object)",
             f"{one:.2f}", "1.00", "-"],
            ["3 objects (MultiTracker)", f"{np.mean(ms_multi):.2f}", f"{ratio:.2f}",
             " / ".join(f"{100 * s / n:.0f}" for s in succ[:, 0])]]
    table = markdown_table(["tracker", "ms per update", "x one object", "success % per object"], rows)
    targets = markdown_table(["target", "value", "met"], [["3 objects <= 2.5 x one object", f"{ratio:.2f}",
                                                           "yes" if ratio <= 2.5 else "no"]])
    notes = [f"Data: box ({models[0].diameter:.0f} mm) and two 8k-triangle blobs side by side over a photo, "
             f"{n} tracked frames of {camera.width}x{camera.height}, z-buffered together (they occlude each other "
             "where they overlap); all trackers run interleaved frame by frame on the same frames.",
             "ok share per object: " + " / ".join(f"{100 * s / n:.0f} %" for s in succ[:, 1]) + "."]
    publish(args.doc, HEADING, notes, [table, "Targets:", targets])


if __name__ == "__main__":
    main()
