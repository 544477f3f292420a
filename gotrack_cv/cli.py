"""``gotrack-cv``: command-line front door of gotrack_cv.

    gotrack-cv demo                       # generated sequence -> ./gotrack_demo/ (video, PNGs, poses.json)
    gotrack-cv track  --mesh M --camera C (--video V | --frames DIR) --init-pose P [--out poses.jsonl] [--overlay o.mp4]
    gotrack-cv refine --mesh M --camera C --image I --pose P [--out refined.json] [--overlay o.png]
    gotrack-cv eval   SCENE_OR_SPLIT_DIR (--mesh M | --models DIR) [--mode track|refine]
    gotrack-cv info

Pose files (``--init-pose``, ``--pose``) are JSON in any of these forms, model->camera, OpenCV
axes, translation in mesh units (see :mod:`gotrack_cv.geometry`):

* a 4x4 (or 3x4) nested list, or ``{"pose": 4x4}``;
* ``{"R": 3x3 or 9 row-major, "t": 3}`` (also BOP's ``{"cam_R_m2c", "cam_t_m2c"}``);
* ``{"rvec": 3 (Rodrigues, rad), "tvec": 3}`` as used by ``cv2.solvePnP``.

Camera files (``--camera``): ``{"K": 3x3 or 9, "width", "height", "dist"?}`` or a BOP
``camera.json`` (``fx, fy, cx, cy, width, height``).

Bad input (missing or malformed files, a camera that does not match the frames, an unreadable
video) prints one line ``gotrack-cv: error: <file>: <problem>`` on stderr and exits with status 2;
``--debug`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

from .files import need_file
from .io import FrameSource, load_camera, load_mesh, load_pose, pose_to_json

EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 1  # results incomplete: eval tasks failed every try, or a video ended early (corrupt)


class CliError(Exception):
    """Bad input detected by the CLI itself: the message is printed as is."""


# ---------------------------------------------------------------------------------------------
# helpers shared by the commands
# ---------------------------------------------------------------------------------------------
def _check_size(img, camera, source: str, camera_path) -> None:
    h, w = img.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise CliError(f"{source}: frame size {w}x{h} does not match the camera's {camera.width}x{camera.height} "
                       f"({camera_path})")


def _backend_spec(kind: str, name: str, model=None):
    """(name, kwargs) of a ``--flow`` or ``--matcher`` choice (``kind``), checked against the
    registry; ``model`` is the ONNX file for the ``onnx`` backends."""
    from .flow import available_flows
    from .matchers import available_matchers

    available = available_flows() if kind == "flow" else available_matchers()
    if name not in available:
        raise CliError(f"--{kind}: unknown {kind} {name!r}; available: {', '.join(available)}")
    if model is not None:
        need_file(model, f"{kind} model")
        return name, dict(model=str(model))
    if name == "onnx":
        raise CliError(f"--{kind} onnx needs --{kind}-model PATH.onnx (see models/README.md)")
    return name, {}


def _tracker(model, camera, args):
    from .refine import Refiner
    from .track import TrackerGoTrack

    flow, fkw = _backend_spec("flow", args.flow, getattr(args, "flow_model", None))
    matcher, mkw = _backend_spec("matcher", args.matcher, getattr(args, "matcher_model", None))
    params = TrackerGoTrack.Params(flow=flow, flow_kwargs=fkw,
                                   refiner=Refiner.Params(matcher=matcher, matcher_kwargs=mkw))
    return TrackerGoTrack.create(model, camera, params)


def _refiner(model, camera, args, **kw):
    from .refine import Refiner

    matcher, mkw = _backend_spec("matcher", args.matcher, getattr(args, "matcher_model", None))
    return Refiner.create(model, camera, Refiner.Params(matcher=matcher, matcher_kwargs=mkw, **kw))


def _progress(iterable, total=None, desc=""):
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (logs, CI)
    return tqdm(iterable, total=total, desc=desc, unit="frame", disable=None, leave=False, dynamic_ncols=True)


def _mkparent(path):
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise CliError(f"{path}: output folder {parent} does not exist")


# ---------------------------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------------------------
def cmd_demo(args) -> int:
    from .demo import DemoParams, describe, run_demo

    if args.frames < 2:
        raise CliError(f"--frames: need at least 2 frames, got {args.frames}")
    flow, fkw = _backend_spec("flow", args.flow, getattr(args, "flow_model", None))
    matcher, mkw = _backend_spec("matcher", args.matcher, getattr(args, "matcher_model", None))
    params = DemoParams(frames=args.frames, seed=args.seed, background=args.background, init_rot_deg=args.init_rot_deg,
                        init_trans=args.init_trans, flow=flow, flow_kwargs=fkw, matcher=matcher, matcher_kwargs=mkw,
                        browser_video=args.browser_video)
    print(describe(params))
    res = run_demo(args.out, params, progress=_progress)
    s, st = res.summary, res.stats
    print(f"accuracy: 5cm-5deg success {s['success_5cm5deg']:.1f} %, mean rotation error {s['rot_err_mean_deg']:.2f} deg, "
          f"mean translation error {s['trans_err_mean_mm']:.2f} mm, ADD AUC (0-10 cm) {s['add_auc_10cm']:.1f}, "
          f"ADD < 0.1d {s['add_01d']:.1f} %, ok on {s['ok_share']:.1f} % of frames")
    print(f"speed: {s['ms_per_frame']:.1f} ms/frame ({s['fps']:.0f} fps) tracking on {os.cpu_count()} cores, "
          f"model-to-frame registration on {s['registration_share']:.1f} % of frames "
          f"({st.f2f_accepted} of {st.frames} frames frame-to-frame), init {s['init_ms']:.0f} ms")
    if res.video_codec != "mp4v":
        playable = "browser-playable"
    elif args.browser_video:
        playable = "MPEG-4 Part 2: this OpenCV build writes neither H.264 nor VP9; play it with VLC or ffplay"
    else:
        playable = "MPEG-4 Part 2: play it with VLC or ffplay, or add --browser-video"
    print(f"wrote {res.out}/: demo.mp4 ({res.video_codec}, {playable}), contact_sheet.png, template_panel.png, "
          f"errors.png, poses.json (+ input.mp4, camera.json, init_pose.json, box.obj for `gotrack-cv track`)")
    t = res.seconds
    print(f"time: {t['total']:.1f} s in all (generating {t['generate']:.1f} s, tracking {t['track']:.1f} s)")
    return 0


# ---------------------------------------------------------------------------------------------
# track
# ---------------------------------------------------------------------------------------------
def cmd_track(args) -> int:
    from . import viz
    from .render import RaycastRenderer

    source = FrameSource(args.video, args.frames)
    camera = load_camera(args.camera)
    model = load_mesh(args.mesh)
    pose0 = load_pose(args.init_pose) if args.init_pose else None
    box0 = _parse_box(args.init_box, "--init-box") if args.init_box else None
    for p in (args.out, args.overlay):
        if p:
            _mkparent(p)
    tracker = _tracker(model, camera, args)
    renderer = RaycastRenderer(model) if args.overlay else None
    video = viz.VideoOut(args.overlay, args.fps or source.fps) if args.overlay else None
    fout = open(args.out, "w") if args.out else None
    n, n_ok, t0 = 0, 0, time.perf_counter()
    total = source.total if args.max_frames is None else min(source.total or args.max_frames, args.max_frames)
    try:
        for i, name, img in _progress(source, total, "tracking"):
            if args.max_frames is not None and i >= args.max_frames:
                break
            _check_size(img, camera, name, args.camera)
            if i == 0:
                if box0 is not None:
                    pose0 = _estimate_from_box(model, camera, img, box0).pose
                ok = tracker.init(img, pose0)
                pose, event = tracker.pose.copy(), "init"
            else:
                ok, pose = tracker.update(img)
                event = tracker.last_event
            n, n_ok = n + 1, n_ok + int(ok)
            if fout:
                fout.write(json.dumps(dict(frame=i, ok=bool(ok), score=round(float(tracker.score), 4), event=event,
                                           pose=pose_to_json(pose))) + "\n")
            if video:
                ov = viz.draw_pose(img, renderer, camera, pose, color=(0, 255, 0) if ok else (0, 0, 255))
                video.write(viz.draw_status(ov, [viz.frame_status(i, ok, tracker.score, event)], ok))
    finally:
        if fout:
            fout.close()
        if video:
            video.close()
    dt = time.perf_counter() - t0
    st = tracker.stats
    print(f"tracked {n} frames of {source.name} in {dt:.1f} s ({n / max(dt, 1e-9):.1f} fps incl. I/O; "
          f"tracker {st.mean_ms:.1f} ms/frame = {1000 / max(st.mean_ms, 1e-9):.0f} fps), ok on "
          f"{100.0 * n_ok / max(n, 1):.1f} % of frames, registrations on {100 * st.registration_share:.1f} %")
    for p, what in ((args.out, "poses"), (args.overlay, "overlay")):
        if p:
            print(f"wrote {what}: {p}")
    if not (args.out or args.overlay):
        warnings.warn("track: nothing was saved: add --out poses.jsonl (poses) and/or --overlay video.mp4")
    if source.truncated:  # FrameSource warned; the exit status says so too
        print(f"gotrack-cv: error: {source.name}: only {source.n_read} of {source.total} frames could be decoded",
              file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


# ---------------------------------------------------------------------------------------------
# refine
# ---------------------------------------------------------------------------------------------
def cmd_refine(args) -> int:
    import cv2

    from . import viz
    from .geometry import rotation_error_deg, translation_error
    from .render import RaycastRenderer

    need_file(args.image, "image file")
    img = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if img is None:
        raise CliError(f"{args.image}: unreadable image")
    camera = load_camera(args.camera)
    _check_size(img, camera, str(args.image), args.camera)
    model = load_mesh(args.mesh)
    pose0 = load_pose(args.pose)
    for p in (args.out, args.overlay):
        if p:
            _mkparent(p)
    refiner = _refiner(model, camera, args, iterations=args.iterations)
    res = refiner.refine(img, pose0)
    dr, dt = rotation_error_deg(res.pose, pose0), translation_error(res.pose, pose0)
    print(f"refined {args.image}: ok={res.ok} q={res.score:.3f} ({res.n_inliers}/{res.n_matches} inliers, "
          f"{res.iterations} iterations, {res.timings.get('total', 0):.0f} ms); moved {dr:.2f} deg, {dt:.2f} units"
          + (f"; {res.reason}" if res.reason and not res.ok else ""))
    if args.out:
        Path(args.out).write_text(json.dumps(dict(
            pose=pose_to_json(res.pose), score=float(res.score), ok=bool(res.ok), iterations=int(res.iterations),
            n_matches=int(res.n_matches), n_inliers=int(res.n_inliers), reason=res.reason,
            timings_ms={k: round(float(v), 3) for k, v in res.timings.items()}, input_pose=pose_to_json(pose0)), indent=1))
        print(f"wrote {args.out}")
    if args.overlay:
        renderer = RaycastRenderer(model)
        ov = viz.draw_pose(img, renderer, camera, pose0, color=(0, 0, 255), axes=False, thickness=1)
        ov = viz.draw_pose(ov, renderer, camera, res.pose, color=(0, 255, 0))
        ov = viz.draw_status(ov, [f"red: input pose, green: refined (q={res.score:.2f})"], res.ok)
        if not cv2.imwrite(str(args.overlay), ov):
            raise CliError(f"{args.overlay}: cannot write the image there (extension? use .png or .jpg)")
        print(f"wrote {args.overlay}")
    return 0


# ---------------------------------------------------------------------------------------------
# estimate (pose from a box)
# ---------------------------------------------------------------------------------------------
def _parse_box(text, name: str = "--box") -> tuple:
    try:
        box = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        box = ()
    if len(box) != 4:
        raise CliError(f"{name}: expected x,y,w,h (4 comma-separated numbers), got {text!r}")
    return box


def _estimate_from_box(model, camera, img, box):
    from .estimate import PoseEstimator

    res = PoseEstimator.create(model, camera).estimate(img, box)
    print(f"estimated the pose from box {box}: ok={res.ok} q={res.score:.3f} ({res.timings['total_ms']:.0f} ms, "
          f"{len(res.hypotheses)} hypotheses)")
    return res


def cmd_estimate(args) -> int:
    import cv2

    from . import viz
    from .render import RaycastRenderer

    box = _parse_box(args.box)
    need_file(args.image, "image file")
    img = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if img is None:
        raise CliError(f"{args.image}: unreadable image")
    camera = load_camera(args.camera)
    _check_size(img, camera, str(args.image), args.camera)
    model = load_mesh(args.mesh)
    for p in (args.out, args.overlay):
        if p:
            _mkparent(p)
    res = _estimate_from_box(model, camera, img, box)
    if args.out:
        Path(args.out).write_text(json.dumps(dict(
            pose=pose_to_json(res.pose), score=float(res.score), ok=bool(res.ok), box=list(box),
            hypotheses=[dict(pose=pose_to_json(P), score=float(q)) for P, q in res.hypotheses],
            timings_ms={k: round(float(v), 3) for k, v in res.timings.items()}), indent=1))
        print(f"wrote {args.out}")
    if args.overlay:
        x, y, w, h = (int(round(v)) for v in box)
        ov = cv2.rectangle(img.copy(), (x, y), (x + w, y + h), (255, 128, 0), 1)
        ov = viz.draw_pose(ov, RaycastRenderer(model), camera, res.pose, color=(0, 255, 0) if res.ok else (0, 0, 255))
        ov = viz.draw_status(ov, [f"box (blue) -> pose (q={res.score:.2f})"], res.ok)
        if not cv2.imwrite(str(args.overlay), ov):
            raise CliError(f"{args.overlay}: cannot write the image there (extension? use .png or .jpg)")
        print(f"wrote {args.overlay}")
    return 0


# ---------------------------------------------------------------------------------------------
# eval
# ---------------------------------------------------------------------------------------------
def _scenes(path) -> list[Path]:
    d = Path(path)
    if not d.is_dir():
        raise CliError(f"{path}: dataset folder not found" if not d.exists() else f"{path}: not a folder")
    if (d / "scene_camera.json").is_file():
        return [d]
    scenes = sorted(p for p in d.iterdir() if (p / "scene_camera.json").is_file())
    if not scenes:
        raise CliError(f"{path}: neither a BOP scene (no scene_camera.json) nor a split folder of scenes")
    return scenes


def _models(args, scenes):
    """obj_id -> (ObjectModel, models_info entry or {})."""
    from .data.bop import read_models_info

    if args.mesh:
        return {args.obj_id: (load_mesh(args.mesh), {})} if args.obj_id is not None else {None: (load_mesh(args.mesh), {})}
    mdir = Path(args.models) if args.models else None
    if mdir is None:
        root = scenes[0].parent
        for c in (root / "models", root.parent / "models", root.parent.parent / "models"):
            if c.is_dir():
                mdir = c
                break
        if mdir is None:
            raise CliError(f"{scenes[0]}: no --mesh or --models given and no models/ folder next to the dataset")
    if not mdir.is_dir():
        raise CliError(f"{mdir}: models folder not found")
    info = read_models_info(mdir / "models_info.json") if (mdir / "models_info.json").is_file() else {}
    out = {}
    for p in sorted(q for q in mdir.glob("obj_*.*") if q.suffix.lower() in (".ply", ".obj", ".glb", ".stl")):
        try:
            oid = int(p.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        out[oid] = (p, info.get(oid, {}))
    if not out:
        raise CliError(f"{mdir}: no obj_XXXXXX.ply (or .obj/.glb/.stl) meshes in the models folder")
    return out


def _bop_names(path) -> tuple[str, str]:
    d = Path(path).resolve()
    if (d / "scene_camera.json").is_file():
        d = d.parent
    return d.parent.name or "dataset", d.name or "test"


def cmd_eval(args) -> int:
    import cv2

    from . import viz
    from .data.bop import read_scene, write_results_csv
    from .geometry import perturb_pose, rotation_error_deg, translation_error
    from .metrics import add, adds, auc, cm_deg_success, mspd, mspd_recall, mssd, mssd_recall, \
        symmetries_from_models_info

    scenes = _scenes(args.dataset)
    objs = _models(args, scenes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    upc = args.units_per_cm
    rng = np.random.default_rng(args.seed)
    records = []  # one per (scene, im, obj, instance)
    series = {}
    loaded = {}

    def model_for(oid):
        key = oid if oid in objs else (None if None in objs else "missing")
        if key == "missing":
            return None, {}
        m, info = objs[key]
        if key not in loaded:
            loaded[key] = load_mesh(m) if isinstance(m, (str, Path)) else m
        return loaded[key], info

    for sdir in scenes:
        scene = read_scene(sdir)
        scene_id = int(sdir.name) if sdir.name.isdigit() else 0
        if scene.scene_gt is None:
            raise CliError(f"{sdir / 'scene_gt.json'}: ground truth not found (eval needs scene_gt.json)")
        im_ids = scene.im_ids[:args.max_frames] if args.max_frames else scene.im_ids
        if not im_ids:
            continue
        cam = scene.camera(im_ids[0])
        # instances: (obj_id, index among that obj_id's entries in the frame)
        inst = []
        for oid in sorted({g[0] for g in scene.gt(im_ids[0])}):
            if args.obj_id is not None and oid != args.obj_id:
                continue
            if args.mesh and args.obj_id is None and inst:
                break  # one mesh without --obj-id: the first object id of the scene
            n_same = sum(1 for g in scene.gt(im_ids[0]) if g[0] == oid)
            inst += [(oid, k) for k in range(n_same)]
        workers = {}
        for oid, k in inst:
            model, info = model_for(oid)
            if model is None:
                continue
            syms = symmetries_from_models_info(info) if info else None
            diam = float(info.get("diameter", model.diameter)) if info else model.diameter
            w = dict(model=model, syms=syms, diam=diam, pts=model.sample_points(1000), resets=0, errs=[])
            if args.mode == "track":
                w["tracker"] = _tracker(model, cam, args)
            else:
                w["refiner"] = _refiner(model, cam, args)
            workers[(oid, k)] = w
        if not workers:
            raise CliError(f"{sdir}: no object of the scene has a model (check --mesh/--models/--obj-id)")
        for j, im_id in enumerate(_progress(im_ids, len(im_ids), f"scene {scene_id}")):
            img = scene.image(im_id)
            cam = scene.camera(im_id)
            gts = scene.gt(im_id)
            for (oid, k), w in workers.items():
                same = [T for o, T in gts if o == oid]
                if k >= len(same):
                    continue
                Tgt = same[k]
                t0 = time.perf_counter()
                if args.mode == "track":
                    tr = w["tracker"]
                    if j == 0:
                        ok = tr.init(img, Tgt)
                        T, score, event = tr.pose.copy(), tr.score, "init"
                    else:
                        ok, T = tr.update(img)
                        score, event = tr.score, tr.last_event
                else:
                    pose0 = perturb_pose(Tgt, rng, args.rot_deg, args.trans)
                    res = w["refiner"].refine(img, pose0)
                    ok, T, score, event = res.ok, res.pose, res.score, ""
                dt = time.perf_counter() - t0
                e_r, e_t = rotation_error_deg(T, Tgt), translation_error(T, Tgt)
                success = cm_deg_success(T, Tgt, units_per_cm=upc)
                counted = not (args.mode == "track" and j == 0)
                if args.mode == "track" and not success and j > 0:
                    # RBOT protocol: a 5 cm / 5 deg failure counts, and the tracker restarts from the
                    # ground truth of this frame
                    w["resets"] += 1
                    tr.init(img, Tgt)
                    event = "reset"
                rec = dict(scene_id=scene_id, im_id=int(im_id), obj_id=int(oid), instance=k, ok=bool(ok),
                           score=float(score), event=event, time=dt, counted=counted, success=bool(success),
                           rot_err=e_r, trans_err=e_t, add=add(T, Tgt, w["pts"]), adds=adds(T, Tgt, w["pts"]),
                           mssd=mssd(T, Tgt, w["pts"], w["syms"]), mspd=mspd(T, Tgt, w["pts"], cam, w["syms"]),
                           diameter=w["diam"], width=cam.width, pose=T)
                records.append(rec)
                w["errs"].append((e_r, e_t))
        for (oid, k), w in workers.items():
            e = np.array(w["errs"]).reshape(-1, 2)
            series[f"s{scene_id} obj{oid}" + (f".{k}" if k else "")] = e
            w["stats"] = w["tracker"].stats.as_dict() if args.mode == "track" else None
    if not records:
        raise CliError(f"{args.dataset}: no frames with ground truth to evaluate")

    # --- table
    def summarize(rs):
        rs = [r for r in rs if r["counted"]]
        if not rs:
            return None
        a = lambda k: np.array([r[k] for r in rs], dtype=np.float64)  # noqa: E731
        d = a("diameter")
        return dict(n=len(rs), success_5cm5deg=100 * a("success").mean(), add_auc=auc(a("add"), 10 * upc),
                    adds_auc=auc(a("adds"), 10 * upc), add_01d=100 * float((a("add") < 0.1 * d).mean()),
                    ar_mssd=100 * mssd_recall(a("mssd"), d), ar_mspd=100 * mspd_recall(a("mspd"), float(rs[0]["width"])),
                    rot_err_mean=float(a("rot_err").mean()), trans_err_mean=float(a("trans_err").mean()),
                    ok_share=100 * a("ok").mean(), ms=1e3 * float(a("time").mean()),
                    resets=int(sum(1 for r in rs if not r["success"])) if args.mode == "track" else None)

    groups = {}
    for r in records:
        groups.setdefault((r["scene_id"], r["obj_id"]), []).append(r)
    table = [(f"scene {s} obj {o}", summarize(rs)) for (s, o), rs in sorted(groups.items())]
    table.append(("all", summarize(records)))
    table = [(n, s) for n, s in table if s]
    cols = [("frames" if args.mode == "track" else "samples", "n", "{:d}"), ("5cm5deg %", "success_5cm5deg", "{:.1f}"),
            ("ADD AUC", "add_auc", "{:.1f}"), ("ADD-S AUC", "adds_auc", "{:.1f}"), ("ADD<0.1d %", "add_01d", "{:.1f}"),
            ("AR_MSSD", "ar_mssd", "{:.1f}"), ("AR_MSPD", "ar_mspd", "{:.1f}"), ("rot deg", "rot_err_mean", "{:.2f}"),
            ("trans", "trans_err_mean", "{:.2f}"), ("ok %", "ok_share", "{:.1f}"), ("ms", "ms", "{:.1f}")]
    if args.mode == "track":
        cols.insert(2, ("resets", "resets", "{:d}"))
    head = ["", *[c[0] for c in cols]]
    body = [[n, *[fmt.format(s[k]) for _, k, fmt in cols]] for n, s in table]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    proto = ("RBOT protocol: reset to ground truth after a 5 cm / 5 deg failure" if args.mode == "track" else
             f"refinement from ground truth perturbed by {args.rot_deg} deg and {args.trans} units")
    print(f"gotrack-cv eval --mode {args.mode} on {args.dataset} ({proto}); matcher {args.matcher}"
          + (f", flow {args.flow}" if args.mode == "track" else ""))
    for row in [head, *body]:
        print("  ".join(str(x).rjust(w) for x, w in zip(row, widths)))

    # --- files: BOP CSV (same time for all rows of one image), JSON report, error plot
    dataset, split = _bop_names(args.dataset)
    csv_path = out / f"gotrackcv_{dataset}-{split}.csv"
    per_image = {}
    for r in records:
        per_image[(r["scene_id"], r["im_id"])] = per_image.get((r["scene_id"], r["im_id"]), 0.0) + r["time"]
    write_results_csv(csv_path, [dict(scene_id=r["scene_id"], im_id=r["im_id"], obj_id=r["obj_id"], score=r["score"],
                                      pose=r["pose"], time=round(per_image[(r["scene_id"], r["im_id"])], 6))
                                 for r in records])
    report = dict(dataset=str(args.dataset), mode=args.mode, matcher=args.matcher,
                  flow=args.flow if args.mode == "track" else None, units_per_cm=upc,
                  perturbation=dict(rot_deg=args.rot_deg, trans=args.trans) if args.mode == "refine" else None,
                  summary={n: s for n, s in table},
                  frames=[{k: (pose_to_json(v) if k == "pose" else v) for k, v in r.items()
                           if k not in ("diameter", "width", "counted")} for r in records])
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
    xlabel = "frame" if args.mode == "track" else "sample"
    rot_plot = viz.plot_errors({k: v[:, 0] for k, v in series.items()}, ylabel="rotation error (deg)",
                               title=f"{args.mode}: rotation error per {xlabel}")
    tra_plot = viz.plot_errors({k: v[:, 1] for k, v in series.items()}, ylabel="translation error",
                               title=f"{args.mode}: translation error per {xlabel}")
    cv2.imwrite(str(out / "errors.png"), np.vstack([rot_plot, tra_plot]))
    print(f"wrote {csv_path}, {out / 'report.json'}, {out / 'errors.png'}")
    return 0


# ---------------------------------------------------------------------------------------------
# generate
# ---------------------------------------------------------------------------------------------
def cmd_generate(args) -> int:
    from .data import meshes, synthetic

    if args.frames < 1:
        raise CliError(f"--frames: need at least 1 frame, got {args.frames}")
    model = {"box": lambda: meshes.textured_box(seed=args.seed),
             "blob": lambda: meshes.textured_blob(triangles=20000, seed=args.seed),
             "blob_untextured": lambda: meshes.textured_blob(triangles=20000, seed=args.seed, textured=False)}[args.object]()
    camera = synthetic.rbot_camera()
    frames = synthetic.make_sequence(model, camera, args.frames, args.seed, variant=args.variant)
    scene = synthetic.write_bop(_progress(frames, args.frames, "generating"), args.out, model, camera, depth=args.depth)
    print(f"wrote {args.frames} frames ({args.variant}, {args.object}) to {scene}; "
          f"try: gotrack-cv eval {scene} --out {Path(args.out) / 'eval'}")
    return 0


# ---------------------------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------------------------
def cmd_info(args) -> int:
    import platform
    from importlib import metadata

    import gotrack_cv
    from .flow import available_flows
    from .learned import shipped_model
    from .matchers import available_matchers

    def ver(pkg):
        try:
            return metadata.version(pkg)
        except metadata.PackageNotFoundError:
            return "not installed"

    import cv2
    import onnxruntime as ort

    print(f"gotrack_cv {gotrack_cv.__version__} ({Path(gotrack_cv.__file__).parent})")
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}")
    print(f"opencv {cv2.__version__}, numpy {np.__version__}, onnxruntime {ort.__version__}, "
          f"open3d {ver('open3d')}, scipy {ver('scipy')}, scikit-image {ver('scikit-image')}")
    print(f"flows: {', '.join(available_flows())}")
    print(f"matchers: {', '.join(available_matchers())}")
    print(f"onnx providers: {', '.join(ort.get_available_providers())}")
    xfeat = shipped_model("xfeat.onnx")
    print(f"xfeat model: {xfeat} ({'found' if os.path.isfile(xfeat) else 'missing'})")
    return 0


# ---------------------------------------------------------------------------------------------
# parser and entry point
# ---------------------------------------------------------------------------------------------
def _add_backend_args(p, flow=True):
    if flow:
        p.add_argument("--flow", default="dis", help="frame-to-frame flow backend (gotrack-cv info lists them)")
        p.add_argument("--flow-model", help="ONNX flow model for --flow onnx")
    p.add_argument("--matcher", default="flow", help="model-to-frame matcher (gotrack-cv info lists them)")
    p.add_argument("--matcher-model", help="ONNX model for --matcher onnx")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gotrack-cv", description="GoTrack 6DoF object pose refinement and tracking "
                                 "(CAD model + RGB) for OpenCV apps.",
                                 epilog="Poses: JSON 4x4 model->camera, {'R','t'} or {'rvec','tvec'}; mesh units "
                                        "(BOP: mm).  Add --debug to any command for tracebacks.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("demo", help="track a generated sequence; writes a video, PNGs and poses.json")
    p.add_argument("--out", default="gotrack_demo", help="output folder (default ./gotrack_demo)")
    p.add_argument("--frames", type=int, default=120, help="sequence length (default 120)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--background", help="scikit-image sample photo name (default by seed)")
    p.add_argument("--init-rot-deg", type=float, default=5.0, help="error of the initial pose, degrees")
    p.add_argument("--init-trans", type=float, default=5.0, help="error of the initial pose, mm")
    p.add_argument("--browser-video", action="store_true",
                   help="write demo.mp4 as VP9 (or H.264 where OpenCV has it), which web browsers play; slower "
                        "(the pip OpenCV encodes VP9 at ~0.2-0.4 s per frame)")
    _add_backend_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("track", help="track an object through a video or a folder of frames")
    p.add_argument("--mesh", required=True, help="object mesh (PLY, OBJ, GLB, STL); its units are the poses' units")
    p.add_argument("--camera", required=True, help="camera JSON: {K, width, height, dist?} or BOP camera.json")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="video file")
    src.add_argument("--frames", help="folder of images, tracked in file-name order")
    init = p.add_mutually_exclusive_group(required=True)
    init.add_argument("--init-pose", help="pose in the first frame (JSON 4x4, R/t or rvec/tvec)")
    init.add_argument("--init-box", help="the object's box x,y,w,h in the first frame: its pose is estimated")
    p.add_argument("--out", help="JSONL output: one line per frame {frame, ok, score, event, pose}")
    p.add_argument("--overlay", help="overlay video (.mp4, MPEG-4 Part 2: fast to write; plays in VLC/ffplay)")
    p.add_argument("--fps", type=float, help="frame rate of the overlay video (default: the input's)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    _add_backend_args(p)
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("refine", help="refine a coarse pose in one image")
    p.add_argument("--mesh", required=True, help="object mesh (PLY, OBJ, GLB, STL); its units are the poses' units")
    p.add_argument("--camera", required=True, help="camera JSON: {K, width, height, dist?} or BOP camera.json")
    p.add_argument("--image", required=True, help="the image (PNG, JPEG, ...) of the camera's size")
    p.add_argument("--pose", required=True, help="coarse pose (JSON 4x4, R/t or rvec/tvec)")
    p.add_argument("--out", help="JSON output {pose, score, ok, ...}")
    p.add_argument("--overlay", help="overlay image (.png): input pose red, refined pose green")
    p.add_argument("--iterations", type=int, default=5, help="registration iterations (default 5)")
    _add_backend_args(p, flow=False)
    p.set_defaults(func=cmd_refine)

    p = sub.add_parser("estimate", help="estimate the pose of an object from its 2D box in one image")
    p.add_argument("--mesh", required=True, help="object mesh (PLY, OBJ, GLB, STL); templates are cached")
    p.add_argument("--camera", required=True)
    p.add_argument("--image", required=True)
    p.add_argument("--box", required=True, help="the object's box in pixels: x,y,w,h")
    p.add_argument("--out", help="JSON output {pose, score, ok, hypotheses, ...}")
    p.add_argument("--overlay", help="overlay image (.png): box and estimated pose")
    p.set_defaults(func=cmd_estimate)

    p = sub.add_parser("eval", help="evaluate on a BOP-format scene or split folder")
    p.add_argument("dataset", help="BOP scene folder (with scene_camera.json, scene_gt.json, rgb/) or a folder of scenes")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--mesh", help="one mesh for the object(s) (with --obj-id: only that object)")
    g.add_argument("--models", help="BOP models folder (obj_XXXXXX.ply, models_info.json); default: models/ nearby")
    p.add_argument("--obj-id", type=int, help="evaluate only this object id")
    p.add_argument("--mode", choices=("track", "refine"), default="track",
                   help="track: RBOT protocol (reset on 5cm-5deg failure); refine: from perturbed ground truth")
    p.add_argument("--rot-deg", type=float, default=10.0, help="refine mode: rotation perturbation, degrees")
    p.add_argument("--trans", type=float, default=10.0, help="refine mode: translation perturbation, mesh units")
    p.add_argument("--units-per-cm", type=float, default=10.0, help="mesh units per cm (BOP mm: 10)")
    p.add_argument("--max-frames", type=int, help="use only the first N images of each scene")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="gotrack_eval", help="output folder (default ./gotrack_eval)")
    _add_backend_args(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("generate", help="write a synthetic BOP-format sequence with ground truth (no downloads)")
    p.add_argument("out", help="dataset folder (models/ and test/000001/ are written into it)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--variant", default="regular", choices=("regular", "dynamic_light", "noisy", "occlusion"))
    p.add_argument("--object", default="box", choices=("box", "blob", "blob_untextured"))
    p.add_argument("--depth", action="store_true", help="also write depth/ (uint16 mm)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("info", help="versions, flow backends, matchers, ONNX providers")
    p.set_defaults(func=cmd_info)
    return ap


def _bad_input_types():
    from .errors import GoTrackError

    return (CliError, GoTrackError, ValueError, TypeError, OSError, KeyError)


def _format_error(exc) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        why = exc.strerror or str(exc)
        msg = f"{exc.filename}: {why}"
    else:
        msg = str(exc) or type(exc).__name__
        if isinstance(exc, KeyError):
            msg = f"missing key {msg}"
    return " ".join(msg.split())  # one line


def _showwarning(message, category, filename, lineno, file=None, line=None):
    print(f"gotrack-cv: warning: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    args = build_parser().parse_args(argv)
    args.debug = debug
    if not debug:
        warnings.showwarning = _showwarning
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own messages on unreadable videos
        os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("gotrack-cv: interrupted", file=sys.stderr)
        return 130
    except _bad_input_types() as exc:
        if debug:
            traceback.print_exc()
        print(f"gotrack-cv: error: {_format_error(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
