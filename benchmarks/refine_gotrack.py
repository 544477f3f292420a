"""The GoTrack matcher (network proposals refined by DIS, issue 32) on real photographs: LM-O (BOP)
test scene 000002, refine_real.py's protocol (the same targets, start poses, metrics and model variants).

Rows: the matcher as the registration of gt.GoTrackRefiner (``reg-gotrack``: one registration,
the paper's fast setting; ``reg-gotrack-x3``: three) against the classical matchers in the same
loop (``reg-flow``, ``reg-xfeat+flow``), cv2.rapid, the start pose, and the joint refiner with the
classical flow matcher and with the GoTrack matcher as its registration (``joint``, ``joint+gotrack``).  Per level: ADD(-S) < 0.1 d,
AR_MSPD, median rotation error, ms per refinement (encoder included) and as a ratio of cv2.rapid's,
and the AUROC of the returned score (q for the registration rows) for success.  ``--pictures``
draws the paper's figure (input crop, template, predicted visibility, flow, warped template,
start / estimated pose) for a few dev photos.  ``--decoder NAME=PATH`` adds the rows
``reg-gotrack@NAME`` and ``joint+gotrack@NAME`` with that decoder file (e.g. an earlier model, to
compare two decoders against the same classical rows in one run).

    python benchmarks/refine_gotrack.py --frames 8 --doc docs/BENCHMARKS.md --pictures docs/gotrack_lmo.jpg
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
import refine_real as rr  # noqa: E402
from common import markdown_table, publish  # noqa: E402
from gotrack_cv.core.geometry import perturb_pose  # noqa: E402

HEADING = "GoTrack network on real photographs (benchmarks/refine_gotrack.py)"
# issue 32, ADD(-S) points against the classical flow matcher in the same loop, per level (joint: 5 deg
# within 1 point, 15 and 30 deg at least 5 above; registration loop: at least level)
JOINT_MARGIN = {5: -1.0, 15: 5.0, 30: 5.0}
AUROC_TARGET, MS_TARGET = 0.8, 500.0


def _reg(matcher, iterations=1, **kwargs):
    def make(model, camera):
        p = gt.GoTrackRefiner.Params(matcher=matcher, iterations=iterations, hypotheses_deg=0.0,
                                          matcher_kwargs=kwargs)
        return gt.GoTrackRefiner.create(model, camera, p)
    return make


def _joint(**kwargs):
    return lambda model, camera: gt.JointRefiner.create(model, camera, gt.JointRefiner.Params(matcher="gotrack",
                                                                                    matcher_kwargs=kwargs))


METHODS = {
    "none": rr.METHODS["none"],
    "rapid": rr.METHODS["rapid"],
    "reg-flow": _reg("flow"),
    "reg-xfeat+flow": _reg("xfeat+flow"),
    "reg-gotrack": _reg("gotrack"),
    "reg-gotrack-x3": _reg("gotrack", 3),
    "joint": lambda model, camera: gt.JointRefiner.create(model, camera),
    "joint+gotrack": _joint(),
}


def registrations(res, pose0) -> list:
    """The best registration of each ``reg-*`` refinement as it came out of PnP, before do no harm
    (its pose, or the start pose when PnP failed; score = its q): does q rank *its* success?"""
    out = []
    for r, p0 in zip(res, pose0):
        reg = r.registration
        found = reg is not None and reg.pose is not None
        out.append(SimpleNamespace(pose=reg.pose if found else p0, score=reg.q if found else 0.0, ok=found))
    return out


def flow_picture(flow, mask) -> np.ndarray:
    """Flow as colour: hue = direction, brightness = length (white off the mask)."""
    mag, ang = cv2.cartToPolar(flow[..., 0].astype(np.float32), flow[..., 1].astype(np.float32))
    hsv = np.zeros((*flow.shape[:2], 3), np.uint8)
    hsv[..., 0] = (ang * 90 / np.pi).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(mag / max(np.percentile(mag[mask], 95) if mask.any() else 1.0, 1e-3) * 255, 0, 255)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    out[~mask] = 255
    return out


def contour(img, renderer, pose, cam, colour):
    m = renderer.render(pose, cam).mask.astype(np.uint8)
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, cs, -1, colour, 1, cv2.LINE_AA)


def pictures(path, targets, pose0, images, models, camera, n=6):
    """The paper's figure on ``n`` dev targets (15 deg starts): one row each."""
    rows = []
    step = max(len(targets) // n, 1)
    for t, p0 in list(zip(targets, pose0))[::step][:n]:
        ref = METHODS["reg-gotrack"](models[t.obj_id], camera)
        reg = ref.register(images[t.im_id], p0)
        cam, m = reg.crop.camera, reg.matches
        tpl = reg.template
        vis = (np.clip(m.visibility, 0, 1) * 255).astype(np.uint8)
        warped = np.full_like(reg.crop_bgr, 255)
        keep = m.visibility > 0.3
        ys, xs = np.nonzero(keep & tpl.mask)
        uc = np.round(np.stack([xs, ys], 1) + m.flow[ys, xs]).astype(int)
        ok = (uc >= 0).all(1) & (uc < cam.width).all(1)
        warped[uc[ok, 1], uc[ok, 0]] = tpl.bgr[ys[ok], xs[ok]]
        pose_img = reg.crop_bgr.copy()
        renderer = ref.renderer
        contour(pose_img, renderer, tpl.pose, cam, (255, 0, 0))
        if reg.pose is not None:
            contour(pose_img, renderer, reg.crop.pose_to_crop(reg.pose), cam, (0, 0, 255))
        tiles = [reg.crop_bgr, tpl.bgr, cv2.cvtColor(vis, cv2.COLOR_GRAY2BGR), flow_picture(m.flow, tpl.mask), warped,
                 pose_img]
        row = np.hstack([cv2.copyMakeBorder(x, 2, 2, 2, 2, cv2.BORDER_CONSTANT, value=(255, 255, 255)) for x in tiles])
        cv2.putText(row, f"obj {t.obj_id}, im {t.im_id}, q {reg.q:.2f}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    head = np.full((22, rows[0].shape[1], 3), 255, np.uint8)
    for i, name in enumerate(("input crop", "template", "match weight", "matcher flow", "warped template",
                              "pose: start blue, estimated red")):
        cv2.putText(head, name, (4 + i * rows[0].shape[1] // 6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.imwrite(str(path), np.vstack([head, *rows]), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"pictures: {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=8, help="dev photos (all visible objects of each)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma list of {list(METHODS)}")
    ap.add_argument("--variants", default="textured", help="model variants: textured, untextured")
    ap.add_argument("--levels", default="5,15,30", help="perturbation levels (deg = mm)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    ap.add_argument("--pictures", help="write the paper-style figure (JPEG) here")
    ap.add_argument("--json", help="write all numbers to this file")
    ap.add_argument("--decoder", action="append", default=[], metavar="NAME=PATH",
                    help="also run reg-gotrack@NAME and joint+gotrack@NAME with this decoder ONNX (repeatable)")
    args = ap.parse_args()
    for spec in args.decoder:
        name, _, path = spec.partition("=")
        if not name or not Path(path).is_file():
            ap.error(f"--decoder {spec!r}: expected NAME=PATH of an existing decoder ONNX")
        METHODS[f"reg-gotrack@{name}"] = _reg("gotrack", model=path)
        METHODS[f"joint+gotrack@{name}"] = _joint(model=path)
        if args.methods == ap.get_default("methods"):
            args.methods += f",reg-gotrack@{name},joint+gotrack@{name}"
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if [m for m in methods if m not in METHODS]:
        ap.error(f"--methods: choose from {list(METHODS)}")
    levels = [int(v) for v in args.levels.split(",")]
    targets = real_data.lmo_targets(min_visib=0.1, max_frames=args.frames, split="dev")
    camera, base = real_data.lmo_camera(), real_data.lmo_models()
    points = {oid: m.sample_points(1000) for oid, m in base.items()}
    images = {t.im_id: real_data.lmo_image(t.im_id) for t in targets}
    pose0 = {lv: [perturb_pose(t.pose_gt, np.random.default_rng([args.seed, lv, i]), lv, float(lv))
                  for i, t in enumerate(targets)] for lv in levels}
    if args.pictures:
        pictures(args.pictures, targets, pose0[15] if 15 in pose0 else pose0[levels[0]], images, base, camera)
    rows, t_start = [], time.perf_counter()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bar = tqdm(total=len(variants) * len(levels) * len(methods) * len(targets), desc="refine", unit="pose")
    for variant in variants:
        models = base if variant == "textured" else {oid: rr.untextured(m) for oid, m in base.items()}
        refiners = {m: {oid: METHODS[m](mod, camera) for oid, mod in models.items()} for m in methods}
        first = {}
        for t in targets:
            first.setdefault(t.obj_id, t)
        for m in methods:  # warm-up: one-off model preprocessing and session start are not a refinement's cost
            for oid, t in first.items():
                refiners[m][oid].refine(images[t.im_id], t.pose_gt)
        for level in levels:
            for method in methods:
                res, ms = [], []
                for t, p0 in zip(targets, pose0[level]):
                    t0 = time.perf_counter()
                    res.append(refiners[method][t.obj_id].refine(images[t.im_id], p0))
                    ms.append((time.perf_counter() - t0) * 1e3)
                    bar.update()
                rows.append(dict(variant=variant, level=level, method=method,
                                 **rr.evaluate(res, ms, targets, models, camera, points, [{}] * len(res))))
                if method.startswith("reg-"):
                    raw = rr.evaluate(registrations(res, pose0[level]), ms, targets, models, camera, points,
                                      [{}] * len(res))
                    rows[-1].update(raw_add=raw["add_recall"], raw_auroc=raw["auroc"])
    bar.close()
    wall = time.perf_counter() - t_start
    fmt = rr.fmt
    by = {(r["variant"], r["level"], r["method"]): r for r in rows}

    def per_level(variant, method, key, spec=".1f"):
        return " / ".join(fmt(by[(variant, lv, method)].get(key), spec) for lv in levels)

    def gain(variant, method, base):
        return " / ".join(f"{by[(variant, lv, method)]['add_recall'] - by[(variant, lv, base)]['add_recall']:+.1f}"
                          for lv in levels)

    lv_txt = " / ".join(map(str, levels))
    table_rows, trows = [], []
    for variant in variants:
        for method in methods:
            fitted = method not in ("none", "rapid")
            ms_mean = np.mean([by[(variant, lv, method)]["ms"] for lv in levels])
            table_rows.append([variant, method, per_level(variant, method, "add_recall"),
                               per_level(variant, method, "ok", ".0f") if fitted else "-",
                               per_level(variant, method, "auroc", ".2f") if fitted else "-",
                               per_level(variant, method, "raw_add"), per_level(variant, method, "raw_auroc", ".2f"),
                               f"{ms_mean:.0f}"])
            base = "reg-flow" if method.startswith("reg-gotrack") else "joint" if method.startswith("joint+") else None
            if base in methods:
                need = " / ".join(f"{0.0 if base == 'reg-flow' else JOINT_MARGIN.get(lv, 0.0):+g}" for lv in levels)
                trows.append([variant, method, f"{gain(variant, method, base)} (>= {need})",
                              per_level(variant, method, "raw_auroc" if base == "reg-flow" else "auroc", ".2f"),
                              f"{ms_mean:.0f}"])
    table = markdown_table(["model", "method", f"ADD(-S) % from {lv_txt} deg", "ok %", "score AUROC",
                            "PnP pose ADD(-S) %", "its q AUROC", "ms/refine"], table_rows)
    target_table = markdown_table(["model", "method", f"ADD(-S) points vs classical flow, {lv_txt} deg (target)",
                                   f"q AUROC (target >= {AUROC_TARGET:g}; reg: PnP pose's)",
                                   f"ms (target <= {MS_TARGET:g})"], trows)
    n_frames = len({t.im_id for t in targets})
    notes = [f"LM-O scene 000002, dev split (im_id < 600), {n_frames} photos, {len(targets)} targets (visible >= 0.1); "
             f"start poses as refine_real.py (seed {args.seed}).",
             "`reg-*`: gt.GoTrackRefiner, 1 registration, no hypotheses, score q; `PnP pose`: its best registration "
             "before do no harm (ADD, its q's AUROC). `joint`: gt.JointRefiner (flow matcher); `joint+gotrack`: "
             "matcher='gotrack' (gotrack_cv/matchers/gotrack.py)"
             + "".join(f"; `@{d.partition('=')[0]}`: the decoder {d.partition('=')[2]}" for d in args.decoder) + ".",
             "The decoder alone as the matcher (before issue 32; it ruined good starts): this section at c427f8e.",
             f"Issue 32's targets: `reg-gotrack` >= `reg-flow` at every level; `joint+gotrack` - `joint` >= "
             f"{' / '.join(f'{JOINT_MARGIN.get(lv, 0.0):+g}' for lv in levels)} points; q AUROC >= {AUROC_TARGET:g}; "
             f"<= {MS_TARGET:g} ms. Wall {wall / 60:.1f} min."]
    print(target_table)
    publish(args.doc, HEADING, notes, [table])
    if args.json:
        Path(args.json).write_text(json.dumps(dict(args=vars(args), wall_s=wall, rows=rows), indent=1))


if __name__ == "__main__":
    main()
