"""Where the time goes: a tracked frame, a refinement and an estimate, stage by stage (cProfile),
with and without the compiled kernels (gotrack_cv.cues.kernels), against cv2.rapid in the same run.

On RBOT-like sequences (benchmarks/track_rbot.py's: the same objects, seeds and JPEG frames):

- per object, ms per update of ours (TrackerGoTrack defaults) with the kernels, with the NumPy
  formulas (a child process with ``GOTRACK_CV_NUMBA=0``) and cv2.rapid (track_rbot.py's settings),
  and the largest difference between the two paths' poses over every frame;
- the tracked frame's stages from cProfile (cumulative ms per update; cProfile's own cost
  inflates them: read them as shares);
- one refinement (``gt.Refiner`` defaults, 10 deg / 10 mm off) and one estimate from the object's
  box (``gt.PoseEstimator`` defaults) on the first frame, by their stages;
- the kernels' cost: first-call compile into an empty cache, a process that loads them from the
  cache, and numba's install size; and the first use of a mesh (its sparse viewpoint model).

    python benchmarks/profile_speed.py --cache /tmp/rbot_cache            # ~3 min
    python benchmarks/profile_speed.py --cache /tmp/rbot_cache --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, publish  # noqa: E402
import track_rbot  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402
from gotrack_cv.cues import kernels  # noqa: E402
from gotrack_cv.cues.viewpoints import build_sparse_views  # noqa: E402
from gotrack_cv.data import synthetic  # noqa: E402

HEADING = "Speed profile (benchmarks/profile_speed.py)"
OBJECTS = ("ape", "duck grey", "driller")
# the stages of a tracked frame: (label, source file suffix, function) whose cumulative time is shown
TRACK_STAGES = (("update (all)", "tracking/track.py", "update"),
                ("point moves (Lucas-Kanade)", "tracking/step.py", "moves"),
                ("joint fit (region + edges + points)", "tracking/step.py", "_joint"),
                ("- region lines + posterior (prepare)", "cues/region.py", "prepare"),
                ("- normal equations (all cues' residuals)", "fit/optimize.py", "normal_equations"),
                ("-- edge residuals", "cues/edges.py", "residuals"),
                ("--- edge search", "cues/edges.py", "search"),
                ("-- point residuals", "cues/points.py", "residuals"),
                ("-- region residuals", "cues/region.py", "residuals"),
                ("-- Jacobians (projection_jacobian)", "cues/base.py", "projection_jacobian"),
                ("points-only fit + joint steps (fit)", "fit/optimize.py", "fit"),
                ("health (edge + region scores)", "tracking/step.py", "_health_at"),
                ("region statistics (learn)", "cues/region.py", "learn"),
                ("registration every 15 frames (_correct)", "tracking/reacquire.py", "_correct"),
                ("seeding new points (_seed)", "tracking/track.py", "_seed"))
REFINE_STAGES = (("refine (all)", "pose/base.py", "refine"),
                 ("joint start (crop, statistics, gradients)", "fit/joint.py", "start"),
                 ("joint fit runs", "fit/joint.py", "run"),
                 ("- region prepare", "cues/region.py", "prepare"),
                 ("- edge prepare (renders the contour)", "cues/edges.py", "prepare"),
                 ("- normal equations", "fit/optimize.py", "normal_equations"),
                 ("score (contour agreement)", "fit/joint.py", "contour_agreement"),
                 ("registrations (render, match, PnP)", "pose/register.py", "run"),
                 ("renders", "core/render.py", "render"))
ESTIMATE_STAGES = (("estimate (all)", "pose/estimate.py", "estimate"),
                   ("retrieval", "pose/estimate.py", "_retrieve"),
                   ("refinement of the candidates", "pose/estimate.py", "_refine"),
                   ("- Refiner.refine", "pose/base.py", "refine"),
                   ("- region prepare", "cues/region.py", "prepare"),
                   ("- normal equations", "fit/optimize.py", "normal_equations"),
                   ("renders", "core/render.py", "render"))


def sequences(names, frames, cache):
    """name -> (model, frames, poses): track_rbot.py's regular x1 sequences of these objects."""
    objs = track_rbot.objects(names)
    cam = synthetic.rbot_camera()
    out = {}
    for k, m in objs.items():
        seed = 100 * list(objs).index(k) + 10 * track_rbot.motion.MOTION_VARIANTS.index("regular") + 1
        out[k] = (m, *track_rbot.load_sequence(m, cam, k, "regular", frames, seed, 1.0, cache))
    return out, cam


def track(model, cam, frames, poses, prof: cProfile.Profile | None = None):
    """(poses (N, 4, 4) of updates 1..N-1, mean ms per update) of ours from the truth at frame 0;
    ``prof`` profiles the updates."""
    t = gt.TrackerGoTrack.create(model, cam)
    t.init(frames[0], poses[0])
    out, ms = [], []
    for img in frames[1:]:
        t0 = time.perf_counter()
        prof and prof.enable()
        out.append(t.update(img)[1])
        prof and prof.disable()
        ms.append((time.perf_counter() - t0) * 1e3)
    return np.stack(out), float(np.mean(ms))


def rapid_ms(model, cam, frames, poses) -> float:
    r = track_rbot.make_methods(model, cam)[track_rbot.RAPID]()
    r.init(frames[0], poses[0])
    t0 = time.perf_counter()
    for img in frames[1:]:
        r.update(img)
    return (time.perf_counter() - t0) * 1e3 / (len(frames) - 1)


def stage_rows(prof: cProfile.Profile, stages, per: int) -> list[list]:
    """[label, cumulative ms / per, share of the first stage %] of each stage found in ``prof``."""
    st = pstats.Stats(prof).stats
    rows, total = [], None
    for label, suffix, name in stages:
        ct = sum(v[3] for (f, _, fn), v in st.items() if fn == name and f.endswith(suffix))
        total = total or ct or 1.0
        rows.append([label, f"{ct * 1e3 / per:.2f}", f"{100 * ct / total:.0f}"])
    return rows


def profiled(fn, *args):
    prof = cProfile.Profile()
    prof.enable()
    out = fn(*args)
    prof.disable()
    return out, prof


def child(args) -> None:
    """``--child``: track the sequences here (the parent set GOTRACK_CV_NUMBA) and save poses and ms."""
    seqs, cam = sequences(args.objects.split(","), args.frames, args.cache)
    res = {k: track(m, cam, f, p) for k, (m, f, p) in seqs.items()}
    np.savez(args.child, **{k: v[0] for k, v in res.items()})
    Path(args.child + ".json").write_text(json.dumps({k: v[1] for k, v in res.items()}))


def run_child(args, numba: bool, out: str):
    env = dict(os.environ, GOTRACK_CV_NUMBA="1" if numba else "0")
    cmd = [sys.executable, __file__, "--child", out, "--frames", str(args.frames), "--objects", args.objects]
    subprocess.run(cmd + (["--cache", args.cache] if args.cache else []), env=env, check=True)
    return dict(np.load(out)), json.loads(Path(out + ".json").read_text())


COMPILE = ("import time; t0 = time.perf_counter(); from gotrack_cv.cues import kernels; k = kernels.get(); t1 = time.perf_counter(); "
           "import numpy as np; b = np.zeros((64, 64), np.int32); c = np.full((50, 2), 32.0); n = np.zeros((50, 2)); "
           "n[:, 0] = 1; s, v = k.region_segments(b, c, n, 18, 2, 8, np.zeros(4096, np.float32)); "
           "k.region_posterior(np.full((50, 18), 0.5, np.float32), np.linspace(0.9, 0.1, 8), 11); "
           "g = np.ones((15, 50), np.float32); k.edge_pick(g, g, n[:, 0], n[:, 1], np.arange(-7, 8.0), 0.7, 12.0, "
           "0.3, 1.0); print(t1 - t0, time.perf_counter() - t1, k.CACHED)")


def kernel_costs() -> list[list]:
    """Rows: import + first call of every kernel into an empty cache, then from that cache, read-only."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        Path(tmp, "file").write_text("")  # a cache folder below a file cannot be created, even by root
        for label, folder in (("empty cache (compiles)", "cache"), ("warm cache", "cache"),
                              ("cache folder not writable", "file/cache")):
            e = dict(os.environ, NUMBA_CACHE_DIR=f"{tmp}/{folder}", GOTRACK_CV_NUMBA="1")
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", COMPILE], env=e, capture_output=True, text=True, check=True)
            imp, first, cached = out.stdout.split()
            rows.append([label, f"{float(imp):.2f}", f"{float(first):.2f}", cached,
                         f"{time.perf_counter() - t0:.1f}"])
    return rows


def install_mb() -> str:
    if kernels.get() is None:
        return "numba not installed"
    import llvmlite
    import numba
    size = lambda m: sum(p.stat().st_size for p in Path(m.__file__).parent.rglob("*") if p.is_file()) / 1e6  # noqa: E731
    return f"numba {numba.__version__} {size(numba):.0f} MB + llvmlite {size(llvmlite):.0f} MB"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per sequence")
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--cache", help="folder for rendered sequences (JPEG), as track_rbot.py's")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    seqs, cam = sequences(args.objects.split(","), args.frames, args.cache)
    with tempfile.TemporaryDirectory() as tmp:
        p_fast, ms_fast = run_child(args, True, tmp + "/fast.npz")
        p_np, ms_np = run_child(args, False, tmp + "/numpy.npz")
    rows, worst = [], 0.0
    for k, (m, f, p) in seqs.items():
        r = rapid_ms(m, cam, f, p)
        dt = np.abs(p_fast[k][:, :3, 3] - p_np[k][:, :3, 3]).max() / m.diameter
        dr = np.abs(p_fast[k][:, :3, :3] - p_np[k][:, :3, :3]).max()
        worst = max(worst, dt, dr)
        rows.append([k, f"{ms_fast[k]:.2f}", f"{ms_np[k]:.2f}", f"{r:.2f}", f"{ms_fast[k] / r:.2f}",
                     f"{ms_np[k] / r:.2f}", f"{ms_np[k] / ms_fast[k]:.2f}", f"{dt:.1e} / {dr:.1e}"])
    mf, mn, mr = (float(np.mean([float(r[i]) for r in rows])) for i in (1, 2, 3))
    rows.append(["mean", f"{mf:.2f}", f"{mn:.2f}", f"{mr:.2f}", f"{mf / mr:.2f}", f"{mn / mr:.2f}", f"{mn / mf:.2f}",
                 "identical" if worst == 0 else f"max {worst:.1e}"])
    speed = markdown_table(["sequence", "ours ms (kernels)", "ours ms (NumPy)", "cv2.rapid ms", "x rapid (kernels)",
                            "x rapid (NumPy)", "kernel speed-up", "pose difference (t / d, R)"], rows)
    # stages of a tracked frame (kernels as installed), one object
    k0 = next(iter(seqs))
    m, f, p = seqs[k0]
    prof = cProfile.Profile()
    track(m, cam, f, p, prof)
    stages = markdown_table(["stage (cProfile, cumulative)", "ms per update", "% of update"],
                            stage_rows(prof, TRACK_STAGES, len(f) - 1))
    # one refinement and one estimate on the first frame
    T0 = perturb_pose(p[0], np.random.default_rng(0), 10.0, 10.0)
    refiner = gt.Refiner(m, cam)
    refiner.refine(f[0], T0)  # first use: the viewpoints, the renderer
    res, prof = profiled(refiner.refine, f[0], T0)
    refine = markdown_table(["refinement stage (cProfile, cumulative)", "ms", "% of refine"],
                            stage_rows(prof, REFINE_STAGES, 1))
    refine_ms = [refiner.refine(f[0], T0).timings.get("total", float("nan")) for _ in range(3)]
    box = gt.box_from_pose(m, cam, p[0])
    est = gt.PoseEstimator(m, cam)
    est.estimate(f[0], box)  # first use: templates
    t0 = time.perf_counter()
    e, prof = profiled(est.estimate, f[0], box)
    estimate = markdown_table(["estimate stage (cProfile, cumulative)", "ms", "% of estimate"],
                              stage_rows(prof, ESTIMATE_STAGES, 1))
    t0 = time.perf_counter()
    est.estimate(f[0], box)
    est_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    build_sparse_views(m, 1000, 200, 10.0)
    views_s = time.perf_counter() - t0
    costs = markdown_table(["kernels", "import s", "first calls s", "cached on disk", "process s"], kernel_costs())
    notes = [f"Data: track_rbot.py's regular x1 sequences of {', '.join(seqs)}, {args.frames} frames each (RBOT "
             "camera 640x512, JPEG 95). Ours: TrackerGoTrack defaults; kernels: gotrack_cv.cues.kernels "
             f"({'numba' if kernels.ENABLED else 'numba missing: both columns are NumPy'}); NumPy: the same code in a "
             "child process with GOTRACK_CV_NUMBA=0. cv2.rapid: track_rbot.py's settings, in this process. "
             "Times are ratios within this run only (shared machine).",
             "Pose difference: the largest |difference| over every update of the translation (over the diameter) "
             "and of the rotation matrix's entries between the two paths.",
             f"Refinement from 10 deg / 10 mm off ({k0}, frame 0): {np.median(refine_ms):.0f} ms median of 3 "
             f"(target <= 100 ms); estimate from the box: {est_ms:.0f} ms (target <= 1500 ms), "
             f"{'ok' if e.ok else 'not ok'}.",
             f"First use of a mesh: the sparse viewpoint model ({k0}, 1000 views x 200 lines) builds in "
             f"{views_s:.1f} s (target <= 3 s).",
             f"Install: {install_mb()}."]
    publish(args.doc, HEADING, notes, [speed, f"Stages of a tracked frame ({k0}):\n\n" + stages, refine, estimate,
                                       "Compiled kernels (child processes, one fresh cache folder):\n\n" + costs])


if __name__ == "__main__":
    main()
