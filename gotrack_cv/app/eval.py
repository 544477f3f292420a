"""Evaluation protocols on BOP-format data, as library functions (``gotrack-cv eval``, the
benchmarks and the tests call them).

* Tracking, RBOT protocol (:func:`rbot_step`): the tracker starts at the ground truth of the first
  image; after every update a frame succeeds when the pose is within 5 cm and 5 deg of the ground
  truth (:func:`gotrack_cv.core.metrics.cm_deg_success`); a failure counts, and the tracker restarts at
  that frame's ground truth (a reset).  The first image is not counted.
* Refinement: the refiner starts from the ground truth perturbed by ``rot_deg`` degrees and
  ``trans`` mesh units in random directions, drawn from a generator seeded by
  ``(seed, scene_id, im_id, obj_id, instance)``.

Work is split into tasks that share nothing (:func:`plan_tasks`): one per (scene, object
instance) for tracking, one per ``chunk`` consecutive images of a (scene, object instance) for
refinement.  Each task loads its mesh and builds its own tracker or refiner once.  Tasks carry
paths (see :mod:`gotrack_cv.app.parallel`), and the split does not depend on the engine, so a run on
local processes or on Ray gives the same records, in the same order, as a serial run; only the
timings differ.
"""
from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import InvalidInputError, ModelFileError
from ..core.metrics import cm_deg_success
from .parallel import Engine, RunResult, run_tasks

__all__ = ["EvalParams", "EvalTask", "TaskResult", "EvalReport", "RbotStep", "rbot_step", "find_scenes",
           "find_models", "bop_names", "plan_tasks", "run_task", "evaluate"]

MESH_EXTS = (".ply", ".obj", ".glb", ".stl")


@dataclass
class EvalParams:
    """What to evaluate and how (one run of ``gotrack-cv eval``)."""

    mode: str = "track"  # "track": RBOT protocol with reset; "refine": from perturbed ground truth
    flow: str = "lk"  # track mode: frame-to-frame flow ("lk" or a dense backend name, track.tracker_flows())
    flow_kwargs: dict = field(default_factory=dict)  # keyword arguments of that flow backend
    matcher: str = "flow"  # model-to-frame matcher (registry name)
    matcher_kwargs: dict = field(default_factory=dict)  # keyword arguments of that matcher
    rot_deg: float = 10.0  # refine mode: rotation perturbation, degrees (exactly this, random axis)
    trans: float = 10.0  # refine mode: translation perturbation, mesh units (this norm, random direction)
    units_per_cm: float = 10.0  # mesh units per cm, for the 5 cm rule and the AUC ranges (BOP mm: 10)
    max_frames: int | None = None  # use only the first N images of each scene (None: all)
    obj_id: int | None = None  # evaluate only this object id (None: all with a model)
    seed: int = 0  # base of the per-target perturbation seeds (refine mode)
    chunk: int = 20  # refine mode: images per task; results depend on it (the matcher's sampling carries over)

    def __post_init__(self):
        if self.mode not in ("track", "refine"):
            raise InvalidInputError(f"mode: expected 'track' or 'refine', got {self.mode!r}")
        if not self.units_per_cm > 0:
            raise InvalidInputError(f"units_per_cm: expected a positive number, got {self.units_per_cm!r}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InvalidInputError(f"max_frames: expected a positive integer, got {self.max_frames!r}")
        if self.chunk < 1:
            raise InvalidInputError(f"chunk: expected a positive integer, got {self.chunk!r}")


@dataclass(frozen=True)
class EvalTask:
    """One unit of work: a (scene, object instance) and the images it covers."""

    name: str  # unique, e.g. "scene 1 obj 5" or "scene 1 obj 5.1 im 20-39"
    scene_index: int  # position of the scene in the run (orders the records)
    scene_dir: str  # BOP scene folder, read by the task
    scene_id: int  # BOP scene id (the folder name; 0 if not a number)
    obj_id: int
    instance: int  # index among the entries of obj_id in each image's ground truth
    mesh: str  # mesh file, read by the task
    info: dict  # the object's models_info entry ({} if none): diameter, symmetries
    im_ids: tuple  # images of this task, in order; tracking starts at the first
    params: EvalParams


@dataclass
class TaskResult:
    """Records of one task (one dict per image where the instance has ground truth)."""

    name: str
    records: list  # dicts: scene_id, im_id, obj_id, instance, ok, score, event, time, counted, success, errors, pose
    seconds: float  # wall time of the task inside its worker, mesh loading included
    cpu_seconds: float  # CPU time of the worker process (all threads) during the task
    tracker_stats: dict | None = None  # track mode: TrackerStats.as_dict() at the end of the sequence


@dataclass
class RbotStep:
    """One tracker update under the RBOT protocol."""

    ok: bool  # the tracker's own verdict
    pose: np.ndarray  # 4x4 pose returned by the update (before any reset)
    score: float  # the tracker's confidence (``float(ok)`` if it has none)
    event: str  # the tracker's last_event, or "reset"
    success: bool  # within 5 cm / 5 deg of the ground truth
    reset: bool  # the tracker was re-initialised at the ground truth
    seconds: float  # wall time of the update alone


def rbot_step(tracker, image, pose_gt, units_per_cm: float = 10.0, reset: bool = True) -> RbotStep:
    """``tracker.update(image)`` scored against ``pose_gt``; on a 5 cm / 5 deg failure the tracker is
    re-initialised at ``pose_gt`` when ``reset`` (the RBOT protocol).  Works with any tracker
    with ``init(image, pose)`` and ``update(image) -> (ok, pose)``."""
    t0 = time.perf_counter()
    ok, T = tracker.update(image)
    dt = time.perf_counter() - t0
    T = np.array(T, dtype=np.float64)
    success = cm_deg_success(T, pose_gt, units_per_cm=units_per_cm)
    event = getattr(tracker, "last_event", "")
    if reset and not success:
        tracker.init(image, pose_gt)
        event = "reset"
    return RbotStep(bool(ok), T, float(getattr(tracker, "score", float(ok))), event, success,
                    reset and not success, dt)


# ---------------------------------------------------------------------------------------------
# dataset discovery
# ---------------------------------------------------------------------------------------------
def find_scenes(path) -> list[Path]:
    """The scene folders of a BOP scene (``scene_camera.json`` inside) or split folder."""
    d = Path(path)
    if not d.is_dir():
        raise InvalidInputError(f"{path}: dataset folder not found" if not d.exists() else f"{path}: not a folder")
    if (d / "scene_camera.json").is_file():
        return [d]
    scenes = sorted(p for p in d.iterdir() if (p / "scene_camera.json").is_file())
    if not scenes:
        raise InvalidInputError(f"{path}: neither a BOP scene (no scene_camera.json) nor a split folder of scenes")
    return scenes


def find_models(scenes, mesh=None, models=None, obj_id=None) -> dict:
    """obj_id -> (mesh path, models_info entry or {}).  ``mesh``: one file, for ``obj_id`` or (key
    None) the first object of each scene; else the BOP ``models`` folder (default: ``models/``
    next to the split, the dataset or its parent)."""
    from ..data.bop import read_models_info

    if mesh is not None:
        return {obj_id: (Path(mesh), {})}
    mdir = Path(models) if models is not None else None
    if mdir is None:
        root = Path(scenes[0]).parent
        mdir = next((c for c in (root / "models", root.parent / "models", root.parent.parent / "models")
                     if c.is_dir()), None)
        if mdir is None:
            raise InvalidInputError(f"{scenes[0]}: no --mesh or --models given and no models/ folder next to the "
                                    "dataset")
    if not mdir.is_dir():
        raise InvalidInputError(f"{mdir}: models folder not found")
    info = read_models_info(mdir / "models_info.json") if (mdir / "models_info.json").is_file() else {}
    out = {}
    for p in sorted(q for q in mdir.glob("obj_*.*") if q.suffix.lower() in MESH_EXTS):
        try:
            oid = int(p.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        out[oid] = (p, info.get(oid, {}))
    if not out:
        raise InvalidInputError(f"{mdir}: no obj_XXXXXX.ply (or .obj/.glb/.stl) meshes in the models folder")
    return out


def bop_names(path) -> tuple[str, str]:
    """(dataset, split) names of a scene or split folder, for the BOP result file name."""
    d = Path(path).resolve()
    if (d / "scene_camera.json").is_file():
        d = d.parent
    return d.parent.name or "dataset", d.name or "test"


def _load_mesh(path):
    """The mesh at ``path``, loaded once per process and file version: what is built from a mesh
    alone (the region cue's sparse views, ...) is then shared by the tasks of one object that run
    in the same process; it depends on the mesh only, so results do not depend on it."""
    st = os.stat(path) if os.path.isfile(path) else None
    return _load_mesh_version(str(path), st and (st.st_mtime_ns, st.st_size))


@functools.lru_cache(maxsize=8)
def _load_mesh_version(path, version):
    from ..core.model import ObjectModel

    try:
        return ObjectModel.load(path)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        raise ModelFileError(msg if str(path) in msg else f"{path}: {msg}") from None


def plan_tasks(scenes, objs, params: EvalParams) -> list[EvalTask]:
    """The tasks of a run over ``scenes`` (:func:`find_scenes`) with the models ``objs``
    (:func:`find_models`): instances are those of each scene's first image that have a model."""
    from ..data.bop import read_scene

    tasks = []
    for si, sdir in enumerate(scenes):
        scene = read_scene(sdir)
        scene_id = int(sdir.name) if sdir.name.isdigit() else 0
        if scene.scene_gt is None:
            raise InvalidInputError(f"{sdir / 'scene_gt.json'}: ground truth not found (eval needs scene_gt.json)")
        im_ids = scene.im_ids[:params.max_frames] if params.max_frames else scene.im_ids
        if not im_ids:
            continue
        first = [o for o, _ in scene.gt(im_ids[0])]
        inst = []
        for oid in sorted(set(first)):
            if params.obj_id is not None and oid != params.obj_id:
                continue
            if None in objs and params.obj_id is None and inst:
                break  # one mesh without obj_id: the first object id of the scene
            inst += [(oid, k) for k in range(first.count(oid))]
        for oid, k in inst:
            key = oid if oid in objs else None
            if key not in objs:
                continue
            mesh, info = objs[key]
            base = f"scene {scene_id} obj {oid}" + (f".{k}" if k else "")
            step = len(im_ids) if params.mode == "track" else params.chunk
            for c in range(0, len(im_ids), step):
                ids = tuple(int(i) for i in im_ids[c:c + step])
                name = base if step >= len(im_ids) else f"{base} im {ids[0]}-{ids[-1]}"
                tasks.append(EvalTask(name, si, str(sdir), scene_id, int(oid), k, str(mesh), dict(info), ids, params))
    if not tasks:
        raise InvalidInputError(f"{scenes[0] if len(scenes) == 1 else scenes[0].parent}: no object with ground "
                                "truth has a model (check --mesh/--models/--obj-id)")
    return tasks


# ---------------------------------------------------------------------------------------------
# one task
# ---------------------------------------------------------------------------------------------
def _estimator(model, camera, p: EvalParams):
    from ..pose.refine import JointRefiner
    from ..tracking.track import TrackerGoTrack

    rp = JointRefiner.Params(matcher=p.matcher, matcher_kwargs=dict(p.matcher_kwargs))
    if p.mode == "refine":
        return JointRefiner.create(model, camera, rp)
    return TrackerGoTrack.create(model, camera, TrackerGoTrack.Params(
        points=TrackerGoTrack.PointParams(flow=p.flow, flow_kwargs=dict(p.flow_kwargs)), refiner=rp))


def _check_inputs(tasks, p: EvalParams) -> None:
    """Bad input fails before any task runs: unknown flow or matcher, a mesh that does not load."""
    from ..matchers import available_matchers
    from ..tracking.track import tracker_flows

    for kind, name, available in (("flow", p.flow, tracker_flows()),
                                  ("matcher", p.matcher, available_matchers())):
        if (kind == "matcher" or p.mode == "track") and name not in available:
            raise InvalidInputError(f"{kind}: unknown {kind} {name!r}; available: {', '.join(available)}")
    for mesh in dict.fromkeys(t.mesh for t in tasks):
        _load_mesh(mesh)


def run_task(task: EvalTask) -> TaskResult:
    """Evaluate one task: load the scene and mesh, build the tracker/refiner, score every image."""
    from ..data.bop import read_scene
    from ..core.geometry import perturb_pose, rotation_error_deg, translation_error
    from ..core.metrics import add, adds, mspd, mssd, symmetries_from_models_info

    t_start, cpu_start = time.perf_counter(), time.process_time()
    p, info = task.params, task.info
    scene = read_scene(task.scene_dir)
    model = _load_mesh(task.mesh)
    syms = symmetries_from_models_info(info) if info else None
    diam = float(info.get("diameter", model.diameter)) if info else model.diameter
    pts = model.sample_points(1000)
    est = _estimator(model, scene.camera(task.im_ids[0]), p)
    upc, track = p.units_per_cm, p.mode == "track"
    records = []
    for j, im_id in enumerate(task.im_ids):
        same = [T for o, T in scene.gt(im_id) if o == task.obj_id]
        if task.instance >= len(same):
            continue
        Tgt, img, cam = same[task.instance], scene.image(im_id), scene.camera(im_id)
        if track and j == 0:
            t0 = time.perf_counter()
            ok = est.init(img, Tgt)
            dt = time.perf_counter() - t0
            T, score, event = est.pose.copy(), est.score, "init"
            success = cm_deg_success(T, Tgt, units_per_cm=upc)
        elif track:
            s = rbot_step(est, img, Tgt, upc)
            ok, T, score, event, success, dt = s.ok, s.pose, s.score, s.event, s.success, s.seconds
        else:
            rng = np.random.default_rng([p.seed, task.scene_id, int(im_id), task.obj_id, task.instance])
            pose0 = perturb_pose(Tgt, rng, p.rot_deg, p.trans)
            t0 = time.perf_counter()
            res = est.refine(img, pose0)
            dt = time.perf_counter() - t0
            ok, T, score, event = res.ok, res.pose, res.score, ""
            success = cm_deg_success(T, Tgt, units_per_cm=upc)
        records.append(dict(
            scene_id=task.scene_id, im_id=int(im_id), obj_id=task.obj_id, instance=task.instance, ok=bool(ok),
            score=float(score), event=event, time=dt, counted=not (track and j == 0), success=bool(success),
            rot_err=rotation_error_deg(T, Tgt), trans_err=translation_error(T, Tgt), add=add(T, Tgt, pts),
            adds=adds(T, Tgt, pts), mssd=mssd(T, Tgt, pts, syms), mspd=mspd(T, Tgt, pts, cam, syms), diameter=diam,
            width=cam.width, pose=np.array(T, dtype=np.float64)))
    stats = est.stats.as_dict() if track else None
    return TaskResult(task.name, records, time.perf_counter() - t_start, time.process_time() - cpu_start, stats)


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------
@dataclass
class EvalReport:
    """Everything one run produced; :meth:`table` prints it, :meth:`write` saves it."""

    dataset: str
    params: EvalParams
    records: list  # per (scene, image, object instance), ordered by scene, image, obj_id, instance
    summary: list  # [(row name, dict of figures)]: one row per (scene, obj_id), then "all"
    series: dict  # "s<scene> obj<id>[.k]" -> (n, 2) rotation / translation errors, for errors.png
    incomplete: list  # names of the tasks that failed every try (their images are missing)
    task_errors: dict  # task name -> last error
    run: RunResult  # timings and attempts of the engine
    task_seconds: list  # wall time of each finished task inside its worker
    task_cpu_seconds: list  # CPU time of each finished task (its worker process, all threads)

    def table(self) -> list[str]:
        """Header line and the right-aligned summary table, as printed by ``gotrack-cv eval``."""
        p, track = self.params, self.params.mode == "track"
        cols = [("frames" if track else "samples", "n", "{:d}"), ("5cm5deg %", "success_5cm5deg", "{:.1f}"),
                ("ADD AUC", "add_auc", "{:.1f}"), ("ADD-S AUC", "adds_auc", "{:.1f}"),
                ("ADD<0.1d %", "add_01d", "{:.1f}"), ("AR_MSSD", "ar_mssd", "{:.1f}"), ("AR_MSPD", "ar_mspd", "{:.1f}"),
                ("rot deg", "rot_err_mean", "{:.2f}"), ("trans", "trans_err_mean", "{:.2f}"),
                ("ok %", "ok_share", "{:.1f}"), ("ms", "ms", "{:.1f}")]
        if track:
            cols.insert(2, ("resets", "resets", "{:d}"))
        head = ["", *[c[0] for c in cols]]
        body = [[n, *[fmt.format(s[k]) for _, k, fmt in cols]] for n, s in self.summary]
        widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
        proto = ("RBOT protocol: reset to ground truth after a 5 cm / 5 deg failure" if track else
                 f"refinement from ground truth perturbed by {p.rot_deg} deg and {p.trans} units")
        lines = [f"gotrack-cv eval --mode {p.mode} on {self.dataset} ({proto}); matcher {p.matcher}"
                 + (f", flow {p.flow}" if track else "")]
        return lines + ["  ".join(str(x).rjust(w) for x, w in zip(row, widths)) for row in [head, *body]]

    def write(self, out) -> list[Path]:
        """BOP CSV (one time per image: the sum over its objects), report.json and errors.png in
        the folder ``out``; returns their paths (errors.png only when there are records)."""
        import cv2

        from .. import viz
        from ..data.bop import write_results_csv

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        p, track = self.params, self.params.mode == "track"
        dataset, split = bop_names(self.dataset)
        csv_path = out / f"gotrackcv_{dataset}-{split}.csv"
        per_image = {}
        for r in self.records:
            key = (r["scene_id"], r["im_id"])
            per_image[key] = per_image.get(key, 0.0) + r["time"]
        write_results_csv(csv_path, [dict(scene_id=r["scene_id"], im_id=r["im_id"], obj_id=r["obj_id"],
                                          score=r["score"], pose=r["pose"],
                                          time=round(per_image[(r["scene_id"], r["im_id"])], 6))
                                     for r in self.records])
        report = dict(dataset=self.dataset, mode=p.mode, matcher=p.matcher, flow=p.flow if track else None,
                      units_per_cm=p.units_per_cm,
                      perturbation=dict(rot_deg=p.rot_deg, trans=p.trans) if not track else None,
                      summary={n: s for n, s in self.summary}, incomplete=list(self.incomplete),
                      task_errors=dict(self.task_errors),
                      frames=[{k: (v.tolist() if k == "pose" else v) for k, v in r.items()
                               if k not in ("diameter", "width", "counted")} for r in self.records])
        (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
        paths = [csv_path, out / "report.json"]
        if self.series:
            xlabel = "frame" if track else "sample"
            rot = viz.plot_errors({k: v[:, 0] for k, v in self.series.items()}, ylabel="rotation error (deg)",
                                  title=f"{p.mode}: rotation error per {xlabel}")
            tra = viz.plot_errors({k: v[:, 1] for k, v in self.series.items()}, ylabel="translation error",
                                  title=f"{p.mode}: translation error per {xlabel}")
            cv2.imwrite(str(out / "errors.png"), np.vstack([rot, tra]))
            paths.append(out / "errors.png")
        return paths


def _summarize(rs, p: EvalParams):
    from ..core.metrics import auc, mspd_recall, mssd_recall

    rs = [r for r in rs if r["counted"]]
    if not rs:
        return None
    a = lambda k: np.array([r[k] for r in rs], dtype=np.float64)  # noqa: E731
    d, upc = a("diameter"), p.units_per_cm
    return dict(n=len(rs), success_5cm5deg=100 * a("success").mean(), add_auc=auc(a("add"), 10 * upc),
                adds_auc=auc(a("adds"), 10 * upc), add_01d=100 * float((a("add") < 0.1 * d).mean()),
                ar_mssd=100 * mssd_recall(a("mssd"), d), ar_mspd=100 * mspd_recall(a("mspd"), float(rs[0]["width"])),
                rot_err_mean=float(a("rot_err").mean()), trans_err_mean=float(a("trans_err").mean()),
                ok_share=100 * a("ok").mean(), ms=1e3 * float(a("time").mean()),
                resets=int(sum(1 for r in rs if not r["success"])) if p.mode == "track" else None)


def _interleaved(tasks) -> list[int]:
    """Task indices taking one chunk of each object instance in turn, so that workers running at
    the same time start on different meshes (each builds what it needs from its mesh once and puts
    it in the disk cache for the others) rather than all on the first one.  Results do not depend
    on the order: every task is independent and the records are sorted afterwards."""
    groups = {}
    for i, t in enumerate(tasks):
        groups.setdefault((t.scene_index, t.obj_id, t.instance), []).append(i)
    rounds = max(len(g) for g in groups.values())
    return [g[r] for r in range(rounds) for g in groups.values() if r < len(g)]


def evaluate(dataset, params: EvalParams | None = None, mesh=None, models=None,
             engine: Engine | None = None) -> EvalReport:
    """Run the protocol of ``params.mode`` on a BOP scene or split folder ``dataset`` with one
    ``mesh`` or the BOP ``models`` folder (see :func:`find_models`) on ``engine`` (default:
    serial).  Bad input raises before any task runs; a task that fails every try is listed in
    :attr:`EvalReport.incomplete` and the report holds every other task's records."""
    p = params or EvalParams()
    engine = engine or Engine()
    scenes = find_scenes(dataset)
    objs = find_models(scenes, mesh, models, p.obj_id)
    tasks = plan_tasks(scenes, objs, p)
    _check_inputs(tasks, p)
    order = list(range(len(tasks))) if engine.workers == 1 and engine.ray is None else _interleaved(tasks)
    run = run_tasks(run_task, [tasks[i] for i in order], [tasks[i].name for i in order], engine)
    results = [None] * len(tasks)
    for k, i in enumerate(order):
        results[i] = run.results[k]
    done = [(t, r) for t, r in zip(tasks, results) if r is not None]
    records = sorted(((t.scene_index, rec) for t, r in done for rec in r.records),
                     key=lambda x: (x[0], x[1]["im_id"], x[1]["obj_id"], x[1]["instance"]))
    records = [rec for _, rec in records]
    if not records and not run.failed:
        raise InvalidInputError(f"{dataset}: no frames with ground truth to evaluate")
    series = {}
    for t, r in done:
        key = f"s{t.scene_id} obj{t.obj_id}" + (f".{t.instance}" if t.instance else "")
        e = np.array([(rec["rot_err"], rec["trans_err"]) for rec in r.records]).reshape(-1, 2)
        series[key] = np.vstack([series[key], e]) if key in series else e
    series = {k: v for k, v in series.items() if len(v)}
    groups = {}
    for r in records:
        groups.setdefault((r["scene_id"], r["obj_id"]), []).append(r)
    table = [(f"scene {s} obj {o}", _summarize(rs, p)) for (s, o), rs in sorted(groups.items())]
    table.append(("all", _summarize(records, p)))
    return EvalReport(str(dataset), p, records, [(n, s) for n, s in table if s], series,
                      [t.name for t in tasks if t.name in run.failed], dict(run.failed), run,
                      [r.seconds for _, r in done], [r.cpu_seconds for _, r in done])
