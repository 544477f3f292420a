"""Tracking on synthetic RBOT-like sequences (640x512, five variants: four RBOT-like ones and a
domain gap, test images drawn differently from the templates), RBOT protocol.

Every method tracks the same pre-rendered frames: ours (``TrackerGoTrack`` defaults), refine every
frame (:class:`RefineEveryFrame`: GoTrack's model-to-frame registration alone, from the last pose), ``cv2.rapid`` Rapid / GOS / OLS, and a
static tracker that never moves (the floor).  A frame succeeds when translation error < 50 mm and
rotation error < 5 deg.  "With reset": on failure the tracker is re-initialised at that frame's
ground truth and a reset is counted.  "Without reset": one run per sequence, never re-initialised.
Prints markdown tables (results, ours' stage profile, the issue's targets).

    python benchmarks/track_synthetic.py --quick
    python benchmarks/track_synthetic.py --frames 300 --sequences 1 --cache /tmp/track_cache --doc docs/BENCHMARKS.md
    python benchmarks/track_synthetic.py --tune --frames 100 --seed 100   # grid over cv2.rapid settings
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, provenance, write_section  # noqa: E402
from peers import CvRapid, Static  # noqa: E402
from gotrack_cv.data import meshes, synthetic  # noqa: E402
from gotrack_cv.data.domain_gap import GapRenderer  # noqa: E402
from gotrack_cv.data.images import PHOTOS, background  # noqa: E402
from gotrack_cv.app.eval import rbot_step  # noqa: E402
from gotrack_cv.core.metrics import add, auc  # noqa: E402

HEADING = "Tracking, gentle motion (benchmarks/track_synthetic.py)"
VARIANTS = ("regular", "dynamic_light", "noisy", "occlusion", "domain_gap")
# cv2.rapid settings (search lines, search radius px, compute() calls per frame): the best success with
# reset of TUNE_GRID with `--tune --frames 100 --seed 100` (held-out sequences, regular variant).
# Radii >= 8 px or more calls drift faster on these textured objects over cluttered photos.
CLASSICAL = {"cv2.rapid Rapid": (cv2.rapid.Rapid_create, (100, 5, 4)),
             "cv2.rapid GOS": (cv2.rapid.GOSTracker_create, (50, 3, 1)),
             "cv2.rapid OLS": (cv2.rapid.OLSTracker_create, (200, 3, 1))}
TUNE_GRID = [(num, radius, calls) for num in (50, 100, 200) for radius in (3, 5, 8, 12) for calls in (1, 2, 4)]
OURS, REFINE, RAPID, STATIC = "ours", "ours, refine every frame", "cv2.rapid Rapid", "static (floor)"


class RefineEveryFrame:
    """The reference of "no accuracy loss": two registration iterations (``gt.GoTrackRefiner``, no rotated
    hypotheses) from the last pose on every frame; a refinement below the refiner's ``min_q`` or out
    of view is a failure (ok False, the last good pose kept)."""

    def __init__(self, model, camera, iterations: int = 2):
        self.model, self.camera, self.iterations = model, camera, iterations
        self.refiner = gt.GoTrackRefiner.create(model, camera, gt.GoTrackRefiner.Params(hypotheses_deg=0.0))

    def init(self, bgr, pose):
        self.pose, self.stats = np.asarray(pose, float).copy(), gt.TrackerStats()
        return True

    def update(self, bgr):
        t0 = time.perf_counter()
        res = self.refiner.refine(bgr, self.pose, self.iterations)
        self.stats.registrations += 1
        self.stats.frames += 1
        self.stats.add("refine", (time.perf_counter() - t0) * 1e3)
        ok = res.score >= self.refiner.params.min_q and self.model.in_view(res.pose, self.camera)
        if ok:
            self.pose = res.pose
        return bool(ok), self.pose.copy()


def objects():
    return {"box": meshes.textured_box(), "blob 20k": meshes.textured_blob(triangles=20000)}


def make_methods(model, camera):
    """name -> factory of a fresh tracker (one per pass) with ``init(bgr, pose)`` / ``update(bgr)``."""
    methods = {OURS: lambda: gt.TrackerGoTrack.create(model, camera),
               REFINE: lambda: RefineEveryFrame(model, camera)}
    methods.update({name: (lambda f=f, s=s: CvRapid(f, model, camera, *s)) for name, (f, s) in CLASSICAL.items()})
    methods[STATIC] = Static
    return methods


def gap_frames(model, camera, n, seed):
    """A smooth trajectory drawn with a domain gap (:mod:`gotrack_cv.data.domain_gap`: test images drawn
    differently from the templates); the gap renderer's random draws (colour jitter, light, clutter)
    repeat every frame, so the scene stays the same while the object moves."""
    poses = synthetic.smooth_trajectory(model, camera, n, seed)
    bg = background(camera.width, camera.height, seed, name=PHOTOS[seed % 9])
    scene = GapRenderer(model, camera, seed=seed)
    for i, T in enumerate(poses):
        scene.rng = np.random.default_rng(seed)
        yield scene.frame(T, bg, index=i)


def load_sequence(model, camera, name, variant, n, seed, cache):
    """(images N x H x W x 3 uint8, poses N x 4 x 4), rendered once (optionally cached as .npy)."""
    path = cache and Path(cache) / f"{name.replace(' ', '_')}_{variant}_{seed}_{n}"
    if path and (path / "poses.npy").exists():
        return np.load(path / "bgr.npy"), np.load(path / "poses.npy")
    gen = gap_frames(model, camera, n, seed) if variant == "domain_gap" else \
        synthetic.make_sequence(model, camera, n, seed, variant)
    frames = list(tqdm(gen, total=n, leave=False, desc=f"render {name} {variant} #{seed}"))
    bgr, poses = np.stack([f.bgr for f in frames]), np.stack([f.pose for f in frames])
    if path:
        path.mkdir(parents=True, exist_ok=True)
        np.save(path / "bgr.npy", bgr), np.save(path / "poses.npy", poses)
    return bgr, poses


def error_vector(pose, gt_pose):
    """(translation error vector mm, rotation error vector deg: rotvec of R_est R_gt^T)."""
    return pose[:3, 3] - gt_pose[:3, 3], np.degrees(cv2.Rodrigues(pose[:3, :3] @ gt_pose[:3, :3].T)[0].ravel())


def run_pass(tracker, bgr, poses, reset, bar):
    """Track frames 1..N-1 from the ground truth at frame 0; per-frame records."""
    tracker.init(bgr[0], poses[0])
    ours = isinstance(tracker, (gt.TrackerGoTrack, RefineEveryFrame))
    rec = dict(success=[], ok=[], ms=[], registered=[], add_pose=[], reset_before=[], resets=0)
    fresh = True  # no reset between this frame and the previous one
    for img, T in zip(bgr[1:], poses[1:]):
        regs = tracker.stats.registrations if ours else 0
        step = rbot_step(tracker, img, T, reset=reset)  # the RBOT rule of gotrack_cv.app.eval (5 cm / 5 deg)
        rec["ms"].append(step.seconds * 1e3)
        rec["success"].append(step.success), rec["ok"].append(step.ok), rec["add_pose"].append(step.pose)
        rec["registered"].append(ours and tracker.stats.registrations > regs)  # init (a reset) registers nothing
        rec["reset_before"].append(not fresh)
        fresh = not step.reset
        rec["resets"] += int(step.reset)
        bar.update()
    if ours:
        rec["stage_ms"], rec["frames"] = dict(tracker.stats.stage_ms), tracker.stats.frames
    return rec


def jitter(rec, poses):
    """Mean |e_i - e_{i-1}| of the pose error vector (mm, deg) over consecutive successful frames
    with no reset between them."""
    e = [error_vector(p, T) for p, T in zip(rec["add_pose"], poses[1:])]
    s = rec["success"]
    return [(np.linalg.norm(e[i][0] - e[i - 1][0]), np.linalg.norm(e[i][1] - e[i - 1][1]))
            for i in range(1, len(e)) if s[i] and s[i - 1] and not rec["reset_before"][i]]


def evaluate(methods, seqs, points, bar):
    """Runs every method (``methods[object][name]``: tracker factory) on every sequence
    ``(object, bgr, poses)``, with and without reset; returns name -> summary.  When the with-reset
    pass needed no reset, the without-reset pass is the same run (the trackers are deterministic)
    and is not repeated."""
    out = {}
    for name in next(iter(methods.values())):
        acc = dict(success=[], resets=0, success_nr=[], until=[], add=[], ms=[], registered=[], ok=[], jit=[],
                   stage_ms={}, frames=0, f2f_ms=[])
        for model_key, bgr, poses in seqs:
            make = methods[model_key][name]
            r = run_pass(make(), bgr, poses, True, bar)
            nr = r if r["resets"] == 0 else run_pass(make(), bgr, poses, False, bar)
            if nr is r:
                bar.update(len(bgr) - 1)
            acc["success"] += r["success"]
            acc["resets"] += r["resets"]
            acc["success_nr"] += nr["success"]
            first = int(np.argmin(nr["success"])) if not all(nr["success"]) else len(nr["success"])
            acc["until"] += [i < first for i in range(len(nr["success"]))]
            acc["add"] += [add(p, T, points[model_key]) for p, T in zip(nr["add_pose"], poses[1:])]
            acc["ms"] += r["ms"]
            acc["registered"] += r["registered"]
            acc["ok"] += [o == s for o, s in zip(r["ok"], r["success"])]
            acc["jit"] += jitter(r, poses)
            acc["f2f_ms"] += [m for m, g in zip(r["ms"], r["registered"]) if not g]
            for k, v in r.get("stage_ms", {}).items():
                acc["stage_ms"][k] = acc["stage_ms"].get(k, 0.0) + v
            acc["frames"] += r.get("frames", 0)
        jit = np.array(acc["jit"]).reshape(-1, 2)
        ours = name in (OURS, REFINE)
        out[name] = dict(
            frames=len(acc["success"]), success=100 * np.mean(acc["success"]), resets=acc["resets"],
            success_nr=100 * np.mean(acc["success_nr"]), until=100 * np.mean(acc["until"]),
            add_auc=auc(acc["add"], 100.0), ms_mean=float(np.mean(acc["ms"])), ms_median=float(np.median(acc["ms"])),
            f2f_ms=float(np.mean(acc["f2f_ms"])) if ours and acc["f2f_ms"] else None,
            reg_share=100 * np.mean(acc["registered"]) if ours else None,
            jitter_mm=float(jit[:, 0].mean()) if len(jit) else None,
            jitter_deg=float(jit[:, 1].mean()) if len(jit) else None,
            ok_agree=100 * np.mean(acc["ok"]) if ours else None,
            stage_ms={k: v / max(acc["frames"], 1) for k, v in acc["stage_ms"].items()})
    return out


def fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def results_table(results):
    rows = []
    for variant, res in results.items():
        rapid = res[RAPID]["ms_mean"]
        for name, r in res.items():
            rows.append([variant, name, fmt(r["success"]), r["resets"], fmt(r["success_nr"]), fmt(r["until"]),
                         fmt(r["add_auc"]), fmt(r["ms_mean"], ".2f"), fmt(r["ms_median"], ".2f"),
                         fmt(r["f2f_ms"], ".2f"),
                         fmt(r["ms_mean"] / rapid, ".2f"), fmt(r["reg_share"]), fmt(r["jitter_mm"], ".2f"),
                         fmt(r["jitter_deg"], ".2f"), fmt(r["ok_agree"])])
    return markdown_table(["variant", "method", "success w/ reset %", "resets", "success w/o reset %",
                           "w/o reset until 1st failure %", "ADD AUC", "ms mean", "ms median", "ms f2f-only updates",
                           "x Rapid", "reg %", "jitter mm", "jitter deg", "ok=success %"], rows)


def stage_table(results):
    stages = ("f2f_flow", "edges", "f2f_fit", "seed", "m2f", "reacquire")
    rows = [[v, *(fmt(res[OURS]["stage_ms"].get(k, 0.0), ".2f") for k in stages),
             fmt(sum(res[OURS]["stage_ms"].values()), ".2f"), fmt(res[OURS]["ms_mean"], ".2f")]
            for v, res in results.items()]
    return markdown_table(["variant", *stages, "sum of stages", "measured update"], rows)


def target_table(results):
    def row(target, values, met):
        return [target, " / ".join(values), "yes" if met else "no"]

    vs = list(results)
    o = {v: results[v][OURS] for v in vs}
    peer = {v: min((r["resets"], n) for n, r in results[v].items() if n.startswith("cv2.rapid")) for v in vs}
    rows = [row("success with reset >= 99 %", [fmt(o[v]["success"]) for v in vs],
                all(o[v]["success"] >= 99 for v in vs)),
            row("success without reset >= 95 %", [fmt(o[v]["success_nr"]) for v in vs],
                all(o[v]["success_nr"] >= 95 for v in vs)),
            row("resets <= 1/3 of the best classical peer's (ours : peer)",
                [f"{o[v]['resets']} : {peer[v][0]} ({peer[v][1]})" for v in vs],
                all(3 * o[v]["resets"] <= peer[v][0] for v in vs)),
            row("mean update <= 1 ms on f2f-only updates", [fmt(o[v]["f2f_ms"], ".2f") for v in vs],
                all(o[v]["f2f_ms"] is not None and o[v]["f2f_ms"] <= 1 for v in vs)),
            row("mean update <= 2 ms incl. registrations", [fmt(o[v]["ms_mean"], ".2f") for v in vs],
                all(o[v]["ms_mean"] <= 2 for v in vs)),
            row("mean update <= cv2.rapid Rapid's in this run (ratio)",
                [fmt(o[v]["ms_mean"] / results[v][RAPID]["ms_mean"], ".2f") for v in vs],
                all(o[v]["ms_mean"] <= results[v][RAPID]["ms_mean"] for v in vs))]
    if "regular" in results:
        rows.append(row("registrations <= 1 in 10 updates on regular (reg %)", [fmt(o["regular"]["reg_share"])],
                        o["regular"]["reg_share"] <= 10))
    ref = {v: results[v][REFINE] for v in vs}
    rows.append(row("no accuracy loss vs refine every frame (success w/ reset, ADD AUC: ours vs refine)",
                    [f"{fmt(o[v]['success'])} vs {fmt(ref[v]['success'])}, "
                     f"{fmt(o[v]['add_auc'])} vs {fmt(ref[v]['add_auc'])}"
                     for v in vs],
                    all(o[v]["success"] >= ref[v]["success"] and o[v]["add_auc"] >= ref[v]["add_auc"] for v in vs)))
    return markdown_table(["target", " / ".join(vs), "met"], rows)


def sequences(objs, camera, variant, args):
    return [(k, *load_sequence(m, camera, k, variant, args.frames, args.seed + 10 * i + s, args.cache))
            for i, (k, m) in enumerate(objs.items()) for s in range(args.sequences)]


def tune(objs, camera, args):
    """Grid over (search lines, radius px, calls) per cv2.rapid tracker: with-reset pass, regular variant."""
    seqs = sequences(objs, camera, "regular", args)
    bar = tqdm(total=len(CLASSICAL) * len(TUNE_GRID) * sum(len(b) - 1 for _, b, _ in seqs), desc="tune", unit="upd")
    rows = []
    for name, (factory, _) in CLASSICAL.items():
        for s in TUNE_GRID:
            runs = [run_pass(CvRapid(factory, objs[k], camera, *s), b, p, True, bar) for k, b, p in seqs]
            rows.append([name, *s, fmt(100 * np.mean(sum((r["success"] for r in runs), []))),
                         sum(r["resets"] for r in runs), fmt(np.mean(sum((r["ms"] for r in runs), [])), ".2f")])
    static = [run_pass(Static(), b, p, True, bar) for _, b, p in seqs]
    rows.append([STATIC, "-", "-", "-", fmt(100 * np.mean(sum((r["success"] for r in static), []))),
                 sum(r["resets"] for r in static), "-"])
    bar.close()
    print(markdown_table(["tracker", "search lines", "radius px", "calls", "success w/ reset %", "resets", "ms"], rows))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per sequence")
    ap.add_argument("--sequences", type=int, default=1, help="sequences per object and variant")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", help="folder for rendered sequences (.npy), reused across runs")
    ap.add_argument("--quick", action="store_true", help="box only, 20 frames, smoke test")
    ap.add_argument("--tune", action="store_true", help="grid over the cv2.rapid settings instead")
    ap.add_argument("--json", help="write all numbers to this file")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # decimation warns on stdout (UVs dropped)
    objs = objects()
    if args.quick:
        args.frames, args.sequences, objs = 20, 1, {"box": objs["box"]}
    camera = synthetic.rbot_camera()
    if args.tune:
        return tune(objs, camera, args)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    points = {k: m.sample_points(1000) for k, m in objs.items()}
    methods = {k: make_methods(m, camera) for k, m in objs.items()}
    names = list(methods[next(iter(objs))])
    prov = provenance()
    t0 = time.perf_counter()
    seqs = {v: sequences(objs, camera, v, args) for v in variants}  # all rendered before any timing
    t1 = time.perf_counter()
    results = {}
    for variant in variants:
        bar = tqdm(total=2 * len(names) * sum(len(b) - 1 for _, b, _ in seqs[variant]), desc=f"track {variant}",
                   unit="upd")
        results[variant] = evaluate(methods, seqs[variant], points, bar)
        bar.close()
    wall = dict(render_s=t1 - t0, track_s=time.perf_counter() - t1)
    body = "\n".join([
        f"- Command: `{prov['command']}`",
        f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`; wall: "
        f"rendering {wall['render_s']:.0f} s (~0 when read from `--cache`), tracking {wall['track_s'] / 60:.1f} "
        "min. The machine is shared with other jobs: compare times only as ratios within this run.",
        f"- Data: `make_sequence` ({camera.width}x{camera.height}, RBOT camera, real photo backgrounds), objects "
        + ", ".join(f"{k} ({m.diameter:.0f} mm, {len(m.faces)} triangles)" for k, m in objs.items())
        + f"; {args.sequences} sequence(s) x {args.frames} frames per object and variant, "
        "~2 deg and 1% of the diameter of motion per frame. All frames are rendered before tracking; "
        "times are wall ms per `update()` call.",
        "- Success: translation error < 50 mm and rotation error < 5 deg (`gotrack_cv.app.eval.rbot_step`). With reset: "
        "re-init at the failed frame's ground truth (a reset). Without reset: one run, never re-initialised; "
        "'until 1st failure' = share of frames before the first failure. ADD AUC (0-100 mm) on the "
        "without-reset run. Jitter: mean |e_i - e_(i-1)| of the pose error vector (translation t_est - t_gt "
        "in mm; rotation: rotation vector of R_est R_gt^T in deg) over consecutive successful frames of the "
        "with-reset run. reg %: updates that ran a model-to-frame registration. ok=success %: updates whose "
        "`ok` equals the success criterion. x Rapid: mean ms / cv2.rapid Rapid's mean ms.",
        "- cv2.rapid (search lines, radius px, one-iteration compute() calls per frame), on a <= 2k-triangle "
        "mesh: " + ", ".join(f"{n} {s}" for n, (_, s) in CLASSICAL.items())
        + " (picked with `--tune --frames 100 --seed 100`: held-out sequences, regular variant).",
        "", results_table(results), "",
        "Ours, mean ms per update by stage (f2f_flow: Lucas-Kanade; edges: silhouette-edge cue set-up; "
        "f2f_fit: point and edge fit; seed: new points; m2f: registration steps; reacquire: lost updates), "
        "and the update time measured around the call:", "",
        stage_table(results), "", "Targets (ours):", "", target_table(results)])
    print(body)
    if args.doc:
        write_section(args.doc, HEADING, body)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(provenance=prov, **wall, frames=args.frames,
                                                   sequences=args.sequences, results=results), indent=1))


if __name__ == "__main__":
    main()
