"""Losing the object and finding it again: RBOT-like motion with one recovery event per sequence
(gotrack_cv.data.events): a rigid object passing in front, a board hiding the object completely for
20 frames, the object leaving the image and coming back; drawn by the tracker's own ray caster
("lambert") or by a Blinn-Phong renderer with specular highlights, colour jitter and clutter
("phong"); LM-O meshes, grey meshes and printed cartons.

Two splits: ``dev`` (the objects and variants tuning may look at) and ``held-out`` (other objects,
and the Phong renderer's blackout and leave variants: no tuning looks at them; report them apart).

Scored on the frames where the object is seen (``shown >= 0.1``), with RBOT's 5 cm / 5 deg success:
with reset (re-init at the failed frame's ground truth) and without.  For the blackout and leave
events: frames from the object's return (half of it seen again) to the first frame that is both
successful and ok (recovered within 10 frames or not); for every sequence, re-acquisitions that
are false (reported at a pose that fails) and wrong (not followed by a successful frame within 5
updates: the restart was not on the object), against the lost updates; and the time of lost
updates against ``budget_ms``.  cv2.rapid (the classical peer) and a static tracker run on the same frames.

    python benchmarks/track_recovery.py --quick                     # dev split, 2 objects
    python benchmarks/track_recovery.py --doc docs/BENCHMARKS.md    # both splits
    python benchmarks/track_recovery.py --quick --network 3         # + ours with the network's search hypothesis

``--network K`` adds the row ``ours+net``: ours with ``recovery.search.network_every`` = K (the GoTrack
network's registration from the last good pose as a search hypothesis, issue 32; ``--decoder``: its
decoder ONNX), on the same frames in the same run.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
from common import markdown_table, provenance, write_section  # noqa: E402
from refine_real import auroc, untextured  # noqa: E402
from track_rbot import OURS, RAPID, STATIC, fmt, jpeg_stream, make_methods, read_stream  # noqa: E402
from real_data import lmo_models  # noqa: E402
from gotrack_cv.app.eval import rbot_step  # noqa: E402
from gotrack_cv.data import events, synthetic  # noqa: E402
from gotrack_cv.data.meshes import printed_carton  # noqa: E402
from gotrack_cv.tracking.search import SearchParams  # noqa: E402

HEADING = "Losing and finding the object (benchmarks/track_recovery.py)"
LMO = {"ape": 1, "can": 5, "cat": 6, "driller": 8, "duck": 9, "glue": 11}
SPLITS = {
    "dev": (("ape", "driller", "carton A", "duck grey"),
            (("passing", "lambert"), ("blackout", "lambert"), ("leave", "lambert"), ("passing", "phong"))),
    "held-out": (("can", "cat grey", "carton B"),
                 tuple((e, r) for e in events.EVENTS for r in events.RENDERERS)),
}
QUICK = (("ape", "carton A"), (("blackout", "lambert"), ("leave", "lambert"), ("passing", "lambert")))
SEEN = 0.1         # frames with less of the object seen are not scored
RECOVER_IN = 10    # frames after the object's return within which a recovery counts
SETTLE = 5         # a re-acquisition with no successful frame among its first this many is a wrong one
NET = "ours+net"   # ours with the network's search hypothesis (--network)
TRACKERS = (OURS, NET)  # the rows with the tracker's own numbers (ok, re-acquisitions, lost updates)


def network_params(every: int, iterations: int = 1, decoder=None):
    """TrackerGoTrack.Params with the network's search hypothesis every ``every`` searching updates
    (None for 0: the defaults)."""
    if every <= 0:
        return None
    p = gt.TrackerGoTrack.Params()
    p.recovery.search = SearchParams(network_every=every, network_iterations=iterations,
                                     network_kwargs={"model": decoder} if decoder else {})
    return p


def make_object(name: str, lmo: dict):
    if name.startswith("carton"):
        return (printed_carton((180.0, 120.0, 60.0), seed=1, name=name) if name.endswith("A")
                else printed_carton((140.0, 95.0, 45.0), seed=2, name=name))
    m = lmo[LMO[name.split()[0]]]
    return untextured(m) if name.endswith("grey") else m


def load_sequence(model, camera, name, event, renderer, n, seed, cache):
    """(frames [N] BGR after a JPEG round trip, poses (N, 4, 4), shown (N,)), cached as JPEG files."""
    path = Path(cache) / f"{name.replace(' ', '_')}_{event}_{renderer}_{seed}_{n}"
    if (path / "shown.npy").exists():
        return (*read_stream(path, n), np.load(path / "shown.npy"))
    gen = events.event_sequence(model, camera, n, seed, event, renderer)
    frames, poses, metas = jpeg_stream(gen, n, path, f"render {name} {event} {renderer}")
    shown = np.array([m["shown"] for m in metas])
    np.save(path / "shown.npy", shown)
    return frames, poses, shown


def run_pass(tracker, frames, poses, reset):
    """Frames 1..N-1 from the ground truth at frame 0: per-frame success, ok, score, ms, lost, event."""
    tracker.init(frames[0], poses[0])
    rec = {k: [] for k in ("success", "ok", "score", "ms", "lost", "reacquired")}
    resets = 0
    for img, T in zip(frames[1:], poses[1:]):
        s = rbot_step(tracker, img, T, reset=reset)
        rec["success"].append(s.success), rec["ok"].append(s.ok), rec["score"].append(s.score)
        rec["ms"].append(s.seconds * 1e3)
        ev = getattr(tracker, "last_event", "")
        rec["lost"].append(ev == "lost"), rec["reacquired"].append(ev == "reacquired")
        resets += int(s.reset)
    out = {k: np.array(v) for k, v in rec.items()}
    out["resets"] = resets
    return out


def recovery(rec, shown, window):
    """(frames from the object's return to the first successful ok frame or None, ...) of a no-reset pass."""
    if window is None:
        return None
    back = window[1] - 1  # record index of frame window[1] (records start at frame 1)
    good = np.flatnonzero(rec["success"][back:] & rec["ok"][back:])
    return int(good[0]) if len(good) else None


def score_sequence(res, shown, event):
    """Per method: the numbers of one sequence (see the module docstring)."""
    seen = shown[1:] >= SEEN
    window = events.event_window(shown) if event != "passing" else None
    out = {}
    for name, (wr, nr) in res.items():
        d = dict(frames=int(seen.sum()), success=100 * wr["success"][seen].mean(), resets=wr["resets"],
                 success_nr=100 * nr["success"][seen].mean(), ms=float(wr["ms"].mean()))
        if name in TRACKERS:
            ok = np.r_[wr["ok"][seen], nr["ok"][seen]]
            succ = np.r_[wr["success"][seen], nr["success"][seen]]
            d.update(ok=ok, succ=succ, score=np.r_[wr["score"][seen], nr["score"][seen]],
                     lost=int(nr["lost"].sum()), false_reacq=int((nr["reacquired"] & ~nr["success"]).sum()),
                     wrong_reacq=sum(not nr["success"][r:r + SETTLE].any() for r in np.flatnonzero(nr["reacquired"])),
                     reacq=int(nr["reacquired"].sum()), lost_ms=list(nr["ms"][nr["lost"]]))
        if window is not None:
            d["recovery"] = recovery(nr, shown, window)
        out[name] = d
    return out


def summarise(rows):
    """Pooled numbers of a list of per-sequence dicts of one method."""
    f = np.array([r["frames"] for r in rows], float)
    out = dict(frames=int(f.sum()), success=float(np.dot(f, [r["success"] for r in rows]) / f.sum()),
               resets=sum(r["resets"] for r in rows),
               success_nr=float(np.dot(f, [r["success_nr"] for r in rows]) / f.sum()),
               ms=float(np.mean([r["ms"] for r in rows])))
    rec = [r["recovery"] for r in rows if "recovery" in r]
    if rec:
        got = [x for x in rec if x is not None and x <= RECOVER_IN]
        out.update(events=len(rec), recovered=100 * len(got) / len(rec),
                   rec_frames=float(np.median(got)) if got else None)
    if "ok" in rows[0]:
        ok, succ = np.concatenate([r["ok"] for r in rows]), np.concatenate([r["succ"] for r in rows])
        lost = sum(r["lost"] for r in rows)
        lost_ms = np.concatenate([r["lost_ms"] for r in rows]) if lost else np.zeros(0)
        out.update(ok_agree=100 * float(np.mean(ok == succ)), auroc=auroc(np.concatenate([r["score"] for r in rows]), succ),
                   lost=lost, false_reacq=sum(r["false_reacq"] for r in rows), reacq=sum(r["reacq"] for r in rows),
                   wrong_reacq=sum(r["wrong_reacq"] for r in rows),
                   lost_ms=float(lost_ms.mean()) if len(lost_ms) else None,
                   lost_max=float(lost_ms.max()) if len(lost_ms) else None)
    return out


def table(groups, key_header, methods=None):
    """One row per group and method (``methods``: those only; default all)."""
    rows = []
    for key, by_method in groups.items():
        rapid = by_method[RAPID]["ms"]
        for name, s in by_method.items():
            if methods is not None and name not in methods:
                continue
            ours = name in TRACKERS
            rows.append([*key, name, fmt(s["success"]), s["resets"], fmt(s["success_nr"]),
                         fmt(s.get("recovered")) if "recovered" in s else "-",
                         fmt(s.get("rec_frames"), ".0f") if "recovered" in s else "-",
                         f"{s['false_reacq']} / {s['wrong_reacq']} / {s['reacq']}; {s['lost']}" if ours else "-",
                         fmt(s["ok_agree"]) if ours else "-", fmt(s["auroc"], ".3f") if ours else "-",
                         fmt(s["ms"], ".2f"), fmt(s["ms"] / rapid, ".2f") if name != STATIC else "-",
                         f"{fmt(s['lost_ms'], '.1f')} / {fmt(s['lost_max'], '.1f')}" if ours else "-"])
    return markdown_table([*key_header, "method", "success w/ reset %", "resets", "success w/o reset %",
                           f"recovered in {RECOVER_IN} %", "median frames to recover",
                           "re-acq. false / wrong / all; lost updates", "ok=success %", "AUROC", "ms",
                           "x cv2.rapid", "lost ms mean / max"], rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=90, help="frames per sequence (the event starts at 30)")
    ap.add_argument("--splits", default="dev,held-out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default="/tmp/gotrack_recovery_cache", help="folder for rendered sequences")
    ap.add_argument("--quick", action="store_true", help="dev: ape and carton A, lambert blackout / leave / passing")
    ap.add_argument("--network", type=int, default=0, help=f"add {NET}: recovery.search.network_every (0: no such row)")
    ap.add_argument("--network-iterations", type=int, default=1, help="its recovery.search.network_iterations")
    ap.add_argument("--decoder", help="its recovery.search.network_kwargs model=: the GoTrack decoder ONNX (default: shipped)")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    net = network_params(args.network, args.network_iterations, args.decoder)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    splits = {"dev": QUICK} if args.quick else {s: SPLITS[s] for s in args.splits.split(",")}
    lmo = lmo_models()
    camera = synthetic.rbot_camera()
    prov = provenance()
    t0 = time.perf_counter()
    per = {}  # (split, object, event, renderer) -> per-method numbers
    for split, (names, variants) in splits.items():
        for oi, name in enumerate(names):
            model = make_object(name, lmo)
            for vi, (event, renderer) in enumerate(variants):
                seed = args.seed + 1000 * (split != "dev") + 100 * oi + 10 * vi
                frames, poses, shown = load_sequence(model, camera, name, event, renderer, args.frames, seed, args.cache)
                t1 = time.perf_counter()
                res = {}
                makers = make_methods(model, camera)
                if net is not None:
                    makers[NET] = lambda: gt.TrackerGoTrack.create(model, camera, net)  # noqa: B023 (used in this loop)
                for mname, make in makers.items():
                    res[mname] = (run_pass(make(), frames, poses, True), run_pass(make(), frames, poses, False))
                per[(split, name, event, renderer)] = sc = score_sequence(res, shown, event)
                o = sc[OURS]
                print(f"{split} {name} {event} {renderer}: ours {o['success']:.1f} / {o['success_nr']:.1f} % "
                      f"recovery {o.get('recovery', '-')} false re-acq {o['false_reacq']} / lost {o['lost']}; "
                      + (f"ours+net {sc[NET]['success']:.1f} / {sc[NET]['success_nr']:.1f} % recovery "
                         f"{sc[NET].get('recovery', '-')} false {sc[NET]['false_reacq']}; " if net is not None else "")
                      + f"rapid {sc[RAPID]['success']:.1f} / {sc[RAPID]['success_nr']:.1f} %; "
                      f"{time.perf_counter() - t1:.0f} s", flush=True)
    wall = time.perf_counter() - t0
    methods = list(next(iter(per.values())))

    def group(keyf):
        out = {}
        for key, sc in per.items():
            for m in methods:
                out.setdefault(keyf(*key), {n: [] for n in methods})[m].append(sc[m])
        return {k: {m: summarise(v) for m, v in d.items()} for k, d in out.items()}

    body = "\n".join([
        f"- Command: `{prov['command']}`",
        f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`; wall {wall / 60:.1f} min. "
        "Compare times only as ratios within this run.",
        f"- Data: `gotrack_cv.data.events.event_sequence`, RBOT camera and motion, {args.frames} frames, the event "
        "from frame 30 (8 in, 20 held, 8 out), JPEG q95; dev and held-out splits of objects and variants (module "
        "docstring). Scored where >= 10 % of the object is seen. Recovered: successful and ok within "
        f"{RECOVER_IN} frames of half the object being seen again (no-reset pass). Re-acquisitions: false = at a "
        f"failing pose, wrong = no success in the next {SETTLE} frames; per lost update. ok=success, AUROC: both passes.",
        "", "By split:", "", table(group(lambda s, o, e, r: (s,)), ["split"]),
        "", "Ours by split and event (both renderers):", "",
        table(group(lambda s, o, e, r: (s, e)), ["split", "event"], methods=TRACKERS),
        "", "By split and variant:", "", table(group(lambda s, o, e, r: (s, f"{e} {r}")), ["split", "variant"]),
        "", "By split and object:", "", table(group(lambda s, o, e, r: (s, o)), ["split", "object"])])
    print(body)
    if args.doc:
        write_section(args.doc, HEADING, body)


if __name__ == "__main__":
    main()
