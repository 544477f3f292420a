"""The gotrack-cv commands, run on generated data (mesh, camera, video, frames, BOP scene)."""
import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gotrack_cv.data import io
from gotrack_cv.app import cli
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.data.bop import BopSceneWriter, read_results_csv
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, rvec_tvec_from_pose, translation_error

from cli_run import run_cli, run_cli_process

N_FRAMES = 10


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Files a user would have: textured mesh, camera JSON (own + BOP), video, frames, poses, BOP scene."""
    d = tmp_path_factory.mktemp("cli")
    model = meshes.textured_box(seed=0)
    camera = synthetic.rbot_camera().scaled(0.5)  # 320 x 256: fast
    frames = list(synthetic.make_sequence(model, camera, N_FRAMES, seed=4))
    model.save(d / "box.obj")
    (d / "camera.json").write_text(json.dumps(camera.to_dict()))
    K = camera.K
    (d / "bop_camera.json").write_text(json.dumps(dict(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], width=camera.width,
                                                       height=camera.height, depth_scale=1.0)))
    w = cv2.VideoWriter(str(d / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, camera.size)
    assert w.isOpened()
    for f in frames:
        w.write(f.bgr)
    w.release()
    (d / "frames").mkdir()
    for f in frames:
        cv2.imwrite(str(d / "frames" / f"{f.index:04d}.png"), f.bgr)
    T0 = frames[0].pose
    (d / "pose_4x4.json").write_text(json.dumps(T0.tolist()))
    (d / "pose_rt.json").write_text(json.dumps({"R": T0[:3, :3].tolist(), "t": T0[:3, 3].tolist()}))
    rvec, tvec = rvec_tvec_from_pose(T0)
    (d / "pose_rvec.json").write_text(json.dumps({"rvec": rvec.ravel().tolist(), "tvec": tvec.ravel().tolist()}))
    coarse = perturb_pose(frames[3].pose, np.random.default_rng(0), 8.0, 8.0)
    (d / "coarse.json").write_text(json.dumps({"pose": coarse.tolist()}))
    cv2.imwrite(str(d / "image3.png"), frames[3].bgr)
    scene = d / "bop" / "test" / "000001"
    with BopSceneWriter(scene) as bw:
        for f in frames:
            bw.add_frame(f.index, f.bgr, camera, [(1, f.pose)])
    return dict(dir=d, model=model, camera=camera, frames=frames, scene=scene)


def run_main(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def pose_errors(poses, frames):
    return (np.array([rotation_error_deg(P, f.pose) for P, f in zip(poses, frames)]),
            np.array([translation_error(P, f.pose) for P, f in zip(poses, frames)]))


# --- pose file forms ----------------------------------------------------------------------------
def test_pose_forms_agree(data):
    d = data["dir"]
    Ts = [io.load_pose(d / n) for n in ("pose_4x4.json", "pose_rt.json", "pose_rvec.json")]
    for T in Ts:
        np.testing.assert_allclose(T, data["frames"][0].pose, atol=1e-9)
    np.testing.assert_allclose(io.parse_pose({"cam_R_m2c": Ts[0][:3, :3].ravel().tolist(),
                                               "cam_t_m2c": Ts[0][:3, 3].tolist()}), Ts[0], atol=1e-9)


# --- demo ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo8(tmp_path_factory):
    """``gotrack-cv demo --frames 8``, run once for the tests below: (its folder, its stdout)."""
    out = tmp_path_factory.mktemp("demo8") / "demo"
    r = run_cli("demo", "--out", out, "--frames", 8)
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_demo_small(demo8):
    out, stdout = demo8
    for name in ("demo.mp4", "contact_sheet.png", "template_panel.png", "errors.png", "poses.json", "input.mp4",
                 "camera.json", "init_pose.json", "box.obj"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    doc = json.loads((out / "poses.json").read_text())
    assert len(doc["frames"]) == 8
    s = doc["summary"]
    assert s["success_5cm5deg"] >= 80 and s["rot_err_mean_deg"] < 5 and s["trans_err_mean_mm"] < 10
    assert "5cm-5deg success" in stdout and "ms/frame" in stdout and "fps" in stdout and "registration" in stdout
    cap = cv2.VideoCapture(str(out / "demo.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 8
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 320


def test_demo_files_and_commands_for_refine_and_estimate(demo8, capsys):
    """Issue 29, item 8: the demo writes a still frame, each frame's true pose and frame 0's box, and
    prints track / refine / estimate commands that run on them as printed."""
    import shlex

    out, stdout = demo8
    doc = json.loads((out / "poses.json").read_text())
    still = cv2.imread(str(out / "frame_000.png"))
    assert still is not None and still.shape[:2] == (doc["camera"]["height"], doc["camera"]["width"])
    for k in range(8):
        np.testing.assert_allclose(io.load_pose(out / "gt_poses" / f"{k:03d}.json"), doc["frames"][k]["gt_pose"])
    commands = {ln.split()[1]: shlex.split(ln)[1:] for ln in stdout.splitlines() if ln.startswith("  gotrack-cv ")}
    assert sorted(commands) == ["estimate", "refine", "track"], stdout
    assert f"--box={(out / 'box.txt').read_text().strip()}" in commands["estimate"]
    for name in ("track", "estimate"):            # every file they name is there
        assert all(Path(a).is_file() for a in commands[name] if a.startswith(str(out)) and "/" + name not in a)
    rc, stdout, err = run_main(capsys, *commands["refine"])
    assert rc == 0, err
    res, gt = json.loads((out / "refine" / "refined.json").read_text()), np.array(doc["frames"][0]["gt_pose"])
    assert rotation_error_deg(np.array(res["pose"]), gt) < rotation_error_deg(io.load_pose(out / "init_pose.json"), gt)
    assert (out / "refine" / "refined.png").is_file()


@pytest.mark.slow
def test_demo_with_sparse_lk_flow(tmp_path, capsys):
    # "lk" (the tracker's own default) is a valid --flow, though not a dense flow backend
    rc, _, err = run_main(capsys, "demo", "--out", tmp_path / "demo", "--frames", 8, "--flow", "lk")
    assert rc == 0, err
    s = json.loads((tmp_path / "demo" / "poses.json").read_text())["summary"]
    assert s["success_5cm5deg"] >= 80


@pytest.mark.slow   # 120 frames; the same command with 8 / 4 frames: test_demo_small, test_demo_files_...
def test_demo_default_runs(tmp_path):
    """The README's first command as it is, in a fresh interpreter (its time is the demo's own "time:"
    line, not a test)."""
    r = run_cli_process("demo", "--out", tmp_path / "demo", timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "demo" / "poses.json").read_text())["summary"]
    assert s["frames"] == 120 and s["success_5cm5deg"] > 80


# --- track --------------------------------------------------------------------------------------
def test_track_video(data, tmp_path, capsys):
    d = data["dir"]
    out, ov = tmp_path / "poses.jsonl", tmp_path / "overlay.mp4"
    rc, stdout, err = run_main(capsys, "track", "--mesh", d / "box.obj", "--camera", d / "camera.json",
                               "--video", d / "video.mp4", "--init-pose", d / "pose_rvec.json", "--out", out,
                               "--overlay", ov)
    assert rc == 0, err
    lines = [json.loads(ln) for ln in out.read_text().splitlines()]
    assert len(lines) == N_FRAMES
    assert [ln["frame"] for ln in lines] == list(range(N_FRAMES))
    assert all(set(ln) >= {"frame", "ok", "score", "pose"} for ln in lines)
    assert all(ln["ok"] for ln in lines)
    rot, tra = pose_errors([np.array(ln["pose"]) for ln in lines], data["frames"])
    assert rot.max() < 5 and tra.max() < 15, (rot, tra)  # video compression included
    assert ov.is_file() and int(cv2.VideoCapture(str(ov)).get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    assert "fps" in stdout and f"ok on {N_FRAMES} of {N_FRAMES} frames (100.0 %)" in stdout
    assert f"registrations in {N_FRAMES - 1} updates" in stdout


def test_track_frames_bop_camera_other_flow(data, tmp_path, capsys):
    d = data["dir"]
    out = tmp_path / "poses.jsonl"
    rc, stdout, err = run_main(capsys, "track", "--mesh", d / "box.obj", "--camera", d / "bop_camera.json",
                               "--frames", d / "frames", "--init-pose", d / "pose_rt.json", "--out", out,
                               "--flow", "farneback", "--matcher", "flow", "--max-frames", 6)
    assert rc == 0, err
    lines = [json.loads(ln) for ln in out.read_text().splitlines()]
    assert len(lines) == 6
    rot, tra = pose_errors([np.array(ln["pose"]) for ln in lines], data["frames"])
    assert rot.max() < 5 and tra.max() < 10


# --- refine -------------------------------------------------------------------------------------
def test_refine(data, tmp_path, capsys):
    d = data["dir"]
    out, ov = tmp_path / "refined.json", tmp_path / "refined.png"
    rc, stdout, err = run_main(capsys, "refine", "--mesh", d / "box.obj", "--camera", d / "camera.json",
                               "--image", d / "image3.png", "--pose", d / "coarse.json", "--out", out, "--overlay", ov)
    assert rc == 0, err
    res = json.loads(out.read_text())
    assert res["ok"] and 0 < res["score"] <= 1
    T, gt = np.array(res["pose"]), data["frames"][3].pose
    assert rotation_error_deg(T, gt) < 2 and translation_error(T, gt) < 5
    assert rotation_error_deg(np.array(res["input_pose"]), gt) > 7
    img = cv2.imread(str(ov))
    assert img is not None and img.shape[:2] == (data["camera"].height, data["camera"].width)
    assert "ok=True" in stdout


# --- eval ---------------------------------------------------------------------------------------
def test_eval_track(data, tmp_path, capsys):
    out = tmp_path / "eval"
    rc, stdout, err = run_main(capsys, "eval", data["scene"], "--mesh", data["dir"] / "box.obj", "--obj-id", 1,
                               "--mode", "track", "--out", out)
    assert rc == 0, err
    assert "5cm5deg" in stdout and "resets" in stdout and "all" in stdout
    csvs = list(out.glob("*.csv"))
    assert [p.name for p in csvs] == ["gotrackcv_bop-test.csv"]
    rows = read_results_csv(csvs[0])
    assert len(rows) == N_FRAMES and {r["obj_id"] for r in rows} == {1}
    for r in rows:
        gt = data["frames"][r["im_id"]].pose
        assert np.linalg.norm(r["t"] - gt[:3, 3]) < 15
    rep = json.loads((out / "report.json").read_text())
    assert rep["mode"] == "track" and rep["summary"]["all"]["n"] == N_FRAMES - 1
    assert rep["summary"]["all"]["success_5cm5deg"] >= 80
    assert cv2.imread(str(out / "errors.png")) is not None


def test_eval_refine(data, tmp_path, capsys):
    out = tmp_path / "eval"
    rc, stdout, err = run_main(capsys, "eval", data["scene"].parent, "--mesh", data["dir"] / "box.obj",
                               "--mode", "refine", "--rot-deg", 8, "--trans", 8, "--max-frames", 4, "--out", out)
    assert rc == 0, err
    rep = json.loads((out / "report.json").read_text())
    s = rep["summary"]["all"]
    assert s["n"] == 4 and s["success_5cm5deg"] == 100 and s["rot_err_mean"] < 2
    with open(next(out.glob("*.csv"))) as f:
        assert next(csv.reader(f)) == ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
    assert (out / "errors.png").is_file()


def test_info(capsys):
    import open3d

    rc, stdout, _ = run_main(capsys, "info")
    assert rc == 0 and "flows:" in stdout and "dis_ultrafast" in stdout and "CPUExecutionProvider" in stdout
    # the open3d that imports, whichever package installed it (open3d-cpu on Linux x86_64: issue 29, item 1)
    assert f"open3d {open3d.__version__}" in stdout and "not installed" not in stdout, stdout


# --- bad input: one line on stderr naming the file, exit status 2, no traceback ---------------
@pytest.fixture(scope="module")
def bad_files(data):
    d = data["dir"] / "bad"
    d.mkdir()
    (d / "malformed.json").write_text('{"K": [[1, 0, 2], ')
    (d / "list_camera.json").write_text("[1, 2, 3]")
    cam = data["camera"].to_dict()
    cam["width"] = 640
    (d / "wrong_size_camera.json").write_text(json.dumps(cam))
    (d / "garbage.mp4").write_text("this is not a video")
    (d / "bad_pose.json").write_text(json.dumps({"R": [1, 2, 3], "t": [0, 0, 100]}))
    (d / "not_rotation.json").write_text(json.dumps([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100], [0, 0, 0, 1]]))
    (d / "empty_frames").mkdir()
    (d / "broken.ply").write_text("ply\nformat ascii 1.0\nthis is broken\n")
    return d


def _track_args(data, **over):
    d = data["dir"]
    a = dict(mesh=d / "box.obj", camera=d / "camera.json", video=d / "video.mp4", init_pose=d / "pose_4x4.json")
    a.update(over)
    out = ["track"]
    for k, v in a.items():
        if v is not None:
            out += [f"--{k.replace('_', '-')}", v]
    return out


BAD_TRACK = {
    "missing mesh": (dict(mesh="nope/missing.ply"), "missing.ply", "not found"),
    "broken mesh": (dict(mesh="{bad}/broken.ply"), "broken.ply", ""),
    "missing camera": (dict(camera="nope/cam.json"), "cam.json", "not found"),
    "malformed camera JSON": (dict(camera="{bad}/malformed.json"), "malformed.json", "malformed JSON"),
    "camera not an object": (dict(camera="{bad}/list_camera.json"), "list_camera.json", "expected a JSON object"),
    "camera size vs video": (dict(camera="{bad}/wrong_size_camera.json"), "video.mp4", "does not match"),
    "unreadable video": (dict(video="{bad}/garbage.mp4"), "garbage.mp4", "cannot open the video"),
    "missing video": (dict(video="nope/clip.mp4"), "clip.mp4", "not found"),
    "malformed pose": (dict(init_pose="{bad}/malformed.json"), "malformed.json", "malformed JSON"),
    "bad pose values": (dict(init_pose="{bad}/bad_pose.json"), "bad_pose.json", "'R' must be 9 numbers"),
    "pose not a rotation": (dict(init_pose="{bad}/not_rotation.json"), "not_rotation.json", "not a rotation"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRACK))
def test_bad_track_input(case, data, bad_files, capsys):
    over, fname, why = BAD_TRACK[case]
    over = {k: str(v).replace("{bad}", str(bad_files)) for k, v in over.items()}
    rc, stdout, err = run_main(capsys, *_track_args(data, **over))
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gotrack-cv: error: ") and fname in lines[0] and why in lines[0], lines[0]
    assert "Traceback" not in err


def test_bad_frames_dir_and_eval_dir(data, bad_files, capsys):
    rc, _, err = run_main(capsys, *_track_args(data, video=None, frames=bad_files / "empty_frames"))
    assert rc == 2 and "empty_frames" in err and "no images" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run_main(capsys, "eval", bad_files, "--mesh", data["dir"] / "box.obj")
    assert rc == 2 and str(bad_files) in err and "BOP scene" in err
    rc, _, err = run_main(capsys, "refine", "--mesh", data["dir"] / "box.obj", "--camera", bad_files /
                          "wrong_size_camera.json", "--image", data["dir"] / "image3.png", "--pose",
                          data["dir"] / "coarse.json")
    assert rc == 2 and "image3.png" in err and "does not match" in err


def test_console_script_bad_input_and_debug(data, bad_files):
    """The console script's own process: one line, no traceback, FFmpeg's noise silenced before the
    first video opens (only a fresh process shows that)."""
    args = _track_args(data, camera=bad_files / "malformed.json")
    r = run_cli_process(*args)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "malformed.json" in r.stderr
    assert "Traceback" not in r.stderr
    # --debug's traceback: test_front_door.py test_debug_shows_traceback_and_exits_2 (in this process)
    r = run_cli_process(*_track_args(data, video=bad_files / "garbage.mp4"))  # FFmpeg's own noise is silenced
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_usage_error_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["track", "--mesh", "x.ply"])
    assert e.value.code == 2


def test_generate_then_eval(tmp_path, capsys):
    rc, out, _ = run_main(capsys, "generate", tmp_path / "ds", "--frames", 4, "--variant", "noisy")
    assert rc == 0 and (tmp_path / "ds" / "test" / "000001" / "scene_gt.json").is_file()
    rc, out, _ = run_main(capsys, "eval", tmp_path / "ds" / "test" / "000001", "--out", tmp_path / "ev")
    assert rc == 0 and (tmp_path / "ev" / "report.json").is_file()
    summary = json.loads((tmp_path / "ev" / "report.json").read_text())["summary"]["all"]
    assert summary["n"] == 3 and summary["success_5cm5deg"] >= 66.0
