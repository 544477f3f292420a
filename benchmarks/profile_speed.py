"""Where the time goes: a tracked frame, a refinement and an estimate, stage by stage (cProfile),
with and without the compiled kernels (gotrack_cv.cues.kernels), against cv2.rapid in the same run.

On RBOT-like sequences (benchmarks/track_rbot.py's: the same objects, seeds and JPEG frames):

- per object (and on ViSP's real cube video, track_real.py's), ms per update of ours
  (TrackerGoTrack defaults) with the kernels, ours on the NumPy formulas and cv2.rapid
  (track_rbot.py's and track_real.py's settings), the three updating in turn frame by frame,
  and the largest difference between the two paths' poses over every frame;
- the tracked frame's stages from cProfile (cumulative ms per update; cProfile's own cost
  inflates them: read them as shares);
- one refinement (``gt.Refiner`` defaults, 10 deg / 10 mm off) and one estimate from the object's
  box (``gt.PoseEstimator`` defaults) on the first frame, by their stages;
- the kernels' cost: first-call compile into an empty cache, a process that loads them from the
  cache, and numba's install size; and the first use of a mesh (its sparse viewpoint model).

    python benchmarks/profile_speed.py --cache /tmp/rbot_cache            # ~3 min
    python benchmarks/profile_speed.py --cache /tmp/rbot_cache --doc docs/BENCHMARKS.md

``--gotrack N`` profiles instead one registration of ``gt.GoTrackRefiner`` with ``matcher="gotrack"``
(issue 32: <= 500 ms) on the visible objects of the first N LM-O dev photos, from 5 / 15 / 30 deg (=
mm) off: ms per registration (wall / CPU) against ``reg-flow`` (the classical flow matcher) and the same
matcher on the full DINOv2 graph, registering in turn target by target; with ``--baseline REV`` also
the matcher of commit REV (its gotrack_cv/ and models/ taken with ``git archive``, imported beside this
tree's in the same process) and the largest pose / q differences to it; then the stages (cProfile).

    python benchmarks/profile_speed.py --gotrack 2 --baseline 13ba3f3   # ~3 min
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import importlib
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, publish  # noqa: E402
import real_data  # noqa: E402
import track_rbot  # noqa: E402
from peers import CvRapid  # noqa: E402
from track_real import RAPID as CUBE_RAPID  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402
from gotrack_cv.cues import kernels  # noqa: E402
from gotrack_cv.cues.viewpoints import build_sparse_views  # noqa: E402
from gotrack_cv.data import synthetic  # noqa: E402
from gotrack_cv.learned import dinov2  # noqa: E402

HEADING = "Speed profile (benchmarks/profile_speed.py)"
CUBE = "ViSP cube (real)"
OBJECTS = ("ape", "duck grey", "driller")
# the stages of a tracked frame: (label, source file suffix, function) whose cumulative time is shown
TRACK_STAGES = (("update (all)", "tracking/track.py", "update"),
                ("point moves (Lucas-Kanade)", "tracking/points.py", "moves"),
                ("joint fit (region + edges + points)", "tracking/cue_fit.py", "fit"),
                ("- region lines + posterior (prepare)", "cues/region.py", "prepare"),
                ("- normal equations (all cues' residuals)", "fit/optimize.py", "normal_equations"),
                ("-- edge residuals", "cues/edges.py", "residuals"),
                ("--- edge search", "cues/edges.py", "search"),
                ("-- point residuals", "cues/points.py", "residuals"),
                ("-- region residuals", "cues/region.py", "residuals"),
                ("-- line cues' Jacobians (normal_jacobian)", "cues/base.py", "normal_jacobian"),
                ("points-only fit + joint steps (fit)", "fit/optimize.py", "fit"),
                ("health (edge + region scores)", "tracking/cue_fit.py", "health_at"),
                ("region statistics (learn)", "cues/region.py", "learn"),
                ("registration every 15 frames (_correct)", "tracking/reacquire.py", "_correct"),
                ("seeding new points (seed)", "tracking/points.py", "seed"))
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

GOTRACK_STAGES = (("registration (all)", "pose/register.py", "register"),
                  ("network (encoder, decoder, resizes)", "learned/gotrack.py", "predict"),
                  ("- DINOv2 encoder (template + crop)", "learned/dinov2.py", "encode"),
                  ("dense flow (the network, 4 DIS, fill, invert, checks)", "matchers/gotrack.py", "dense_flow"),
                  ("- DIS from zero both ways + its check", "matchers/flow.py", "dense_flow"),
                  ("- fill_flow (2)", "matchers/gotrack.py", "fill_flow"),
                  ("- invert_flow", "matchers/gotrack.py", "invert_flow"),
                  ("- consistency checks (2)", "matchers/flow.py", "consistency"),
                  ("shading part (untextured pixels)", "matchers/shading.py", "match_detailed"),
                  ("render", "core/render.py", "render"),
                  ("RANSAC-PnP", "core/pnp.py", "solve_pnp"))
GOTRACK_LEVELS = (5, 15, 30)


def sequences(names, frames, cache, cube: bool):
    """name -> (model, camera, frames, pose at frame 0): track_rbot.py's regular x1 sequences of
    these objects, and with ``cube`` ViSP's real cube video (track_real.py's)."""
    objs = track_rbot.objects(names)
    cam = synthetic.rbot_camera()
    out = {}
    for k, m in objs.items():
        seed = 100 * list(objs).index(k) + 10 * track_rbot.motion.MOTION_VARIANTS.index("regular") + 1
        f, p = track_rbot.load_sequence(m, cam, k, "regular", frames, seed, 1.0, cache)
        out[k] = (m, cam, f, p[0])
    if cube:
        seq = real_data.visp_cube()
        out[CUBE] = (seq.model, seq.camera, [seq.image(i) for i in range(len(seq.frames))], seq.pose0)
    return out


def track(model, cam, frames, pose0, prof: cProfile.Profile | None = None):
    """(poses (N, 4, 4) of updates 1..N-1, mean ms per update) of ours from ``pose0`` at frame 0;
    ``prof`` profiles the updates."""
    t = gt.TrackerGoTrack.create(model, cam)
    t.init(frames[0], pose0)
    out, ms = [], []
    for img in frames[1:]:
        t0 = time.perf_counter()
        prof and prof.enable()
        out.append(t.update(img)[1])
        prof and prof.disable()
        ms.append((time.perf_counter() - t0) * 1e3)
    return np.stack(out), float(np.mean(ms))


@contextlib.contextmanager
def numpy_path():
    """The cues run their NumPy formulas inside the block (the compiled kernels switched off)."""
    get, kernels.get = kernels.get, lambda: None
    try:
        yield
    finally:
        kernels.get = get


def interleaved(name, model, cam, frames, pose0) -> dict:
    """Ours with the kernels, ours on the NumPy formulas and cv2.rapid (track_rbot.py's settings,
    track_real.py's on the cube) tracking the same frames, one update of each in turn (a load that
    drifts weighs on all three alike): method -> (poses (N-1, 4, 4), wall ms, CPU ms per update)."""
    make = {"kernels": lambda: gt.TrackerGoTrack.create(model, cam),
            "numpy": lambda: gt.TrackerGoTrack.create(model, cam),
            "rapid": lambda: CvRapid(cv2.rapid.Rapid_create, model, cam,
                                     *(CUBE_RAPID if name == CUBE else track_rbot.RAPID_SETTINGS))}
    trackers, rec = {}, {}
    for k, f in make.items():
        with numpy_path() if k == "numpy" else contextlib.nullcontext():
            trackers[k] = f()
            trackers[k].init(frames[0], pose0)
        rec[k] = ([], [], [])
    for img in frames[1:]:
        for k, t in trackers.items():
            with numpy_path() if k == "numpy" else contextlib.nullcontext():
                w0, c0 = time.perf_counter(), time.process_time()
                pose = t.update(img)[1]
                rec[k][1].append((time.perf_counter() - w0) * 1e3)
                rec[k][2].append((time.process_time() - c0) * 1e3)
            rec[k][0].append(pose)
    return {k: (np.stack(p), float(np.mean(w)), float(np.mean(c))) for k, (p, w, c) in rec.items()}


def stage_rows(prof: cProfile.Profile, stages, per: int) -> list[list]:
    """[label, cumulative ms / per, share of the first stage %] of each stage found in ``prof``."""
    st = pstats.Stats(prof).stats
    rows, total = [], None
    for label, suffix, name in stages:
        hits = [v[3] for (f, _, fn), v in st.items() if fn == name and f.endswith(suffix)]
        if not hits:  # a renamed or moved function must not read as 0 ms
            raise SystemExit(f"profile_speed.py: stage '{label}': no {name}() in {suffix} was called")
        ct = sum(hits)
        total = total or ct or 1.0
        rows.append([label, f"{ct * 1e3 / per:.2f}", f"{100 * ct / total:.0f}"])
    return rows


def profiled(fn, *args):
    prof = cProfile.Profile()
    prof.enable()
    out = fn(*args)
    prof.disable()
    return out, prof


COMPILE = ("import time; t0 = time.perf_counter(); from gotrack_cv.cues import kernels; k = kernels.get(); "
           "t1 = time.perf_counter(); k.warm_up(); print(t1 - t0, time.perf_counter() - t1, k.CACHED)")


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


def baseline_matcher(rev: str, folder: str) -> str:
    """Registers the GoTrack matcher of commit ``rev`` (its gotrack_cv/ and models/, ``git archive``d
    into ``folder`` as package ``gotrack_cv_<rev>``) as matcher ``gotrack@<rev>``; returns the name."""
    pkg = "gotrack_cv_" + "".join(c if c.isalnum() else "_" for c in rev)
    tar = subprocess.run(["git", "archive", rev, "gotrack_cv", "models"], cwd=Path(__file__).resolve().parent.parent,
                         capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=tar, check=True)
    os.rename(Path(folder, "gotrack_cv"), Path(folder, pkg))  # relative imports only: it runs under any name
    sys.path.insert(0, folder)
    gt.matchers.register_matcher(f"gotrack@{rev}", importlib.import_module(f"{pkg}.matchers").GoTrackMatcher)
    return f"gotrack@{rev}"


def gotrack_profile(frames: int, baseline: str | None):
    """``--gotrack``: the GoTrack registration, timed in turn with its baselines, then by stages."""
    targets = real_data.lmo_targets(min_visib=0.1, max_frames=frames, split="dev")
    camera, base = real_data.lmo_camera(), real_data.lmo_models()
    images = {t.im_id: real_data.lmo_image(t.im_id) for t in targets}
    starts = [(t, perturb_pose(t.pose_gt, np.random.default_rng([0, lv, i]), lv, float(lv)))
              for lv in GOTRACK_LEVELS for i, t in enumerate(targets)]
    methods = {"reg-gotrack": ("gotrack", {}), "reg-gotrack, full DINOv2 graph": ("gotrack", {"encoder": dinov2.model_path()}),
               "reg-flow": ("flow", {})}
    tmp = tempfile.TemporaryDirectory()
    if baseline:
        methods[f"reg-gotrack at {baseline}"] = (baseline_matcher(baseline, tmp.name), {})
    load0 = os.getloadavg()
    refs = {}
    for name, (matcher, kw) in methods.items():
        p = gt.GoTrackRefiner.Params(matcher=matcher, iterations=1, hypotheses_deg=0.0, matcher_kwargs=kw)
        refs[name] = {oid: gt.GoTrackRefiner.create(base[oid], camera, p) for oid in {t.obj_id for t in targets}}
        for t in {t.obj_id: t for t in targets}.values():  # warm-up: session start, first render
            refs[name][t.obj_id].refine(images[t.im_id], t.pose_gt)
    rec = {name: ([], [], [], []) for name in methods}  # poses, q, wall ms, CPU ms
    for t, p0 in starts:
        for name, r in refs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            res = r[t.obj_id].refine(images[t.im_id], p0)
            for lst, v in zip(rec[name], (res.pose, res.score, (time.perf_counter() - w0) * 1e3,
                                          (time.process_time() - c0) * 1e3)):
                lst.append(v)
    load1 = os.getloadavg()
    mean = {k: (np.mean(v[2]), np.mean(v[3])) for k, v in rec.items()}
    ref_pose, ref_q = np.stack(rec["reg-gotrack"][0]), np.asarray(rec["reg-gotrack"][1])
    rows = []
    for name, (poses, q, _, _) in rec.items():
        (w, c), (wf, cf), (w0, c0) = mean[name], mean["reg-flow"], mean["reg-gotrack"]
        d = np.abs(np.stack(poses) - ref_pose)
        diff = (f"{d[:, :3, :3].max():.1e} / {d[:, :3, 3].max():.1e} / {np.abs(np.asarray(q) - ref_q).max():.1e}"
                if name.startswith("reg-gotrack") else "-")
        rows.append([name, f"{w:.0f} / {c:.0f}", f"{w / wf:.2f} / {c / cf:.2f}", f"{w0 / w:.2f} / {c0 / c:.2f}", diff])
    table = markdown_table(["method (one registration)", "ms wall / CPU", "x reg-flow", "reg-gotrack x this",
                            "difference to reg-gotrack: R / t mm / q"], rows)
    prof = cProfile.Profile()
    prof.enable()
    for t, p0 in starts:
        refs["reg-gotrack"][t.obj_id].refine(images[t.im_id], p0)
    prof.disable()
    stages = markdown_table(["reg-gotrack stage (cProfile, cumulative)", "ms per registration", "% of registration"],
                            stage_rows(prof, GOTRACK_STAGES, len(starts)))
    print(f"{len(starts)} registrations ({len(targets)} LM-O dev targets x {GOTRACK_LEVELS} deg = mm), in turn; "
          f"DINOv2 run by reg-gotrack: {dinov2.runtime_path(8).name}; load average {load0[0]:.1f} before, "
          f"{load1[0]:.1f} after (1 min), {os.cpu_count()} cores\n\n{table}\n\n{stages}")
    tmp.cleanup()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per sequence")
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--cache", help="folder for rendered sequences (JPEG), as track_rbot.py's")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    ap.add_argument("--no-cube", action="store_true", help="leave out ViSP's cube video (a ~75 MB download on first use)")
    ap.add_argument("--gotrack", type=int, metavar="N", help="profile GoTrack's registration on N LM-O dev photos instead")
    ap.add_argument("--baseline", metavar="REV", help="--gotrack: also time the gotrack matcher of this commit")
    args = ap.parse_args()
    if args.gotrack:
        return gotrack_profile(args.gotrack, args.baseline)
    seqs = sequences(args.objects.split(","), args.frames, args.cache, not args.no_cube)
    rows, worst, sums, ratio = [], 0.0, np.zeros(6), {}
    for k, (m, cam, f, p0) in seqs.items():
        r = interleaved(k, m, cam, f, p0)
        (pk, wk, ck), (pn, wn, cn), (_, wr, cr) = r["kernels"], r["numpy"], r["rapid"]
        dt = np.abs(pk[:, :3, 3] - pn[:, :3, 3]).max() / m.diameter
        dr = np.abs(pk[:, :3, :3] - pn[:, :3, :3]).max()
        worst = max(worst, dt, dr)
        if k != CUBE:
            sums += [wk, wn, wr, ck, cn, cr]
        else:
            ratio[CUBE] = (wk / wr, ck / cr)
        rows.append([k, f"{wk:.2f} / {ck:.2f}", f"{wn:.2f} / {cn:.2f}", f"{wr:.2f} / {cr:.2f}", f"{wk / wr:.2f} / {ck / cr:.2f}",
                     f"{wn / wr:.2f} / {cn / cr:.2f}", f"{wn / wk:.2f} / {cn / ck:.2f}", f"{dt:.1e} / {dr:.1e}"])
    n = max(len([k for k in seqs if k != CUBE]), 1)
    wk, wn, wr, ck, cn, cr = sums
    ratio["RBOT-like"] = (wk / wr, ck / cr)
    rows.append(["RBOT-like (mean ms)", f"{wk / n:.2f} / {ck / n:.2f}", f"{wn / n:.2f} / {cn / n:.2f}", f"{wr / n:.2f} / {cr / n:.2f}",
                 f"{wk / wr:.2f} / {ck / cr:.2f}", f"{wn / wr:.2f} / {cn / cr:.2f}", f"{wn / wk:.2f} / {cn / ck:.2f}",
                 "identical" if worst == 0 else f"max {worst:.1e}"])
    speed = markdown_table(["sequence", "ours ms (kernels)", "ours ms (NumPy)", "cv2.rapid ms", "ours x rapid (kernels)",
                            "ours x rapid (NumPy)", "kernel speed-up", "pose difference (t / d, R)"], rows)
    # stages of a tracked frame (kernels as installed), one object
    k0 = next(iter(seqs))
    m, cam, f, p0 = seqs[k0]
    prof = cProfile.Profile()
    track(m, cam, f, p0, prof)
    stages = markdown_table(["stage (cProfile, cumulative)", "ms per update", "% of update"],
                            stage_rows(prof, TRACK_STAGES, len(f) - 1))
    # one refinement and one estimate on the first frame
    T0 = perturb_pose(p0, np.random.default_rng(0), 10.0, 10.0)
    refiner = gt.Refiner(m, cam)
    refiner.refine(f[0], T0)  # first use: the viewpoints, the renderer
    res, prof = profiled(refiner.refine, f[0], T0)
    refine = markdown_table(["refinement stage (cProfile, cumulative)", "ms", "% of refine"],
                            stage_rows(prof, REFINE_STAGES, 1))
    refine_ms = [refiner.refine(f[0], T0).timings.get("total", float("nan")) for _ in range(3)]
    box = gt.box_from_pose(m, cam, p0)
    est = gt.PoseEstimator(m, cam)
    est.estimate(f[0], box)  # first use: templates
    t0 = time.perf_counter()
    e, prof = profiled(est.estimate, f[0], box)
    estimate = markdown_table(["estimate stage (cProfile, cumulative)", "ms", "% of estimate"],
                              stage_rows(prof, ESTIMATE_STAGES, 1))
    t0 = time.perf_counter()
    est.estimate(f[0], box)
    est_ms = (time.perf_counter() - t0) * 1e3
    t0, c0 = time.perf_counter(), time.process_time()
    build_sparse_views(m, 1000, 200, 10.0)
    views_s, views_cpu = time.perf_counter() - t0, time.process_time() - c0
    costs = markdown_table(["kernels", "import s", "first calls s", "cached on disk", "process s"], kernel_costs())
    met = lambda ok: "yes" if ok else "no"  # noqa: E731
    goals = [[f"tracker <= 2x cv2.rapid per frame, {k} (wall / CPU)", f"{w:.2f}x / {c:.2f}x", met(max(w, c) <= 2)]
             for k, (w, c) in ratio.items()]
    goals += [["refinement at its defaults <= 100 ms", f"{np.median(refine_ms):.0f} ms", met(np.median(refine_ms) <= 100)],
              ["pose from a box <= 1.5 s per estimate", f"{est_ms / 1e3:.2f} s", met(est_ms <= 1500)],
              ["first use of a mesh (viewpoints) <= 3 s", f"{views_s:.1f} s wall, {views_cpu:.1f} s CPU", met(views_s <= 3)],
              ["same poses with and without the kernels", "identical" if worst == 0 else f"max {worst:.1e}", met(worst == 0)]]
    targets = markdown_table(["target (issue 31)", "measured", "met"], goals)
    notes = [f"Data: track_rbot.py's regular x1 sequences of {', '.join(k for k in seqs if k != CUBE)}, "
             f"{args.frames} frames each (RBOT camera 640x512, JPEG 95)"
             + ("; ViSP's real cube video, 218 grey frames 640x480 (track_real.py, its cv2.rapid settings)"
                if CUBE in seqs else "") + ". Ours: TrackerGoTrack defaults; kernels: gotrack_cv.cues.kernels "
             f"({'numba' if kernels.get() is not None else 'numba missing: both columns are NumPy'}); NumPy: the same "
             "code with the kernels switched off. The three update in turn on every frame; each cell: wall ms / CPU ms "
             "(this process's CPU time, all its threads: less sensitive to other jobs on a shared machine) per update, "
             "mean over the sequence. Times are ratios within this run only.",
             "Pose difference: the largest |difference| over every update of the translation (over the diameter) "
             "and of the rotation matrix's entries between the two paths.",
             f"Refinement from 10 deg / 10 mm off ({k0}, frame 0): {np.median(refine_ms):.0f} ms median of 3 "
             f"(target <= 100 ms); estimate from the box: {est_ms:.0f} ms (target <= 1500 ms), "
             f"{'ok' if e.ok else 'not ok'}.",
             f"First use of a mesh: the sparse viewpoint model ({k0}, 1000 views x 200 lines) builds in "
             f"{views_s:.1f} s wall, {views_cpu:.1f} s CPU (target <= 3 s).",
             f"Install: {install_mb()}."]
    publish(args.doc, HEADING, notes, [speed, targets, f"Stages of a tracked frame ({k0}):\n\n" + stages, refine, estimate,
                                       "Compiled kernels (child processes, one fresh cache folder):\n\n" + costs])


if __name__ == "__main__":
    main()
