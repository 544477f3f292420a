"""Dataset-scale evaluation: ``gotrack-cv eval`` serial vs ``--workers 2`` vs ``--ray`` (local).

Generates a 4-object BOP dataset (one textured box per scene, ``write_bop``, RBOT camera 640x512)
and runs the same evaluation (``gotrack_cv.app.eval.evaluate``, what ``gotrack-cv eval`` calls) on each
engine, each run starting cold (meshes and what is built from them are loaded again): serial, 2
local worker processes, a local Ray with 2 CPUs; ``--repeats 2`` runs them in the order
serial, workers, ray, ray, workers, serial and averages, so that a load that drifts during the run
(a shared machine) weighs on every engine alike.  Prints and publishes the wall time
ratio against serial, the per-task overhead (``(workers x wall - sum of task times) / tasks``: worker
start-up, imports, scheduling, idle ends), the task time inflation (sum of task times against the
serial run's: 2 processes sharing the cores and caches) and whether every result (records in order,
BOP CSV without the time column, summary without ms) equals the serial run's; then the arithmetic
for YCB-V's 4123 BOP19 targets on a 10-node cluster from the measured per-target time.

    nice -n 5 python benchmarks/eval_scale.py --quick
    nice -n 5 python benchmarks/eval_scale.py --frames 40 --repeats 2 --doc docs/BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import markdown_table, publish  # noqa: E402

HEADING = "Dataset-scale evaluation (benchmarks/eval_scale.py)"
YCBV_TARGETS = 4123  # BOP19 test targets of YCB-V
CLUSTER_NODES = 10


def make_dataset(root: Path, objects: int, frames: int, seed: int) -> Path:
    """``objects`` scenes with one textured box each (obj ids 1..objects); returns the split folder."""
    from gotrack_cv.data import meshes, synthetic
    from gotrack_cv.data.bop import read_models_info, write_models_info

    camera = synthetic.rbot_camera()
    infos = {}
    for i in range(1, objects + 1):
        model = meshes.textured_box(seed=seed + i)
        seq = synthetic.make_sequence(model, camera, frames, seed=seed + i)
        synthetic.write_bop(seq, root, model, camera, obj_id=i, scene_id=i)
        infos.update(read_models_info(root / "models" / "models_info.json"))  # write_bop writes its object's only
    write_models_info(root / "models" / "models_info.json", infos)
    return root / "test"


def csv_rows(path: Path) -> list:
    with open(path, newline="") as f:
        return [row[:-1] for row in csv.reader(f)]  # all columns but time


def run(split: Path, params, engine, out: Path):
    from gotrack_cv.app import eval as ev

    ev._load_mesh_version.cache_clear()  # every run starts cold, like a fresh `gotrack-cv eval` on new nodes:
    os.environ["GOTRACK_CV_CACHE"] = str(out / "cache")  # no mesh or viewpoint cache from an earlier run
    t0 = time.perf_counter()
    report = ev.evaluate(split, params, engine=engine)
    report.write(out)
    return report, time.perf_counter() - t0


def comparable(report):
    recs = [{k: (v.tolist() if k == "pose" else v) for k, v in r.items() if k != "time"} for r in report.records]
    return recs, [(n, {k: v for k, v in s.items() if k != "ms"}) for n, s in report.summary]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40, help="images per object (one scene each)")
    ap.add_argument("--mode", default="refine", choices=("refine", "track"))
    ap.add_argument("--chunk", type=int, default=10, help="refine mode: images per task")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--engines", default="serial,workers,ray", help="subset of serial,workers,ray")
    ap.add_argument("--data", help="dataset folder to write (default: a temporary folder, removed)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per engine, in alternating order (ABC CBA ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="2 objects x 6 frames, chunk 3: a smoke test")
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    if args.quick:
        args.objects, args.frames, args.chunk = 2, 6, 3
    from gotrack_cv.app.eval import EvalParams
    from gotrack_cv.app.parallel import Engine

    tmp = None if args.data else Path(tempfile.mkdtemp(prefix="gotrack_eval_scale_"))
    root = Path(args.data) if args.data else tmp
    try:
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        split = make_dataset(root / "dataset", args.objects, args.frames, args.seed)
        t_gen = time.perf_counter() - t0
        params = EvalParams(mode=args.mode, chunk=args.chunk, seed=args.seed)
        engines = {"serial": Engine(workers=1), "workers": Engine(workers=args.workers),
                   "ray": Engine(workers=args.workers, ray="local")}
        wanted = [e.strip() for e in args.engines.split(",") if e.strip()]
        if "ray" in wanted:
            try:
                import ray  # noqa: F401
            except ImportError:
                print("ray is not installed (pip install gotrack_cv[ray]): skipping --ray")
                wanted.remove("ray")
        results = {}
        for rep in range(args.repeats):
            for name in (wanted if rep % 2 == 0 else wanted[::-1]):
                out = root / f"eval_{name}_{rep}"
                report, wall = run(split, params, engines[name], out)
                r = results.setdefault(name, dict(runs=[], walls=[], loads=[]))
                r["runs"].append((report, csv_rows(next(out.glob("*.csv")))))
                r["walls"].append(wall)
                r["loads"].append(os.getloadavg()[0])
                print(f"{name}: {wall:.1f} s")
        for r in results.values():
            r["report"], r["csv"] = r["runs"][0]
            r["busy"] = sum(sum(rp.task_seconds) for rp, _ in r["runs"]) / len(r["runs"])
            r["cpu"] = sum(sum(rp.task_cpu_seconds) for rp, _ in r["runs"]) / len(r["runs"])
            r["wall"], r["load"] = sum(r["walls"]) / len(r["walls"]), max(r["loads"])
        load1 = os.getloadavg()[0]
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)

    base = results.get("serial")
    rows, n_targets = [], None
    for name, r in results.items():
        rep, wall = r["report"], r["wall"]
        n_tasks, n_targets = len(rep.task_seconds), len(rep.records)
        busy = r["busy"]  # sum of task times, mean over the runs
        k = 1 if name == "serial" else args.workers
        same = all(comparable(rp) == comparable(base["report"]) and c == base["csv"] for rp, c in r["runs"]) \
            if base else None
        walls = f"{wall:.1f}" + (f" ({', '.join(f'{w:.0f}' for w in r['walls'])})" if len(r["walls"]) > 1 else "")
        rows.append([engines[name].label, walls, f"{base['wall'] / wall:.2f}" if base else "-",
                     f"{n_tasks} ({rep.run.attempts} attempts)", f"{busy:.1f}",
                     f"{busy / base['busy']:.2f}" if base else "-", f"{r['cpu']:.1f}",
                     f"{(k * wall - busy) / n_tasks:.2f}", f"{1e3 * busy / n_targets:.0f}",
                     f"{rep.run.startup_s:.1f}", "-" if same is None else ("yes" if same else "NO"),
                     f"{r['load']:.1f}"])
    table = markdown_table(["engine", "wall s (mean of runs)", "x serial", "tasks", "sum of task s",
                            "task time vs serial", "sum of task CPU s", "overhead s per task", "ms per target (task time)", "engine start s",
                            "results = serial", "max load avg after a run"], rows)

    def ratio(a, b):
        return results[a]["wall"] / results[b]["wall"] if a in results and b in results else None

    speedup, ray_vs = (1 / ratio("workers", "serial") if ratio("workers", "serial") else None), ratio("ray", "workers")
    same_all = all(r[10] == "yes" for r in rows[1:]) if base and len(rows) > 1 else None
    fmt = lambda x, s=".2f": "-" if x is None else format(x, s)  # noqa: E731
    targets = markdown_table(["target", "measured", "met"], [
        [f"{args.workers} workers >= 1.7x faster than serial", fmt(speedup) + "x",
         "-" if speedup is None else ("yes" if speedup >= 1.7 else "no")],
        ["Ray local within 15 % of --workers (wall ratio ray / workers)", fmt(ray_vs),
         "-" if ray_vs is None else ("yes" if ray_vs <= 1.15 else "no")],
        ["identical results to serial in every mode", "-" if same_all is None else ("yes" if same_all else "NO"),
         "-" if same_all is None else ("yes" if same_all else "no")]])
    notes = [f"Data: {args.objects} scenes x 1 textured box (obj 1..{args.objects}) x {args.frames} images, "
             f"640x512 (`write_bop`, generated in {t_gen:.0f} s); `gotrack_cv.app.eval.evaluate` "
             f"(= `gotrack-cv eval`) mode {args.mode}"
             + (f", {args.chunk} images per task" if args.mode == "refine" else ", one task per (scene, object)")
             + f"; {n_targets} targets.",
             f"Load average (1 min) {load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores: the machine "
             "is shared, so speed-ups are depressed when the load exceeds the core count.",
             "Each run starts cold (meshes reloaded, an empty GOTRACK_CV_CACHE: what is built from a mesh is "
             "built again, once per process or read from that run's disk cache). Overhead per task "
             "= (workers x wall - sum of task times) / tasks: worker start-up and imports, scheduling, idle "
             "workers at the end; task time vs serial > 1 means the tasks themselves ran slower (2 processes "
             "sharing 2 cores, their caches and memory bandwidth, and other jobs); task CPU s (process CPU "
             "time, all threads) does not grow with the load: similar CPU with more wall time means waiting "
             "for a core."]
    if base and n_targets:
        per_target, cpu_target = base["busy"] / n_targets, base["cpu"] / n_targets
        serial_cores = base["cpu"] / base["busy"]
        notes.append(f"The serial run kept {serial_cores:.2f} cores busy on average (task CPU / task time: OpenCV "
                     f"and Open3D threads), so {args.workers} single-threaded workers can be at most "
                     f"{args.workers / serial_cores:.2f}x faster on an idle {args.workers}-core machine, less "
                     "their start-up.")
        eff = speedup / args.workers if speedup else None
        slots = CLUSTER_NODES * (os.cpu_count() or 1)
        n_chunks = -(-YCBV_TARGETS // args.chunk)

        def minutes(e):
            return YCBV_TARGETS * per_target / (slots * e) / 60

        notes.append(
            f"YCB-V arithmetic: {YCBV_TARGETS} BOP19 targets x {per_target:.2f} s per target (serial task time "
            f"per target here, {cpu_target:.2f} s CPU; mesh set-up included; YCB-V's real images and meshes "
            f"will differ) = {YCBV_TARGETS * per_target / 3600:.2f} h serially. A {CLUSTER_NODES}-node cluster "
            f"of machines like this one ({os.cpu_count()} cores each) runs {slots} tasks at once: "
            f"{YCBV_TARGETS} x {per_target:.2f} / ({slots} x e) = {minutes(1.0):.1f} min at a parallel efficiency "
            f"e = 1 (idle nodes), {minutes(eff) if eff else float('nan'):.1f} min at the efficiency measured in "
            f"this run (e = {fmt(eff)}, speed-up / workers, under the load above), plus Ray's start-up "
            f"(~{results['ray']['report'].run.startup_s if 'ray' in results else float('nan'):.0f} s here) and "
            f"each worker's mesh set-up; {args.chunk} targets per task give {n_chunks} tasks, "
            f"{n_chunks / slots:.0f} per worker. Command: `gotrack-cv eval ycbv/test --models ycbv/models "
            "--mode refine --ray auto`, with gotrack_cv installed and ycbv/ at the same path on every node.")
    publish(args.doc, HEADING, notes, [table, "Targets:", targets])


if __name__ == "__main__":
    main()
