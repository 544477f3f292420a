"""Exact before / after comparisons of the tracker: ours only, under a fake clock.

The lost updates are budgeted in wall time (``budget_ms``), so two runs of the same tracker on a
shared machine differ wherever it is lost.  Here the tracker's modules read a clock that advances
``--tick`` ms per reading instead (counted work, as tests/test_track.py's budget test does): a
run is deterministic, whatever the load, and two code trees compare exactly.  Run it once per
tree and compare the totals (lines starting with TOTAL):

    PYTHONPATH=/path/to/old/tree python benchmarks/track_ab.py --set recovery --split dev
    PYTHONPATH=$PWD python benchmarks/track_ab.py --set recovery --split dev
    PYTHONPATH=$PWD python benchmarks/track_ab.py --set rbot        # track_rbot.py --quick's sequences
    PYTHONPATH=$PWD python benchmarks/track_ab.py --network 3       # the same tree, the GoTrack network's search hypothesis on

``--network K``: ``recovery.search.network_every`` = K (``--decoder``: its decoder ONNX); the
network's registration is not budgeted, so its cost is not in these numbers: track_recovery.py
``--network`` measures the lost updates' time.

``--set recovery``: benchmarks/track_recovery.py's sequences of one split (its module docstring),
scored as there (frames where >= 10 % of the object is seen); ``--set rbot``: track_rbot.py
--quick's (3 objects x 5 variants x 60 frames, x2 on regular).  Times are not measured (see the
benchmarks themselves); success is RBOT's 5 cm / 5 deg, ok=success pools both passes; recovered
and false re-acquisitions (no-reset pass) as track_recovery.py counts them.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gotrack_cv as gt  # noqa: E402
import track_rbot  # noqa: E402
import track_recovery  # noqa: E402
from gotrack_cv.data import events, motion, synthetic  # noqa: E402
from real_data import lmo_models  # noqa: E402


class FakeClock:
    """A stand-in for ``time``: every reading advances ``tick_ms``."""

    def __init__(self, tick_ms: float):
        self.t, self.tick = 0.0, tick_ms / 1e3

    def perf_counter(self) -> float:
        self.t += self.tick
        return self.t


def use_fake_clock(tick_ms: float) -> None:
    """Every timing read of the tracker's modules goes to one :class:`FakeClock`."""
    from gotrack_cv.tracking import reacquire, step, track
    clock = FakeClock(tick_ms)
    for mod in (track, step, reacquire):
        mod.time = clock


def recovery_jobs(split: str, cache: str):
    """(label, model, frames, poses, seen, return window or None) of track_recovery.py's sequences of ``split``."""
    lmo, camera = lmo_models(), synthetic.rbot_camera()
    names, variants = track_recovery.SPLITS[split]
    for oi, name in enumerate(names):
        model = track_recovery.make_object(name, lmo)
        for vi, (event, renderer) in enumerate(variants):
            seed = 1000 * (split != "dev") + 100 * oi + 10 * vi  # as track_recovery.py (--seed 0)
            frames, poses, shown = track_recovery.load_sequence(model, camera, name, event, renderer, 90, seed, cache)
            window = events.event_window(shown) if event != "passing" else None
            yield f"{name} {event} {renderer}", model, frames, poses, shown[1:] >= track_recovery.SEEN, window


def rbot_jobs(cache: str):
    """(label, model, frames, poses, seen, None) of track_rbot.py --quick's sequences."""
    objs, camera = track_rbot.objects(track_rbot.QUICK_OBJECTS), synthetic.rbot_camera()
    jobs = [(k, v, 1.0) for k in objs for v in motion.MOTION_VARIANTS] + [(k, "regular", 2.0) for k in objs]
    for k, v, speed in jobs:
        seed = 100 * list(objs).index(k) + 10 * motion.MOTION_VARIANTS.index(v) + int(speed)  # as track_rbot.py
        frames, poses = track_rbot.load_sequence(objs[k], camera, k, v, 60, seed, speed, cache)
        yield f"{k} {v} x{speed:g}", objs[k], frames, poses, np.ones(len(frames) - 1, bool), None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", choices=("recovery", "rbot"), default="recovery")
    ap.add_argument("--split", choices=tuple(track_recovery.SPLITS), default="dev", help="--set recovery's split")
    ap.add_argument("--tick", type=float, default=3.0, help="fake ms per clock reading")
    ap.add_argument("--cache", default="", help="folder of rendered sequences (default: the benchmark's own)")
    ap.add_argument("--network", type=int, default=0, help="recovery.search.network_every (0: off, the default)")
    ap.add_argument("--network-iterations", type=int, default=1, help="recovery.search.network_iterations")
    ap.add_argument("--decoder", help="recovery.search.network_kwargs model=: the GoTrack decoder ONNX (default: the shipped one)")
    args = ap.parse_args()
    params = track_recovery.network_params(args.network, args.network_iterations, args.decoder)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    use_fake_clock(args.tick)
    camera = synthetic.rbot_camera()
    jobs = (recovery_jobs(args.split, args.cache or "/tmp/gotrack_recovery_cache") if args.set == "recovery"
            else rbot_jobs(args.cache or "/tmp/rbot_cache"))
    groups: dict = {}  # label -> (frames, with-reset successes, without, ok agreements)
    events_seen, recovered, false = 0, 0, 0  # return windows, recoveries within RECOVER_IN, false re-acquisitions
    for label, model, frames, poses, seen, window in jobs:
        wr, nr = (track_recovery.run_pass(gt.TrackerGoTrack.create(model, camera, params), frames, poses, reset)
                  for reset in (True, False))
        agree = np.r_[(wr["ok"] == wr["success"])[seen], (nr["ok"] == nr["success"])[seen]]
        row = (int(seen.sum()), wr["success"][seen].sum(), nr["success"][seen].sum(), agree.mean())
        groups[label] = row
        rec = track_recovery.recovery(nr, None, window)
        events_seen += window is not None
        recovered += rec is not None and rec <= track_recovery.RECOVER_IN
        false += int((nr["reacquired"] & ~nr["success"]).sum())
        print(f"{label}: with reset {100 * row[1] / row[0]:.1f} %, without {100 * row[2] / row[0]:.1f} %, "
              f"ok=success {100 * row[3]:.1f} %, recovery {rec if window is not None else '-'}", flush=True)
    n = sum(r[0] for r in groups.values())
    tot = [sum(r[i] for r in groups.values()) / n for i in (1, 2)] + [sum(r[0] * r[3] for r in groups.values()) / n]
    print(f"TOTAL ({args.set} {args.split if args.set == 'recovery' else 'quick'}, {len(groups)} sequences, tick "
          f"{args.tick:g} ms, network {args.network}x{args.network_iterations}): with reset {100 * tot[0]:.1f} %, "
          f"without {100 * tot[1]:.1f} %, ok=success {100 * tot[2]:.1f} %, recovered in {track_recovery.RECOVER_IN} "
          f"{recovered} / {events_seen}, false re-acquisitions {false}")


if __name__ == "__main__":
    main()
