"""Tracking on a real video: ViSP's ``mbt/cube`` (218 real 640x480 grey frames of a hand-moved
84 mm cube covered in printed photos; bare 8-corner CAD model, no texture).

Every method starts from the given frame-0 pose and tracks frames 1..N-1: ours
(``TrackerGoTrack`` defaults), ``cv2.rapid`` Rapid (128 search lines, 10 px, 2 one-iteration
compute() calls per frame: docs/FIELD_NOTES.md) and a static pose (the floor).  There is no per-frame
ground truth, so each estimate is scored against the image: the contour-to-edge distance
(``real_data.contour_edge_distance``: mean px from the outer contour of the model's silhouette at the
estimate to the nearest Canny edge; the given frame-0 pose scores 1.8 px), "aligned" when <= 3 px.

    python benchmarks/track_real.py --frames 40                       # quick look
    python benchmarks/track_real.py --doc docs/BENCHMARKS.md          # full run, writes the section

``--sequence cube-cylinder``: the same frames with ``cube_and_cylinder.cao`` (the cube and the
untextured tube beside it, ``real_data.visp_cube(cylinder=True)``); aligned scores the cube part's
outline as above, the tube's outline is reported beside it; its own section (``HEADING_CUBE_TUBE``).

``--sequence castel``: ViSP's real ``mbt-depth/castel`` (30 frames of a model castle,
``real_data.visp_castel``), scored like the cube and, since that model's outline runs where the
photo has no edge, against the model edges the photo shows and against the depth sensor
(``castel_scores``); its own section (``HEADING_CASTEL``) and picture (``CASTEL_SHEET``).

``--sequence castle-simu``: ViSP's rendered ``mbt-depth/Castle-simu`` (40 frames, a ground-truth
pose per frame, ``real_data.visp_castle_simu``), scored against the ground truth instead; its own
section (``HEADING_CASTLE``), no contact sheet.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import real_data  # noqa: E402
from common import ROOT, markdown_table, publish  # noqa: E402
from peers import CvRapid, Static  # noqa: E402
from gotrack_cv.core.geometry import rotation_error_deg, translation_error  # noqa: E402

HEADING = "Tracking on a real video (benchmarks/track_real.py)"
ALIGNED_PX = 3.0
RAPID = (128, 10, 2)  # search lines, search radius px, compute() calls per frame (docs/FIELD_NOTES.md)
RAPID_NOTE = (f"cv2.rapid Rapid: {RAPID[0]} search lines, {RAPID[1]} px, {RAPID[2]} one-iteration compute() calls "
              "per frame, on the same mesh.")
OURS, RAPID_NAME, STATIC = "ours", "cv2.rapid Rapid", "static (floor)"
OURS_CUBE = "ours, cube part only"
SHEET = "docs/track_real_cube.png"
CASTEL_SHEET = "docs/track_real_castel.png"
HEADING_CASTLE = "Tracking with ground truth: ViSP Castle-simu (benchmarks/track_real.py --sequence castle-simu)"
HEADING_CASTEL = "Tracking on a real video: ViSP castel (benchmarks/track_real.py --sequence castel)"
HEADING_CUBE_TUBE = ("Tracking on a real video with an untextured part: ViSP cube and tube "
                     "(benchmarks/track_real.py --sequence cube-cylinder)")
TUBE_CANNY = (20, 60)  # Canny thresholds of the tube's outline score (its sides are faint at 50/150)
WITHIN = ((50.0, 5.0), (20.0, 2.0))  # (mm, deg) thresholds of the ground-truth table


def make_methods(seq):
    """name -> fresh tracker with ``init(frame, pose)`` / ``update(frame)``; where the model joins
    parts (cube and tube), also ours on the cube part alone (``OURS_CUBE``), as a baseline in the same run."""
    out = {OURS: lambda: gt.TrackerGoTrack.create(seq.model, seq.camera),
           RAPID_NAME: lambda: CvRapid(cv2.rapid.Rapid_create, seq.model, seq.camera, *RAPID),
           STATIC: Static}
    if seq.parts:
        out[OURS_CUBE] = lambda: gt.TrackerGoTrack.create(seq.parts["cube"], seq.camera)
    return out


def lost_for_good(aligned) -> int | None:
    """First frame of the final run of non-aligned frames when that run is longer than 10 frames
    (the method never comes back), else None."""
    a = np.asarray(aligned, bool)
    if a[-1] or len(a) == 0:
        return None
    last = np.flatnonzero(a)
    start = int(last[-1]) + 1 if len(last) else 0
    return start + 1 if len(a) - start > 10 else None  # +1: frame index (frame 0 is the init)


def run(trackers, frames, seq, renderer, edges):
    """Track ``frames[1:]`` from ``seq.pose0`` with every tracker of ``trackers`` (name -> tracker),
    interleaved frame by frame so that a shared machine's load hits them alike; name -> records."""
    recs = {name: dict(init=t.init(frames[0], seq.pose0), ok=[], ms=[], dist=[], event=[], poses=[])
            for name, t in trackers.items()}
    for img in frames[1:]:
        for name, t in trackers.items():
            t0 = time.perf_counter()
            ok, pose = t.update(img)
            rec = recs[name]
            rec["ms"].append((time.perf_counter() - t0) * 1e3)
            rec["ok"].append(bool(ok))
            rec["poses"].append(pose)
            rec["event"].append(t.last_event if isinstance(t, gt.TrackerGoTrack) else "")
    # scored after tracking so that the scoring never competes with the timed calls
    for name, rec in recs.items():
        for k, pose in enumerate(rec["poses"], 1):
            try:
                mask = renderer.render(pose, seq.camera, roi=True).mask
                rec["dist"].append(real_data.contour_edge_distance(frames[k], mask, edges[k]))
            except gt.InvalidInputError:
                rec["dist"].append(float("inf"))
        if isinstance(trackers[name], gt.TrackerGoTrack):
            rec["stats"] = trackers[name].stats.as_dict()
    return recs


def summary(rec):
    ok, dist = np.array(rec["ok"]), np.array(rec["dist"])
    aligned = dist <= ALIGNED_PX
    ms = np.array(rec["ms"])
    f2f = [m for m, e in zip(rec["ms"], rec["event"]) if e == "f2f"]
    lfg = lost_for_good(aligned)
    return dict(init=rec["init"], ok=100 * ok.mean(), aligned=100 * aligned.mean(), agree=100 * (ok == aligned).mean(),
                dist_median=float(np.median(dist)), ms_mean=float(ms.mean()), ms_max=float(ms.max()),
                ms_f2f=float(np.mean(f2f)) if f2f else None, events=dict(Counter(e for e in rec["event"] if e)),
                lost_for_good=lfg)


def castel_scores(seq, frames, edges, recs, renderer):
    """The castel table: each method against the image edges the photo shows and against the depth
    sensor.  Shown edges: the sides of the model's polygons whose points lie within ``ALIGNED_PX`` of a
    Canny edge (median) at the given pose on frame 0; per frame, the median px of their visible
    points (aligned: <= ``ALIGNED_PX``).  Depth: median |sensor - model| depth (mm) on the model's
    pixels.  Returns (table, side names, their points, frame-0 px and mm of the given pose)."""
    X, names = seq.edge_points
    d0 = real_data.edge_points_distance(frames[0], seq.pose0, seq.camera, renderer, X, edges[0])
    sides = sorted(n for n in set(names[~np.isnan(d0)]) if np.nanmedian(d0[names == n]) <= ALIGNED_PX)
    S = X[np.isin(names, sides)]

    def px(k, pose):
        d = real_data.edge_points_distance(frames[k], pose, seq.camera, renderer, S, edges[k])
        return float(np.nanmedian(d)) if np.sum(~np.isnan(d)) >= 10 else float("inf")

    def mm(k, pose):
        return real_data.depth_agreement(seq.depth(k), pose, seq.camera, renderer)

    rows = []
    for name, rec in recs.items():
        e = np.array([px(k, T) for k, T in enumerate(rec["poses"], 1)])
        z = np.array([mm(k, T) for k, T in enumerate(rec["poses"], 1)])
        al, ok = e <= ALIGNED_PX, np.array(rec["ok"])
        rows.append([name, fmt(100 * al.mean()), fmt(100 * (ok == al).mean()), fmt(float(np.median(e)), ".2f"),
                     fmt(float(np.max(e)), ".2f"), fmt(float(np.nanmedian(z)), ".1f"), fmt(float(np.nanmax(z)), ".1f")])
    table = markdown_table(["method", "aligned on shown edges %", "ok = aligned %", "median px", "max px",
                            "depth median mm", "depth max mm"], rows)
    return table, sides, S, px(0, seq.pose0), mm(0, seq.pose0)


def castel_picture(frames, edges, seq, renderer, S, recs, width=400):
    """Frame 0 at the given pose (its outline green within ``ALIGNED_PX`` of a Canny edge, red farther;
    the shown edges' points cyan) beside the last frame (ours green, cv2.rapid red)."""
    img = cv2.cvtColor(frames[0], cv2.COLOR_GRAY2BGR)
    mask = renderer.render(seq.pose0, seq.camera, roi=True).mask
    dist = cv2.distanceTransform((edges[0] == 0).astype(np.uint8), cv2.DIST_L2, 5)
    for c in cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0]:
        for x, y in c[:, 0]:
            cv2.circle(img, (int(x), int(y)), 1, (0, 220, 0) if dist[y, x] <= ALIGNED_PX else (0, 0, 255), -1)
    d = real_data.edge_points_distance(frames[0], seq.pose0, seq.camera, renderer, S, edges[0])
    for u, v in seq.camera.project(S @ seq.pose0[:3, :3].T + seq.pose0[:3, 3])[~np.isnan(d)]:
        cv2.circle(img, (int(round(u)), int(round(v))), 2, (255, 255, 0), -1)
    last = cv2.cvtColor(frames[-1], cv2.COLOR_GRAY2BGR)
    for name, color in ((OURS, (0, 220, 0)), (RAPID_NAME, (0, 0, 255))):
        if name in recs:
            last = gt.viz.draw_contour(last, renderer.render(recs[name]["poses"][-1], seq.camera, roi=True).mask, color, 2)
    return gt.viz.contact_sheet([img, last], cols=2, width=width,
                                labels=["#0 given pose: outline on / off edges, shown edges",
                                        f"#{len(frames) - 1} ours green, cv2.rapid red"])


def tube_notes(seq, frames, recs, d0) -> list:
    """The cube-and-tube run's notes: what "aligned" scores there, and each method's tube outline
    (:data:`TUBE_CANNY` edges): median px over the frames and the share within ``ALIGNED_PX``."""
    r = gt.RaycastRenderer(seq.parts["tube"])
    faint = [cv2.Canny(cv2.GaussianBlur(f, (3, 3), 0), *TUBE_CANNY) for f in frames]
    t0 = real_data.contour_edge_distance(frames[0], r.render(seq.pose0, seq.camera, roi=True).mask, faint[0])
    out = []
    for name, rec in recs.items():
        d = []
        for k, pose in enumerate(rec["poses"], 1):
            try:
                d.append(real_data.contour_edge_distance(frames[k], r.render(pose, seq.camera, roi=True).mask, faint[k]))
            except gt.InvalidInputError:
                d.append(float("inf"))
        out.append(f"{name} {fmt(float(np.median(d)), '.2f')} px, {fmt(100 * np.mean(np.array(d) <= ALIGNED_PX))} %")
    return [f"Every method but `{OURS_CUBE}` (the cube section's tracker and model, as a baseline in this run) "
            "tracks the joined cube-and-tube model (`real_data.visp_cube(cylinder=True)`: the tube is "
            "untextured, 40 mm in radius, and fills most of the silhouette); aligned scores the cube part's outline "
            f"at the estimate exactly as the cube section does (Canny 50/150; the given pose: {d0:.2f} px), "
            "since the tube's sides against the grey wall give few edges at those thresholds.",
            f"The tube's outline at the estimate against Canny {TUBE_CANNY[0]}/{TUBE_CANNY[1]} edges (the given pose: "
            f"{t0:.2f} px), median over the frames and share within {ALIGNED_PX:g} px: " + "; ".join(out) + "."]


def covered(seq, frames, start: int, n: int):
    """Ours with the camera covered (black frames) for ``n`` frames from ``start``: a row of the
    lost-time table (lost updates, their mean and max ms, registration steps, frames until
    re-acquired after the cover, mean re-acquisition ms per lost update)."""
    tr = gt.TrackerGoTrack.create(seq.model, seq.camera)
    tr.init(frames[0], seq.pose0)
    lost_ms, back, regs = [], None, 0
    for k in range(1, len(frames)):
        img = np.zeros_like(frames[k]) if start <= k < start + n else frames[k]
        r0 = tr.stats.registrations
        t0 = time.perf_counter()
        tr.update(img)
        ms = (time.perf_counter() - t0) * 1e3
        if start <= k < start + n or (k >= start + n and back is None):
            lost_ms.append(ms)
            regs += tr.stats.registrations - r0
            if k >= start + n and tr.last_event != "lost":
                back = k - (start + n)
    return [f"frames {start}-{start + n - 1} black", len(lost_ms), fmt(np.mean(lost_ms), ".1f"), fmt(max(lost_ms), ".1f"),
            regs, "-" if back is None else back, fmt(tr.stats.reacquire_ms / max(len(lost_ms), 1), ".1f")]


def _ours_note(st) -> str:
    """The note line with our tracker's counters (``TrackerGoTrack.stats.as_dict()``)."""
    return (f"Ours, stats: {st['frames']} updates, {st['f2f_accepted']} frame-to-frame, "
            f"{st['registrations']} registrations, {st['reacquisitions']} re-acquisitions, {st['lost_frames']} lost")


def fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def contact_sheet(frames, recs, renderer, camera, n=8, width=200):
    """Every method's silhouette outline on ``n`` evenly spaced frames (ours green, cv2.rapid red,
    static blue), small enough for the docs."""
    colors = {OURS: (0, 220, 0), RAPID_NAME: (0, 0, 255), STATIC: (255, 128, 0)}
    idx = np.linspace(1, len(frames) - 1, n).round().astype(int)
    tiles, labels = [], []
    for k in idx:
        img = cv2.cvtColor(frames[k], cv2.COLOR_GRAY2BGR)
        for name, rec in recs.items():
            try:
                img = gt.viz.draw_contour(img, renderer.render(rec["poses"][k - 1], camera, roi=True).mask,
                                          colors[name], 2)
            except gt.InvalidInputError:
                pass
        tiles.append(img)
        labels.append(f"#{k} ours {recs[OURS]['dist'][k - 1]:.1f}px")
    return gt.viz.contact_sheet(tiles, cols=4, width=width, labels=labels)


def gt_errors(rec, poses_gt):
    """Per-frame rotation (deg) and translation (mm) error of ``rec``'s poses against ``poses_gt[1:]``."""
    rot = [rotation_error_deg(T[:3, :3], G[:3, :3]) for T, G in zip(rec["poses"], poses_gt[1:])]
    tra = [translation_error(T[:3, 3], G[:3, 3]) for T, G in zip(rec["poses"], poses_gt[1:])]
    return np.array(rot), np.array(tra)


def main_castle(args):
    """Castle-simu: every method from the ground-truth frame-0 pose, scored against the ground truth."""
    seq = real_data.visp_castle_simu()
    n = args.frames or len(seq.frames)
    frames = [seq.image(i) for i in range(n)]
    edges = [cv2.Canny(cv2.GaussianBlur(f, (3, 3), 0), 50, 150) for f in frames]
    renderer = gt.RaycastRenderer(seq.model)
    d_gt = [real_data.contour_edge_distance(frames[k], renderer.render(seq.poses_gt[k], seq.camera, roi=True).mask,
                                            edges[k]) for k in range(1, n)]
    methods = {k: v for k, v in make_methods(seq).items() if not args.methods or k in args.methods.split(",")}
    recs = run({name: make() for name, make in methods.items()}, frames, seq, renderer, edges)
    rapid_ms = float(np.mean(recs[RAPID_NAME]["ms"])) if RAPID_NAME in recs else None
    rows = []
    for name, rec in recs.items():
        rot, tra = gt_errors(rec, seq.poses_gt)
        ms = float(np.mean(rec["ms"]))
        within = [fmt(100 * np.mean((tra <= mm) & (rot <= deg))) for mm, deg in WITHIN]
        rows.append([name, *within, fmt(float(np.median(rot)), ".2f"), fmt(float(np.median(tra)), ".1f"),
                     fmt(float(rot.max()), ".1f"), fmt(float(tra.max()), ".1f"), fmt(100 * np.mean(rec["ok"])),
                     fmt(float(np.median(rec["dist"])), ".2f"), fmt(ms, ".2f"), fmt(ms / rapid_ms if rapid_ms else None, ".2f"),
                     ", ".join(f"{k} {v}" for k, v in sorted(Counter(e for e in rec["event"] if e).items())) or "-"])
    table = markdown_table(["method", *[f"within {mm / 10:g} cm / {deg:g} deg %" for mm, deg in WITHIN],
                            "median rot deg", "median trans mm", "max rot deg", "max trans mm", "ok %",
                            "median px", "ms mean", "x Rapid", "events"], rows)
    z = [G[2, 3] for G in seq.poses_gt[:n]]
    notes = [f"Data: ViSP `mbt-depth/Castle-simu` (Debian visp-images-data), {n} rendered "
             f"{seq.camera.width}x{seq.camera.height} grey frames with a ground-truth pose each; model: the "
             f"tower and floor parts of `chateau.cao` ({seq.model.diameter:.0f} mm diagonal, {len(seq.model.faces)} "
             f"triangles, no texture; the cube and props in the scene are not in it), {min(z):.0f}-{max(z):.0f} mm "
             "from the camera. Every method starts from the ground-truth frame-0 pose and tracks frames 1.."
             f"{n - 1}; the methods run interleaved frame by frame. Times: wall ms per `update()`, compare only "
             "as ratios within this run (shared machine).",
             "Conventions (`real_data.visp_castle_simu`): `CameraPose/Camera_NNN.txt` is ViSP's cMo in metres "
             "(model->camera, used as given: the model's vertices then land on the image's Canny edges, "
             "median 1.0-1.5 px; its inverse puts them off the image); intrinsics px = py = 700, u0 = 320, "
             "v0 = 240 from `Config/chateau.xml`.",
             f"Within X cm / Y deg: translation error <= X and rotation error <= Y against the ground truth. "
             f"5 cm is {500 / seq.model.diameter * 10:.0f} % of the model's diagonal (loose for this small scene), "
             "hence also the tighter 2 cm / 2 deg. median px: the contour-to-edge distance of the track_real "
             f"cube table (the ground-truth poses themselves score median {np.median(d_gt):.2f} px here: the "
             "floor's outline meets props and shadows, so px is only a secondary score).",
             RAPID_NOTE]
    if OURS in recs:
        notes.append(_ours_note(recs[OURS]["stats"]))
    publish(args.doc, HEADING_CASTLE, notes, [table])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequence", choices=("cube", "cube-cylinder", "castel", "castle-simu"), default="cube",
                    help="ViSP mbt/cube (with the cube model, or the cube-and-tube model), mbt-depth/castel "
                         "(real, scored against image edges) or mbt-depth/Castle-simu (ground truth)")
    ap.add_argument("--frames", type=int, default=0, help="use only the first N frames (0: all of the sequence)")
    ap.add_argument("--methods", default="", help="comma-separated subset (default: all of the sequence's)")
    ap.add_argument("--sheet", default=SHEET, help="contact sheet PNG path ('' for none)")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    warnings.filterwarnings("ignore", message=".*renders mid-grey.*")
    if args.sequence == "castle-simu":
        return main_castle(args)
    castel, tube = args.sequence == "castel", args.sequence == "cube-cylinder"
    seq = real_data.visp_castel() if castel else real_data.visp_cube(cylinder=tube)
    n = args.frames or len(seq.frames)
    frames = [seq.image(i) for i in range(n)]
    edges = [cv2.Canny(cv2.GaussianBlur(f, (3, 3), 0), 50, 150) for f in frames]
    renderer = gt.RaycastRenderer(seq.parts["cube"] if tube else seq.model)  # what "aligned" scores
    d0 = real_data.contour_edge_distance(frames[0], renderer.render(seq.pose0, seq.camera, roi=True).mask, edges[0])
    methods = {k: v for k, v in make_methods(seq).items() if not args.methods or k in args.methods.split(",")}
    recs = run({name: make() for name, make in methods.items()}, frames, seq, renderer, edges)
    res = {name: summary(rec) for name, rec in recs.items()}
    rapid_ms = res[RAPID_NAME]["ms_mean"] if RAPID_NAME in res else None
    rows = [[name, "yes" if r["init"] else "no", fmt(r["ok"]), fmt(r["aligned"]), fmt(r["agree"]),
             fmt(r["dist_median"], ".2f"), fmt(r["ms_mean"], ".2f"), fmt(r["ms_f2f"], ".2f"), fmt(r["ms_max"], ".1f"),
             fmt(r["ms_mean"] / rapid_ms if rapid_ms else None, ".2f"),
             ", ".join(f"{k} {v}" for k, v in sorted(r["events"].items())) or "-",
             "no" if r["lost_for_good"] is None else f"from frame {r['lost_for_good']}"]
            for name, r in res.items()]
    table = markdown_table(["method", "init ok", "ok %", "aligned %", "ok = aligned %", "median px", "ms mean",
                            "ms f2f-only", "ms max", "x Rapid", "events", "lost for good"], rows)
    what = ("`mbt-depth/castel`", "four-part castle CAD model (`chateau.cao`: floor, tower walls, front-door "
            "wall, slope; ") if castel else ("`mbt/cube`", "cube-and-tube CAD model (`cube_and_cylinder.cao`: "
            "the bare cube and a 40 mm-radius cylinder, drawn 400 mm long; ") if tube else ("`mbt/cube`", "bare cube CAD model (")
    notes = [f"Data: ViSP {what[0]} (Debian visp-images-data), {n} real {seq.camera.width}x{seq.camera.height} "
             f"grey frames, {what[1]}{seq.model.diameter:.0f} mm diagonal, {len(seq.model.faces)} "
             "triangles, no texture); every method starts from the given frame-0 pose and tracks frames 1.."
             f"{n - 1}. Times are wall ms per `update()` on grey frames read before tracking; the methods "
             "run interleaved frame by frame, so that the machine's load affects them alike.",
             f"Aligned: contour-to-edge distance <= {ALIGNED_PX:g} px (mean px from the outer contour of the "
             "silhouette at the estimate to the nearest Canny edge, 3x3 blur, 50/150; the given frame-0 pose "
             f"scores {d0:.2f} px). ok = aligned %: frames whose `ok` equals aligned. Lost for good: the final "
             "run of non-aligned frames is longer than 10 frames.",
             RAPID_NOTE + " The machine is shared: compare times only as ratios within this run."]
    if OURS in recs:
        st = recs[OURS]["stats"]
        notes.append(_ours_note(st) + "; mean ms by stage: "
                     + (", ".join(f"{k} {v:.2f}" for k, v in st["stage_ms"].items()) or "-"))
    if castel:
        notes.append("Conventions (`real_data.visp_castel`): `chateau.0.pos` is the frame-0 cMo (model->camera) as "
                     "a translation in metres then a theta-u rotation (rad), used as given: the model's vertices then "
                     "lie 0.22-0.38 m in front of the camera on the tower's corners (its inverse, or the rotation "
                     "read first, puts them behind the camera or off the image); intrinsics px = py = 615.17, "
                     "u0 = 312.19, v0 = 243.44 from `chateau.xml`.")
        rel = ", ".join(f"{name} {fmt(100 * np.mean(np.array(rec['dist']) <= d0 + ALIGNED_PX))} %"
                        for name, rec in recs.items())
        notes.append(f"The given frame-0 pose itself scores {d0:.2f} px against the {ALIGNED_PX:g} px of aligned; as "
                     f"a relative score, frames within {ALIGNED_PX:g} px of that (<= {d0 + ALIGNED_PX:.2f} px): {rel}.")
        castel_table, sides, S, e0, z0 = castel_scores(seq, frames, edges, recs, renderer)
        notes.append(
            "Why the outline score cannot show alignment here: `real_data` reads all of `chateau.cao` (its four "
            "`load()`ed parts hold points and polygon faces only: no lines, faces from lines, cylinders or "
            "circles); the model is ViSP's simplified castle, and its outline runs where the photo has no edge: "
            "the roofless tower's far top edges (the real roof and merlons stand above them), the floor's far "
            "edges (behind the unmodelled ramparts), the front wall's foot (in the rocks), the slope's far end. "
            "Where the photo shows the model's edges, the given pose sits on them: the table below scores the "
            f"{len(sides)} polygon sides within {ALIGNED_PX:g} px (median) of a Canny edge at the given pose on "
            f"frame 0 ({', '.join(s.replace('chateau_', '') for s in sides)}; part.face.side), median px of their "
            f"visible points per frame (the given pose: {e0:.2f} px on frame 0), and, independent of the image "
            "edges, the castel's depth images (the SR300 beside the colour camera: `depth_M_color.txt`, its "
            "intrinsics from `chateau_depth.xml`, distortion and depth unit as ViSP's castel example uses them): "
            "median |sensor - model depth| on the model's pixels (the given pose: "
            f"{z0:.1f} mm on frame 0). Shown edges are chosen with the given pose on frame 0, so they measure "
            "how each method keeps to where that pose put the model; the static pose shows how far the "
            "camera moves.")
    if castel and args.sheet:
        path = ROOT / (CASTEL_SHEET if args.sheet == SHEET else args.sheet)
        cv2.imwrite(str(path), castel_picture(frames, edges, seq, renderer, S, recs), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        notes.append(f"Picture: [{path.name}]({path.name}) (frame 0 at the given pose: its outline green where a "
                     f"Canny edge is within {ALIGNED_PX:g} px, red where none is; cyan: the shown edges' points; the "
                     f"last frame with ours green and cv2.rapid red; {path.stat().st_size // 1024} KB).")
    if tube:
        notes += tube_notes(seq, frames, recs, d0)
    if args.sheet and args.sequence == "cube" and len(recs) == len(make_methods(seq)):
        sheet = contact_sheet(frames, recs, renderer, seq.camera)
        path = ROOT / args.sheet
        cv2.imwrite(str(path), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        notes.append(f"Contact sheet: [{args.sheet}]({Path(args.sheet).name}) (ours green, cv2.rapid red, static "
                     f"blue; {path.stat().st_size // 1024} KB).")
    tables = [table] + ([castel_table] if castel else [])
    if OURS in recs and n > 120:
        lost = markdown_table(["ours, camera covered", "lost updates", "ms mean", "ms max", "registration steps",
                               "frames to re-acquire", "re-acquisition ms per lost update"],
                              [covered(seq, frames, 100, 15)])
        tables += [f"Time while lost (`budget_ms` = {gt.TrackerGoTrack.Params().recovery.budget_ms:g}): the same run with "
                   "15 black frames; lost updates include the first one back.", lost]
    publish(args.doc, HEADING_CASTEL if castel else HEADING_CUBE_TUBE if tube else HEADING, notes, tables)


if __name__ == "__main__":
    main()
