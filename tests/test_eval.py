"""gotrack_cv.app.eval and gotrack_cv.app.parallel: the RBOT rule, identical results serial vs parallel,
retries after injected faults (an exception, a killed worker), the clear error without Ray."""
import builtins
import json
import sys

import numpy as np
import pytest

from gotrack_cv.app import cli
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.data.bop import read_models_info, read_results_csv, write_models_info
from gotrack_cv.app.eval import EvalParams, evaluate, rbot_step
from gotrack_cv.core.geometry import pose_from_rt
from gotrack_cv.app.parallel import FAIL_DIR_ENV, FAIL_TASK_ENV, Engine

N_FRAMES = 4


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Two scenes, one box each (obj 1, obj 2), 320 x 256, with models_info for both."""
    root = tmp_path_factory.mktemp("evalds")
    camera = synthetic.rbot_camera().scaled(0.5)
    infos = {}
    for i in (1, 2):
        model = meshes.textured_box(seed=i)
        frames = synthetic.make_sequence(model, camera, N_FRAMES, seed=i)
        synthetic.write_bop(frames, root, model, camera, obj_id=i, scene_id=i)
        infos.update(read_models_info(root / "models" / "models_info.json"))
    write_models_info(root / "models" / "models_info.json", infos)
    return root / "test"


def comparable(report):
    """Everything a run produced except the timings: records (row order included) and table."""
    recs = [{k: (v.tolist() if k == "pose" else v) for k, v in r.items() if k != "time"} for r in report.records]
    summary = [(n, {k: v for k, v in s.items() if k != "ms"}) for n, s in report.summary]
    table = [line.rsplit(None, 1)[0] for line in report.table()]  # the last column is ms
    return recs, summary, table


# --- the RBOT rule ------------------------------------------------------------------------------
class FixedTracker:
    """Returns ``offset`` applied to the last init pose; records the inits."""

    def __init__(self, offset):
        self.offset, self.inits = offset, []

    def init(self, image, pose):
        self.inits.append(np.array(pose))
        self.pose = np.array(pose)

    def update(self, image):
        return True, self.offset @ self.pose


def test_rbot_step_resets_only_on_a_5cm_5deg_failure():
    gt = pose_from_rt(np.eye(3), [0.0, 0.0, 500.0])
    near = pose_from_rt(np.eye(3), [40.0, 0.0, 0.0])  # 4 cm: a success
    far = pose_from_rt(np.eye(3), [0.0, 60.0, 0.0])  # 6 cm: a failure
    for offset, success in ((near, True), (far, False)):
        tr = FixedTracker(offset)
        tr.init(None, gt)
        s = rbot_step(tr, None, gt)
        assert s.success is success and s.reset is (not success) and s.ok
        assert np.allclose(s.pose, offset @ gt)  # the update's pose, not the reset's
        assert len(tr.inits) == (1 if success else 2) and np.allclose(tr.inits[-1], gt)
        assert s.event == ("reset" if not success else "")
    tr = FixedTracker(far)
    tr.init(None, gt)
    s = rbot_step(tr, None, gt, reset=False)
    assert not s.success and not s.reset and len(tr.inits) == 1
    # mm meshes: units_per_cm=10; the same 4 cm in metres is 0.04
    tr = FixedTracker(pose_from_rt(np.eye(3), [0.04, 0.0, 0.0]))
    tr.init(None, pose_from_rt(np.eye(3), [0.0, 0.0, 0.5]))
    assert rbot_step(tr, None, pose_from_rt(np.eye(3), [0.0, 0.0, 0.5]), units_per_cm=0.01).success


# --- determinism and faults -----------------------------------------------------------------------
def test_tasks_are_per_scene_object_and_chunk(dataset):
    from gotrack_cv.app.eval import find_models, find_scenes, plan_tasks

    scenes = find_scenes(dataset)
    track = plan_tasks(scenes, find_models(scenes), EvalParams(mode="track"))
    assert [t.name for t in track] == ["scene 1 obj 1", "scene 2 obj 2"]
    assert all(len(t.im_ids) == N_FRAMES for t in track)
    refine = plan_tasks(scenes, find_models(scenes), EvalParams(mode="refine", chunk=3))
    assert [t.name for t in refine] == ["scene 1 obj 1 im 0-2", "scene 1 obj 1 im 3-3", "scene 2 obj 2 im 0-2",
                                        "scene 2 obj 2 im 3-3"]
    assert [t.name for t in plan_tasks(scenes, find_models(scenes), EvalParams(obj_id=2))] == ["scene 2 obj 2"]


def test_killed_worker_and_parallel_equal_serial(dataset, tmp_path, monkeypatch):
    """Two local workers give the serial run's records, order and table, even when a worker is
    killed mid-run (its task is run again)."""
    params = EvalParams(mode="refine", chunk=2)
    serial = evaluate(dataset, params)
    assert not serial.incomplete and len(serial.records) == 2 * N_FRAMES
    assert serial.summary[-1][1]["success_5cm5deg"] >= 50
    monkeypatch.setenv(FAIL_TASK_ENV, "scene 2 obj 2 im 0-1:1:kill")
    monkeypatch.setenv(FAIL_DIR_ENV, str(tmp_path))
    par = evaluate(dataset, params, engine=Engine(workers=2))
    assert not par.incomplete
    assert par.run.attempts > 4 and len(list(tmp_path.iterdir())) == 1  # the killed task ran again
    assert comparable(par) == comparable(serial)


def test_retry_after_injected_failure(dataset, tmp_path, monkeypatch):
    params = EvalParams(mode="track", max_frames=3)
    clean = evaluate(dataset, params)
    monkeypatch.setenv(FAIL_DIR_ENV, str(tmp_path / "a"))
    (tmp_path / "a").mkdir()
    monkeypatch.setenv(FAIL_TASK_ENV, "scene 1 obj 1:2")
    again = evaluate(dataset, params, engine=Engine(retries=2))
    assert not again.incomplete and again.run.attempts == 4
    assert comparable(again) == comparable(clean)


def test_task_failing_every_try_is_reported_and_the_rest_written(dataset, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(FAIL_DIR_ENV, str(tmp_path))
    monkeypatch.setenv(FAIL_TASK_ENV, "scene 1 obj 1:5")
    out = tmp_path / "ev"
    rc = cli.main(["eval", str(dataset), "--out", str(out), "--retries", "1", "--max-frames", "2"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_INCOMPLETE
    assert "scene 1 obj 1" in err and "injected failure" in err and len(err.strip().splitlines()) == 1
    rep = json.loads((out / "report.json").read_text())
    assert rep["incomplete"] == ["scene 1 obj 1"] and "scene 1 obj 1" in rep["task_errors"]
    assert {f["obj_id"] for f in rep["frames"]} == {2} and len(rep["frames"]) == 2
    rows = read_results_csv(next(out.glob("*.csv")))
    assert len(rows) == 2 and {r["scene_id"] for r in rows} == {2}


# --- Ray ------------------------------------------------------------------------------------------
def test_ray_missing_prints_how_to_install(dataset, tmp_path, monkeypatch, capsys):
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    rc = cli.main(["eval", str(dataset), "--ray", "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "pip install gotrack_cv[ray]" in err and "Traceback" not in err
    assert not (tmp_path / "ev").exists()  # nothing ran


@pytest.mark.slow
def test_ray_local_equals_serial_and_retries(dataset, tmp_path, monkeypatch):
    pytest.importorskip("ray")
    params = EvalParams(mode="refine", chunk=2)
    serial = evaluate(dataset, params)
    monkeypatch.setenv(FAIL_DIR_ENV, str(tmp_path))
    monkeypatch.setenv(FAIL_TASK_ENV, "scene 1 obj 1 im 2-3:1;scene 2 obj 2 im 0-1:1:kill")
    ray_run = evaluate(dataset, params, engine=Engine(workers=2, ray="local"))
    assert not ray_run.incomplete and len(list(tmp_path.iterdir())) == 2  # an exception, a killed worker
    assert comparable(ray_run) == comparable(serial)


def _slow_abs(x):
    """A task for run_tasks: |x|, after 3 s for x == 0 (so that it is in flight when another dies)."""
    import time

    time.sleep(3.0 if x == 0 else 0.0)
    return abs(x)


@pytest.mark.slow
def test_worker_killed_every_time_fails_alone(tmp_path, monkeypatch):
    """A task that kills its worker on every try is reported; the task that was running beside it
    is not charged for the broken pool (with no retries it still finishes), nor are the others."""
    from gotrack_cv.app.parallel import run_tasks

    monkeypatch.setenv(FAIL_DIR_ENV, str(tmp_path))
    monkeypatch.setenv(FAIL_TASK_ENV, "t1:99:kill")
    res = run_tasks(_slow_abs, [0, -1, -2, -3], ["t0", "t1", "t2", "t3"], Engine(workers=2, retries=0))
    assert res.results == [0, None, 2, 3]
    assert list(res.failed) == ["t1"] and "worker process died" in res.failed["t1"]
    assert len(list(tmp_path.iterdir())) == 2  # t1: beside t0 (not charged), then alone (charged, failed)
