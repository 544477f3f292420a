"""THE tracking benchmark: RBOT-like motion (gotrack_cv.data.motion), RBOT's protocol.

Sequences move like RBOT's (mean 6.35 mm and 2.2 deg per frame at 450-650 mm, ~3 bursts per 200
frames peaking at 15 mm / 5 deg; a x2 set) over drifting real photos, in RBOT's variants (regular,
dynamic light, noisy, occlusion by a hand-like occluder) and the domain gap, on the RBOT camera
(640x512), with small (LM-O ape, duck), large (LM-O driller), textured and untextured (grey) objects.
Every frame goes through JPEG (quality 95) as a camera stream would.  Every method tracks the same
frames: ours (``TrackerGoTrack`` defaults), ``cv2.rapid`` Rapid (the classical peer, settings of
track_synthetic.py) and a static tracker that never moves (the floor).

Success: translation error < 5 cm and rotation error < 5 deg (``gotrack_cv.app.eval.rbot_step``).
With reset: on failure the tracker is re-initialised at that frame's ground truth (a reset).
Without reset: one run, never re-initialised.  ok=success and the score's AUROC (score ranking
successful above failed frames) pool ours' updates of both runs.

    python benchmarks/track_rbot.py --quick                 # ~5 min: 3 objects x 60 frames
    python benchmarks/track_rbot.py --cache /tmp/rbot_cache --doc docs/BENCHMARKS.md   # full: 5 objects x 200 frames
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, provenance, write_section  # noqa: E402
from peers import CvRapid, Static  # noqa: E402
from real_data import lmo_models  # noqa: E402
from refine_real import auroc  # noqa: E402
from gotrack_cv.app.eval import rbot_step  # noqa: E402
from gotrack_cv.data import motion, synthetic  # noqa: E402

HEADING = "Tracking under RBOT-like motion (benchmarks/track_rbot.py)"
OURS, RAPID, STATIC = "ours", "cv2.rapid Rapid", "static (floor)"
RAPID_SETTINGS = (100, 5, 4)  # search lines, radius px, calls (benchmarks/track_synthetic.py's tuned Rapid)
FULL_OBJECTS = ("ape", "duck", "driller", "ape grey", "driller grey")
QUICK_OBJECTS = ("ape", "duck grey", "driller")
LMO_IDS = {"ape": 1, "duck": 9, "driller": 8}


def objects(names):
    """name -> ObjectModel (mm): LM-O meshes; " grey" drops their colours (an untextured object,
    drawn and tracked grey)."""
    lmo = lmo_models()
    out = {}
    for n in names:
        m = lmo[LMO_IDS[n.split()[0]]]
        if n.endswith("grey"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = gt.ObjectModel(m.vertices, m.faces, name=n)
        out[n] = m
    return out


def load_sequence(model, camera, name, variant, n, seed, speed, cache):
    """(frames [N] BGR uint8 after a JPEG round trip, poses (N, 4, 4)); cached as JPEG files."""
    path = cache and Path(cache) / f"{name.replace(' ', '_')}_{variant}_x{speed:g}_{seed}_{n}"
    if path and (path / "poses.npy").exists():
        return read_stream(path, n)
    gen = motion.rbot_sequence(model, camera, n, seed, variant, motion.MotionParams(speed=speed))
    frames, poses, _ = jpeg_stream(gen, n, path, f"render {name} {variant} x{speed:g}")
    return frames, poses


def jpeg_stream(gen, n, path, desc):
    """The frames of ``gen`` (:class:`gotrack_cv.data.synthetic.Frame`) through JPEG (quality 95),
    as a camera stream would: (BGR frames [N], their poses (N, 4, 4), their ``meta`` dicts); also
    written to the folder ``path`` (JPEG files and poses.npy, :func:`read_stream`) when given."""
    frames, poses, metas = [], [], []
    for f in tqdm(gen, total=n, leave=False, desc=desc):
        buf = cv2.imencode(".jpg", f.bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1]
        frames.append(cv2.imdecode(buf, cv2.IMREAD_COLOR))
        poses.append(f.pose)
        metas.append(f.meta)
        if path:
            path.mkdir(parents=True, exist_ok=True)
            (path / f"{f.index:04d}.jpg").write_bytes(buf.tobytes())
    poses = np.stack(poses)
    if path:
        np.save(path / "poses.npy", poses)
    return frames, poses, metas


def read_stream(path, n):
    """(frames, poses) that :func:`jpeg_stream` wrote to ``path``."""
    return [cv2.imread(str(path / f"{i:04d}.jpg")) for i in range(n)], np.load(path / "poses.npy")


def make_methods(model, camera, ours_params=None):
    """name -> factory of a fresh tracker with ``init(bgr, pose)`` / ``update(bgr)``."""
    return {OURS: lambda: gt.TrackerGoTrack.create(model, camera, ours_params),
            RAPID: lambda: CvRapid(cv2.rapid.Rapid_create, model, camera, *RAPID_SETTINGS),
            STATIC: Static}


def run_pass(tracker, frames, poses, reset):
    """Track frames 1..N-1 from the ground truth at frame 0: per-frame success, ok, score, ms."""
    tracker.init(frames[0], poses[0])
    rec = dict(success=[], ok=[], score=[], ms=[], resets=0, features=[])
    for img, T in zip(frames[1:], poses[1:]):
        s = rbot_step(tracker, img, T, reset=reset)
        if getattr(tracker, "last_event", "lost") != "lost" and hasattr(tracker, "health"):
            rec["features"].append([*tracker.health.features(), s.success])  # tracked frames, for --calibrate
        rec["success"].append(s.success), rec["ok"].append(s.ok), rec["score"].append(s.score)
        rec["ms"].append(s.seconds * 1e3)
        rec["resets"] += int(s.reset)
    if isinstance(tracker, gt.TrackerGoTrack):
        rec["stage_ms"] = {k: v / max(tracker.stats.frames, 1) for k, v in tracker.stats.stage_ms.items()}
    return rec


def evaluate(methods, frames, poses):
    """name -> (with-reset record, without-reset record)."""
    out = {}
    for name, make in methods.items():
        r = run_pass(make(), frames, poses, True)
        out[name] = (r, r if r["resets"] == 0 else run_pass(make(), frames, poses, False))
    return out


def summarise(runs):
    """Summary of a list of (with-reset, without-reset) record pairs of one method."""
    wr = [r for r, _ in runs]
    nr = [n for _, n in runs]
    cat = lambda recs, k: sum((r[k] for r in recs), [])  # noqa: E731
    ok = cat(wr, "ok") + cat(nr, "ok")
    succ = cat(wr, "success") + cat(nr, "success")
    stage = {}
    for r in wr:
        for k, v in r.get("stage_ms", {}).items():
            stage[k] = stage.get(k, 0.0) + v / len(wr)
    return dict(frames=len(cat(wr, "success")), success=100 * np.mean(cat(wr, "success")),
                resets=sum(r["resets"] for r in wr), success_nr=100 * np.mean(cat(nr, "success")),
                ok_agree=100 * np.mean(np.array(ok) == np.array(succ)),
                auroc=auroc(cat(wr, "score") + cat(nr, "score"), succ),
                ms=float(np.mean(cat(wr, "ms"))), stage_ms=stage)


def calibrate(features) -> str:
    """Logistic regression (IRLS, a little ridge) of success on the loss detector's features
    (edge, region, points, drop) of ours' tracked frames: the weights and bias of
    ``gotrack_cv.tracking.health.LossParams``."""
    F = np.asarray(features, float)
    X, y = np.hstack([F[:, :4], np.ones((len(F), 1))]), F[:, 4]
    w = np.zeros(5)
    for _ in range(50):
        p = 1 / (1 + np.exp(-X @ w))
        H = X.T @ (X * (p * (1 - p))[:, None]) + 1e-3 * np.eye(5)
        w -= np.linalg.solve(H, X.T @ (p - y) + 1e-3 * w)
    p = 1 / (1 + np.exp(-X @ w))
    names = ("edge", "region", "points", "drop")
    return (f"{len(F)} tracked frames, {100 * y.mean():.1f} % successful: weights "
            + ", ".join(f"{n} {v:.2f}" for n, v in zip(names, w)) + f", bias {w[4]:.2f}; "
            f"ok=success {100 * np.mean((p >= 0.5) == (y > 0)):.1f} %; feature AUROCs "
            + ", ".join(f"{n} {fmt(auroc(F[:, k] * (-1 if n == 'drop' else 1), y > 0), '.3f')}"
                        for k, n in enumerate(names)) + f", model {fmt(auroc(p, y > 0), '.3f')}")


def fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def table(rows_by_key, keys_header):
    rows = []
    for key, res in rows_by_key.items():
        rapid = res[RAPID]["ms"]
        for name, s in res.items():
            ours = name == OURS
            rows.append([*key, name, fmt(s["success"]), s["resets"], fmt(s["success_nr"]),
                         fmt(s["ok_agree"]) if ours else "-", fmt(s["auroc"], ".3f") if ours else "-",
                         fmt(s["ms"], ".2f"), fmt(s["ms"] / rapid, ".2f") if name != STATIC else "-"])
    return markdown_table([*keys_header, "method", "success w/ reset %", "resets", "success w/o reset %",
                           "ok=success %", "score AUROC", "ms mean", "x cv2.rapid"], rows)


def targets(total, total2):
    o, o2, r = total[OURS], total2.get(OURS), total[RAPID]

    def row(t, v, met):
        return [t, v, "yes" if met else "no"]

    rows = [row("with reset >= 98 %", fmt(o["success"]), o["success"] >= 98),
            row("without reset >= 85 %", fmt(o["success_nr"]), o["success_nr"] >= 85)]
    if o2:
        rows += [row("x2 motion with reset >= 96 %", fmt(o2["success"]), o2["success"] >= 96),
                 row("x2 motion without reset >= 75 %", fmt(o2["success_nr"]), o2["success_nr"] >= 75)]
    rows += [row("ok = success on >= 95 % of frames", fmt(o["ok_agree"]), o["ok_agree"] >= 95),
             row("score AUROC >= 0.95", fmt(o["auroc"], ".3f"), (o["auroc"] or 0) >= 0.95),
             row("mean ms <= 1.5x cv2.rapid (this run)", f"{o['ms']:.2f} / {r['ms']:.2f} = {o['ms'] / r['ms']:.2f}x",
                 o["ms"] <= 1.5 * r["ms"])]
    return markdown_table(["target (issue 18)", "ours", "met"], rows)


def stage_table(total):
    st = total[OURS]["stage_ms"]
    keys = sorted(st, key=lambda k: -st[k])
    return markdown_table(["stage", *keys, "sum", "measured update"],
                          [["ms per update", *(fmt(st[k], ".2f") for k in keys), fmt(sum(st.values()), ".2f"),
                            fmt(total[OURS]["ms"], ".2f")]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200, help="frames per sequence")
    ap.add_argument("--objects", default=",".join(FULL_OBJECTS))
    ap.add_argument("--variants", default=",".join(motion.MOTION_VARIANTS))
    ap.add_argument("--x2", default="regular,occlusion", help="variants also run with x2 motion ('' for none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", help="folder for rendered sequences (JPEG), reused across runs")
    ap.add_argument("--quick", action="store_true", help=f"{', '.join(QUICK_OBJECTS)}; 60 frames; x2 on regular")
    ap.add_argument("--json", help="write all numbers to this file")
    ap.add_argument("--render-only", action="store_true", help="fill --cache with the sequences, track nothing")
    ap.add_argument("--calibrate", action="store_true", help="also fit the loss detector's weights on ours' frames")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    if args.quick:
        args.frames, args.objects, args.x2 = 60, ",".join(QUICK_OBJECTS), "regular"
    objs = objects([s.strip() for s in args.objects.split(",") if s.strip()])
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    x2 = [v.strip() for v in args.x2.split(",") if v.strip()]
    camera = synthetic.rbot_camera()
    jobs = [(k, v, 1.0) for k in objs for v in variants] + [(k, v, 2.0) for k in objs for v in x2]
    prov = provenance()
    t0 = time.perf_counter()
    per, stats = {}, []
    for i, (k, v, speed) in enumerate(jobs):
        seed = args.seed + 100 * list(objs).index(k) + 10 * motion.MOTION_VARIANTS.index(v) + int(speed)
        frames, poses = load_sequence(objs[k], camera, k, v, args.frames, seed, speed, args.cache)
        stats.append(motion.motion_stats(poses, objs[k].center) | dict(speed=speed))
        if args.render_only:
            continue
        t1 = time.perf_counter()
        per[(k, v, speed)] = evaluate(make_methods(objs[k], camera), frames, poses)
        o = per[(k, v, speed)][OURS]
        print(f"[{i + 1}/{len(jobs)}] {k} {v} x{speed:g}: ours {100 * np.mean(o[0]['success']):.1f} % "
              f"({o[0]['resets']} resets) / {100 * np.mean(o[1]['success']):.1f} % w/o reset, "
              f"rapid {100 * np.mean(per[(k, v, speed)][RAPID][0]['success']):.1f} %; "
              f"{time.perf_counter() - t1:.0f} s", flush=True)
    wall = time.perf_counter() - t0
    if args.render_only:
        return
    names = list(next(iter(per.values())))

    def group(keyf, speed):
        out = {}
        for (k, v, s), res in per.items():
            if s == speed:
                out.setdefault(keyf(k, v), {n: [] for n in names})
                for n in names:
                    out[keyf(k, v)][n].append(res[n])
        return {key: {n: summarise(r) for n, r in d.items()} for key, d in out.items()}

    by_obj_var = group(lambda k, v: (k, v), 1.0)
    by_obj = group(lambda k, v: (k,), 1.0)
    by_var = group(lambda k, v: (v,), 1.0)
    total = group(lambda k, v: ("all",), 1.0)[("all",)]
    x2_rows = group(lambda k, v: (k, v), 2.0)
    total2 = group(lambda k, v: ("all",), 2.0).get(("all",), {})
    st1 = [s for s in stats if s["speed"] == 1.0]
    body = "\n".join([
        f"- Command: `{prov['command']}`",
        f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`; wall {wall / 60:.1f} min "
        "(rendering included unless read from `--cache`). The machine is shared: compare times only as ratios "
        "within this run.",
        f"- Data: `gotrack_cv.data.motion.rbot_sequence`, RBOT camera 640x512, {args.frames} frames per sequence, "
        "one sequence per object, variant and speed; objects "
        + ", ".join(f"{k} ({m.diameter:.0f} mm{', grey' if k.endswith('grey') else ''})" for k, m in objs.items())
        + f". Measured motion of the x1 sequences: {np.mean([s['trans_mean'] for s in st1]):.2f} mm and "
        f"{np.mean([s['rot_mean'] for s in st1]):.2f} deg per frame (max {max(s['trans_max'] for s in st1):.1f} mm, "
        f"{max(s['rot_max'] for s in st1):.1f} deg) at {np.mean([s['distance_mean'] for s in st1]):.0f} mm. "
        "Frames pass through JPEG (quality 95).",
        "- Success: < 5 cm and < 5 deg (RBOT). With reset: re-init at the failed frame's ground truth. Without "
        "reset: one run. ok=success %, score AUROC: ours' updates of both runs pooled. ms: wall per update() of "
        "the with-reset run; x cv2.rapid: ratio of means in this run. cv2.rapid Rapid: "
        f"{RAPID_SETTINGS} (search lines, radius px, calls) on a <= 2k-triangle mesh.",
        "", "All objects and variants (x1 motion):", "", table({("all",): total}, ["set"]),
        "", "Targets:", "", targets(total, total2),
        "", "By variant:", "", table(by_var, ["variant"]),
        "", "By object:", "", table(by_obj, ["object"]),
        "", "By object and variant:", "", table(by_obj_var, ["object", "variant"]),
        *(["", "x2 motion:", "", table(x2_rows, ["object", "variant"])] if x2_rows else []),
        "", "Ours, mean ms per update by stage (x1, with-reset runs):", "", stage_table(total)])
    if args.calibrate:
        feats = [f for res in per.values() for rec in res[OURS] for f in rec["features"]]
        body += "\n\nLoss detector calibration on these runs: " + calibrate(feats)
    print(body)
    if args.doc:
        write_section(args.doc, HEADING, body)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(provenance=prov, wall_s=wall, stats=stats, results={
            " / ".join(map(str, k)): {n: summarise([res[n]]) for n in names} for k, res in per.items()}),
            indent=1, default=float))


if __name__ == "__main__":
    main()
