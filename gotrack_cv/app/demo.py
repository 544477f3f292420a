"""The demo: track a generated sequence (textured box over a photo) and write what it did.

:func:`run_demo` is what ``gotrack-cv demo`` runs: a video with the estimate (green; red when
lost) and the ground truth (orange), a contact sheet, a template panel, an error plot,
``poses.json`` with a summary, and the inputs (``input.mp4``, ``camera.json``,
``init_pose.json``, ``box.obj``) so that ``gotrack-cv track`` can be tried on the same data, and for
``refine`` / ``estimate`` the first frame as a still (``frame_000.png``), every frame's true pose
(``gt_poses/NNN.json``) and the first frame's box (``box.txt``); the printed report ends with those
commands.
"""
from __future__ import annotations

import json
import os
import shlex
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .. import viz
from ..core.boxes import box_from_pose
from ..core.crop import make_crop
from ..data import meshes, synthetic
from ..core.geometry import perturb_pose, rotation_error_deg, translation_error
from ..data.io import pose_to_json
from ..matchers import Template, create_matcher
from ..core.metrics import add, auc, cm_deg_success
from ..pose.refine import JointRefiner
from ..core.render import RaycastRenderer
from ..core.errors import InvalidInputError
from ..core.timing import Timings
from ..data.images import PHOTOS
from ..tracking.track import TrackerGoTrack

STILL, GT_POSES, BOX_FILE = "frame_000.png", "gt_poses", "box.txt"  # frame 0, per-frame true poses, frame 0's box
ESTIMATE_BGR, LOST_BGR, GROUND_TRUTH_BGR = (0, 255, 0), (0, 0, 255), (0, 165, 255)  # green, red, orange
ESTIMATE_PX, GROUND_TRUTH_PX = 2, 9  # contour widths: the ground truth is drawn first, wider and with a dark
# edge, so that it shows on both sides of a well-aligned estimate, on any photo (the default one has an orange
# suit) and after the contact sheet's 2x downscaling
LEGEND = "green: estimate  orange: ground truth"
PANEL_ERROR = (8.0, 8.0)  # deg, mm: perturbation of the template panel's single refinement
SHEET_FRAMES, SHEET_COLS, SHEET_WIDTH = 12, 4, 320  # contact sheet: frames, columns, px per frame
VIDEO_FPS = 30.0
DEFAULT_PHOTOS = 9  # the seed picks one of the first 9 photos, as synthetic.make_sequence does


@dataclass
class DemoParams:
    """Options of :func:`run_demo`."""

    frames: int = 120  # sequence length
    seed: int = 0  # scene, trajectory and initial-error seed
    background: str | None = None  # scikit-image sample photo, one of data.images.PHOTOS (None: by seed)
    init_rot_deg: float = 5.0  # error of the initial pose, degrees
    init_trans: float = 5.0  # error of the initial pose, mm
    flow: str = "lk"  # frame-to-frame flow: "lk" (the tracker's sparse Lucas-Kanade) or a dense backend name
    flow_kwargs: dict = field(default_factory=dict)  # its options
    matcher: str = "flow"  # model-to-frame matcher
    matcher_kwargs: dict = field(default_factory=dict)  # its options
    browser_video: bool = False  # demo.mp4 in a codec browsers play (viz.browser_fourcc; ~4x slower demo)


@dataclass
class DemoResult:
    """What :func:`run_demo` did: ``summary`` (also in poses.json), ``stats`` the tracker's
    :class:`~gotrack_cv.tracking.track.TrackerStats`, ``files`` written (names in ``out``), ``video_codec``
    the fourcc of demo.mp4 (``"mp4v"`` unless ``browser_video``), ``seconds`` wall time per phase
    (generate, init, track, write)."""

    out: Path
    summary: dict
    stats: object
    files: list
    video_codec: str
    seconds: dict

    def report(self, browser_requested: bool = False) -> list[str]:
        """The lines ``gotrack-cv demo`` prints: accuracy, speed, files, time."""
        s, st, t = self.summary, self.stats, self.seconds
        if self.video_codec != "mp4v":
            playable = "browser-playable"
        elif browser_requested:
            playable = "MPEG-4 Part 2: this OpenCV build writes neither H.264 nor VP9; play it with VLC or ffplay"
        else:
            playable = "MPEG-4 Part 2: play it with VLC or ffplay, or add --browser-video"
        return [f"accuracy: 5cm-5deg success {s['success_5cm5deg']:.1f} %, mean rotation error "
                f"{s['rot_err_mean_deg']:.2f} deg, mean translation error {s['trans_err_mean_mm']:.2f} mm, ADD AUC "
                f"(0-10 cm) {s['add_auc_10cm']:.1f}, ADD < 0.1d {s['add_01d']:.1f} %, ok on {s['ok_share']:.1f} % "
                "of frames",
                f"speed: {s['ms_per_frame']:.1f} ms/frame ({s['fps']:.0f} fps) tracking on {os.cpu_count()} cores, "
                f"{st.registrations} model-to-frame registrations in {st.frames} updates ({st.f2f_accepted} updates "
                f"accepted frame-to-frame), init {s['init_ms']:.0f} ms",
                f"wrote {self.out}/: demo.mp4 ({self.video_codec}, {playable}), contact_sheet.png, "
                "template_panel.png, errors.png, poses.json (+ input.mp4, camera.json, init_pose.json, box.obj "
                "for `gotrack-cv track`)",
                f"time: {sum(t.values()):.1f} s in all (generating {t['generate']:.1f} s, tracking "
                f"{t['init'] + t['track']:.1f} s, writing {t['write']:.1f} s)",
                f"try the commands on these files ({STILL}: frame 0; {GT_POSES}/NNN.json: each frame's true pose; "
                f"{BOX_FILE}: frame 0's box):", *("  " + c for c in self.commands())]

    def commands(self) -> list[str]:
        """``gotrack-cv track``, ``refine`` and ``estimate`` command lines that run on the demo's files."""
        o = self.out
        q = lambda name: shlex.quote(str(o / name))  # noqa: E731
        common = f"--mesh {q('box.obj')} --camera {q('camera.json')}"
        box = (o / BOX_FILE).read_text().strip() if (o / BOX_FILE).is_file() else "x,y,w,h"
        return [f"gotrack-cv track {common} --video {q('input.mp4')} --init-pose {q('init_pose.json')} "
                f"--out {q('track/poses.jsonl')} --overlay {q('track/tracked.mp4')}",
                f"gotrack-cv refine {common} --image {q(STILL)} --pose {q('init_pose.json')} "
                f"--out {q('refine/refined.json')} --overlay {q('refine/refined.png')}",
                f"gotrack-cv estimate {common} --image {q(STILL)} --box={box} "
                f"--out {q('estimate/pose.json')} --overlay {q('estimate/pose.png')}"]


def describe(params: DemoParams) -> str:
    """One line saying what the demo is about to do."""
    model = meshes.textured_box(seed=params.seed)
    size = model.bbox[1] - model.bbox[0]
    camera = synthetic.rbot_camera()
    return (f"gotrack-cv demo: textured box {size[0]:.0f} x {size[1]:.0f} x {size[2]:.0f} mm over the scikit-image "
            f"photo '{_photo(params)}', {params.frames} frames {camera.width}x{camera.height}, "
            f"flow {params.flow}, matcher {params.matcher}")


def check_background(name, what: str = "background") -> None:
    """Raise :class:`InvalidInputError` naming the valid photos unless ``name`` is None or one of them."""
    if name is not None and name not in PHOTOS:
        raise InvalidInputError(f"{what}: unknown photo {name!r}; choose one of: {', '.join(PHOTOS)}")


def _photo(params: DemoParams) -> str:
    check_background(params.background)
    return params.background or PHOTOS[params.seed % DEFAULT_PHOTOS]


def run_demo(out, params: DemoParams | None = None, progress: Callable = lambda it, total, desc: it) -> DemoResult:
    """Generate, track, evaluate and draw the demo sequence into folder ``out`` (created).

    ``progress(iterable, total, desc)`` wraps the long loops (e.g. a tqdm bar)."""
    p = params or DemoParams()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tm = Timings()
    with tm.stage("generate"):
        model = meshes.textured_box(seed=p.seed)
        camera = synthetic.rbot_camera()
        frames = list(progress(synthetic.make_sequence(model, camera, p.frames, p.seed, background_name=_photo(p)),
                               p.frames, "generating"))
    tracker = TrackerGoTrack.create(model, camera, TrackerGoTrack.Params(
        points=TrackerGoTrack.PointParams(flow=p.flow, flow_kwargs=p.flow_kwargs),
        refiner=JointRefiner.Params(matcher=p.matcher, matcher_kwargs=p.matcher_kwargs)))
    rng = np.random.default_rng(p.seed)
    pose0 = perturb_pose(frames[0].pose, rng, p.init_rot_deg, p.init_trans)
    with tm.stage("init"):
        tracker.init(frames[0].bgr, pose0)
    rows = [dict(frame=0, ok=bool(tracker.ok), score=float(tracker.score), event="init", pose=tracker.pose.copy())]
    with tm.stage("track"):
        for f in progress(frames[1:], len(frames) - 1, "tracking"):
            ok, pose = tracker.update(f.bgr)
            rows.append(dict(frame=f.index, ok=bool(ok), score=float(tracker.score), event=tracker.last_event,
                             pose=pose))
    summary, rot, tra = _summary(model, frames, rows, tracker.stats, tm.ms["init"], p)
    codec = (viz.browser_fourcc() or "mp4v") if p.browser_video else "mp4v"
    with tm.stage("write"):
        files = _write_outputs(out, model, camera, frames, rows, rot, tra, summary, pose0, codec, rng, p, progress)
    return DemoResult(out, summary, tracker.stats, files, codec, {k: v / 1e3 for k, v in tm.ms.items()})


def _write_outputs(out, model, camera, frames, rows, rot, tra, summary, pose0, codec, rng, p, progress) -> list:
    """The overlay video, contact sheet, template panel, error plot, poses.json and the inputs."""
    renderer = RaycastRenderer(model)
    overlays = [_overlay(f, r, renderer, camera, rot, tra)
                for r, f in progress(list(zip(rows, frames)), len(rows), "drawing")]
    viz.write_video(out / "demo.mp4", overlays, fps=VIDEO_FPS, fourcc=codec)
    pick = np.unique(np.linspace(0, len(overlays) - 1, SHEET_FRAMES).round().astype(int))
    sheet = viz.contact_sheet([overlays[i] for i in pick], cols=SHEET_COLS, width=SHEET_WIDTH)
    cv2.imwrite(str(out / "contact_sheet.png"), sheet)
    template_panel(model, camera, frames[len(frames) // 2], rng, p, out / "template_panel.png")
    viz.plot_errors({"rotation error (deg)": rot, "translation error (mm)": tra}, out / "errors.png",
                    ylabel="error", title="demo: tracking error per frame")
    doc = dict(camera=camera.to_dict(), mesh="box.obj", units="mm", pose_convention="4x4 model->camera, OpenCV axes",
               summary=summary,
               frames=[dict(frame=r["frame"], ok=r["ok"], score=r["score"], event=r["event"],
                            pose=pose_to_json(r["pose"]), gt_pose=pose_to_json(f.pose)) for r, f in zip(rows, frames)])
    (out / "poses.json").write_text(json.dumps(doc, indent=1))
    # inputs, so that `gotrack-cv track` can be tried on the same data
    (out / "camera.json").write_text(json.dumps(camera.to_dict(), indent=1))
    (out / "init_pose.json").write_text(json.dumps({"pose": pose_to_json(pose0)}, indent=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.save(out / "box.obj")
    viz.write_video(out / "input.mp4", (f.bgr for f in frames), fps=VIDEO_FPS)
    # and for `gotrack-cv refine` / `estimate`: the first frame as a still, every frame's true pose, its box
    cv2.imwrite(str(out / STILL), frames[0].bgr)
    (out / GT_POSES).mkdir(exist_ok=True)
    for f in frames:
        (out / GT_POSES / f"{f.index:03d}.json").write_text(json.dumps({"pose": pose_to_json(f.pose)}))
    (out / BOX_FILE).write_text(",".join(map(str, box_from_pose(model, camera, frames[0].pose))) + "\n")
    return ["demo.mp4", "contact_sheet.png", "template_panel.png", "errors.png", "poses.json", "input.mp4",
            "camera.json", "init_pose.json", "box.obj", STILL, GT_POSES, BOX_FILE]


def _summary(model, frames, rows, st, init_ms, p: DemoParams):
    """Accuracy and speed summary (frame 0, the initialisation, is left out of the errors)."""
    pts = model.sample_points(1000)
    rot = np.array([rotation_error_deg(r["pose"], f.pose) for r, f in zip(rows, frames)])
    tra = np.array([translation_error(r["pose"], f.pose) for r, f in zip(rows, frames)])
    e_add = np.array([add(r["pose"], f.pose, pts) for r, f in zip(rows, frames)])
    succ = np.array([cm_deg_success(r["pose"], f.pose) for r, f in zip(rows, frames)])
    summary = dict(
        frames=len(frames), success_5cm5deg=100 * float(succ[1:].mean()), rot_err_mean_deg=float(rot[1:].mean()),
        trans_err_mean_mm=float(tra[1:].mean()), add_auc_10cm=auc(e_add[1:], 100.0),
        add_01d=100 * float((e_add[1:] < 0.1 * model.diameter).mean()),
        ok_share=100 * float(np.mean([r["ok"] for r in rows[1:]])),
        ms_per_frame=st.mean_ms, fps=1000.0 / max(st.mean_ms, 1e-9), registrations_per_update=st.registration_share,
        init_ms=init_ms, tracker=st.as_dict(), init_error=dict(rot_deg=p.init_rot_deg, trans_mm=p.init_trans))
    return summary, rot, tra


def _overlay(f, r, renderer, camera, rot, tra):
    """One video frame: the ground truth (wide, orange), then the estimate on top, so both stay visible."""
    gt_mask = viz.render_mask(renderer, camera, f.pose)
    img = viz.draw_contour(f.bgr, gt_mask, (0, 0, 0), GROUND_TRUTH_PX + 2)
    img = viz.draw_contour(img, gt_mask, GROUND_TRUTH_BGR, GROUND_TRUTH_PX)
    img = viz.draw_pose(img, renderer, camera, r["pose"], color=ESTIMATE_BGR if r["ok"] else LOST_BGR,
                        thickness=ESTIMATE_PX)
    status = [viz.frame_status(r["frame"], r["ok"], r["score"], r["event"]),
              f"rot err {rot[r['frame']]:.1f} deg  trans err {tra[r['frame']]:.1f} mm", LEGEND]
    return viz.draw_status(img, status, r["ok"])


def template_panel(model, camera, frame, rng, p: DemoParams, path) -> None:
    """Template | crop | visibility | flow | matches of the matcher at a perturbed pose
    (paper-style figure of one registration's correspondence step), written to ``path``."""
    rp = JointRefiner.Params()
    pose = perturb_pose(frame.pose, rng, *PANEL_ERROR)
    crop = make_crop(model, pose, camera, rp.crop_size, rp.margin)
    T_c = crop.pose_to_crop(pose)
    r = RaycastRenderer(model).render(T_c, crop.camera)
    tpl, crop_bgr = Template(r.bgr, r.depth, r.mask, crop.camera, T_c), crop.warp(frame.bgr)
    matches = create_matcher(p.matcher, **p.matcher_kwargs).match(tpl, crop_bgr)
    vis, flow = matches.visibility, matches.flow
    if vis is not None:
        vis = cv2.dilate(vis, np.ones((3, 3), np.uint8))
    if flow is not None:
        flow = np.where(tpl.mask[..., None], flow, 0.0)
    cv2.imwrite(str(path), viz.template_panel(tpl.bgr, crop_bgr, vis, flow, matches, max_lines=40))
