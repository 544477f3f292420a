"""Front door, second pass (issue 22): validated demo options, honest summaries, box feedback in
words about boxes, OpenCV/FFmpeg noise behind our one-line errors, quiet progress bars, the visible
ground truth, the cache command.  The command lines run in this process (tests/cli_run.py), those that
only a fresh interpreter can show (FFmpeg's log level, a terminal) in one."""
import fcntl
import io
import json
import os
import pty
import re
import struct
import sys
import termios
from pathlib import Path

import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv import viz
from gotrack_cv.app import demo
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.data.images import PHOTOS

import cli_run
from test_dinov2 import MODEL, needs_model


def run_cli(*argv, env=None):
    return cli_run.run_cli(*argv, env=env)


def lines(text):
    return [ln for ln in text.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A user's files: mesh, camera, an 8-frame mp4 and MJPG AVI (+ a truncated copy), a pose, an image."""
    d = tmp_path_factory.mktemp("user22")
    model = meshes.textured_box(seed=0)
    camera = synthetic.rbot_camera().scaled(0.5)
    frames = list(synthetic.make_sequence(model, camera, 8, seed=1))
    viz.write_video(d / "clip.mp4", (f.bgr for f in frames), fps=30.0)
    viz.write_video(d / "clip.avi", (f.bgr for f in frames), fps=30.0, fourcc="MJPG")
    raw = (d / "clip.avi").read_bytes()
    (d / "truncated.avi").write_bytes(raw[: int(len(raw) * 0.55)])  # cut inside a JPEG frame
    model.save(d / "box.obj")
    (d / "camera.json").write_text(json.dumps(camera.to_dict()))
    P = frames[0].pose
    (d / "pose_bop.json").write_text(json.dumps({"cam_R_m2c": P[:3, :3].ravel().tolist(), "cam_t_m2c": P[:3, 3].tolist()}))
    cv2.imwrite(str(d / "frame0.png"), frames[0].bgr)
    return d, model, camera, frames


def track(d, *extra, env=None, run=run_cli):
    return run("track", "--mesh", d / "box.obj", "--camera", d / "camera.json", *extra, env=env)


# -- 4: validated demo options ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nosuchphoto", "data_dir"])
def test_demo_unknown_background_is_one_line_naming_the_choices(name, tmp_path):
    r = run_cli("demo", "--background", name, "--out", tmp_path / "demo")
    assert r.returncode == 2 and lines(r.stderr) == [lines(r.stderr)[0]], r.stderr
    assert f"unknown photo {name!r}" in r.stderr and all(p in r.stderr for p in PHOTOS)
    assert not (tmp_path / "demo").exists()


def test_demo_help_lists_the_photos():
    r = run_cli("demo", "--help")
    assert r.returncode == 0 and all(p in " ".join(r.stdout.split()) for p in PHOTOS)


def test_library_demo_refuses_unknown_background(tmp_path):
    with pytest.raises(g.InvalidInputError, match="choose one of: astronaut"):
        demo.run_demo(tmp_path, demo.DemoParams(frames=2, background="data_dir"))


# -- 9: honest summaries ---------------------------------------------------------------------------
def test_max_frames_zero_is_an_error(user):
    d = user[0]
    r = track(d, "--video", d / "clip.mp4", "--init-pose", d / "pose_bop.json", "--max-frames", "0")
    assert r.returncode == 2 and "--max-frames: need at least 1" in r.stderr and "fps" not in r.stdout


def test_track_summary_counts_registrations_per_update(user, tmp_path):
    d = user[0]
    r = track(d, "--video", d / "clip.mp4", "--init-pose", d / "pose_bop.json", "--out", tmp_path / "p.jsonl")
    assert r.returncode == 0, r.stderr
    m = re.search(r"tracked 8 frames .* ok on (\d+) of 8 frames .*, (\d+) model-to-frame registrations in 7 updates",
                  r.stdout)
    assert m, r.stdout
    events = [json.loads(ln)["event"] for ln in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert int(m.group(2)) >= events.count("registration") and "% of frames" not in r.stdout.split("ok on")[1]


# -- 10: box feedback that talks about boxes -------------------------------------------------------
@pytest.mark.parametrize("box, words", [("150,120,1,1", "too small"), ("300,240,100,100", "lies inside")])
def test_bad_init_box_is_refused_in_box_words(user, box, words):
    d = user[0]
    r = track(d, "--video", d / "clip.mp4", "--init-box", box)
    assert r.returncode == 2 and words in r.stderr and "units" not in r.stderr, r.stderr
    assert len(lines(r.stderr)) == 1 and "onboarding" not in r.stdout


def test_negative_box_is_accepted_without_the_equals_sign(user):
    d = user[0]
    r = track(d, "--video", d / "clip.mp4", "--init-box", "-30,-30,60,60")  # parsed, then refused: 25 % inside
    assert r.returncode == 2 and "box: only 25 %" in r.stderr and "expected one argument" not in r.stderr, r.stderr


# -- 11: OpenCV and FFmpeg noise behind our one line -----------------------------------------------
@pytest.mark.parametrize("overlay", ["o.xyz", "o"])
def test_bad_overlay_name_is_one_line_before_any_work(user, tmp_path, overlay):
    d = user[0]
    r = track(d, "--video", d / "clip.mp4", "--init-pose", d / "pose_bop.json", "--overlay", tmp_path / overlay)
    assert r.returncode == 2 and lines(r.stderr) == [lines(r.stderr)[0]], r.stderr
    assert r.stderr.startswith("gotrack-cv: error: ") and overlay in r.stderr and "WARN" not in r.stderr
    assert "tracked" not in r.stdout


def test_refine_bad_overlay_image_name_is_one_line(user, tmp_path):
    d = user[0]
    r = run_cli("refine", "--mesh", d / "box.obj", "--camera", d / "camera.json", "--image", d / "frame0.png",
                "--pose", d / "pose_bop.json", "--overlay", tmp_path / "o.xyz")
    assert r.returncode == 2 and lines(r.stderr) == [lines(r.stderr)[0]] and "o.xyz" in r.stderr, r.stderr


def test_truncated_avi_has_no_ffmpeg_noise(user):
    d = user[0]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENCV_FFMPEG", "OPENCV_LOG"))}
    r = track(d, "--video", d / "truncated.avi", "--init-pose", d / "pose_bop.json", env=env, run=cli_run.run_cli_process)
    assert r.returncode == 1, r.stderr
    assert "@ 0x" not in r.stderr and "overread" not in r.stderr and "[" not in r.stderr, r.stderr
    assert all(ln.startswith("gotrack-cv: ") for ln in lines(r.stderr)), r.stderr


class _Terminal(io.StringIO):
    def isatty(self):
        return True


# -- 7: progress bars only on a terminal, off inside library calls ---------------------------------
ONBOARD = """
import sys, numpy as np, gotrack_cv as g
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.pose.onboarding import OnboardingParams
m, c = meshes.textured_box(seed=0), synthetic.rbot_camera().scaled(0.5)
p = OnboardingParams(n_views=12, n_inplane=4)
kw = dict(progress=True) if sys.argv[1] == "on" else {}
g.PoseEstimator.create(m, c, g.PoseEstimator.Params(onboarding=p, cache_dir=sys.argv[2], use_cache=False, **kw))
print("done")
"""


def on_a_terminal(args) -> str:
    """stdout + stderr of ``python -c ONBOARD args`` run on a pseudo-terminal."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: a terminal 120 columns wide (a new pty has 0, and tqdm would draw nothing)
        fcntl.ioctl(1, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
        os.execv(sys.executable, [sys.executable, "-c", ONBOARD, *args])
    out = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.waitpid(pid, 0)
    return out.decode(errors="replace")


def test_onboarding_bar_only_when_asked_and_on_a_terminal(tmp_path, monkeypatch):
    assert "onboarding" in on_a_terminal(["on", str(tmp_path)])  # the CLI's setting, on a real terminal: a bar
    from gotrack_cv.pose.onboarding import OnboardingParams
    m, c = meshes.textured_box(seed=0), synthetic.rbot_camera().scaled(0.5)
    p = OnboardingParams(n_views=12, n_inplane=4)
    for kw, stderr in ((dict(), _Terminal()), (dict(progress=True), io.StringIO())):  # a library call: no bar
        monkeypatch.setattr(sys, "stderr", stderr)                                   # even on a terminal;
        g.PoseEstimator.create(m, c, g.PoseEstimator.Params(onboarding=p, cache_dir=str(tmp_path),  # redirected:
                                                            use_cache=False, **kw))                # none either
        assert "onboarding" not in stderr.getvalue() and "\r" not in stderr.getvalue(), (kw, stderr.getvalue())


@needs_model
def test_dinov2_onboarding_bar_only_when_asked_and_on_a_terminal(box, camera, monkeypatch):
    """Issue 29, item 2: the DINOv2 templates' bar follows the same rule as the classical one."""
    from gotrack_cv.learned.dinov2 import Encoder
    from gotrack_cv.pose.foundpose import FeatureParams, build_features

    enc, p = Encoder(MODEL, block=8), FeatureParams(n_views=1, n_inplane=1, crop_px=56, model=str(MODEL))
    for progress, stderr, bar in ((True, _Terminal(), True), (True, io.StringIO(), False), (False, _Terminal(), False)):
        monkeypatch.setattr(sys, "stderr", stderr)
        build_features(box, enc, p, progress=progress) if progress else build_features(box, enc, p)
        assert ("onboarding" in stderr.getvalue()) == bar, (progress, stderr.isatty(), stderr.getvalue())


# -- 6: a visible ground truth ---------------------------------------------------------------------
def orange_pixels(img) -> int:
    return int((np.abs(img.reshape(-1, 3).astype(int) - demo.GROUND_TRUTH_BGR).sum(1) < 60).sum())


def test_ground_truth_is_visible_in_the_contact_sheet(tmp_path):
    """The demo's contact sheet shows the orange ground truth on every frame, even where the
    estimate lies on it (orange counted against the same frames without overlays)."""
    p = demo.DemoParams(frames=4, background="moon")
    res = demo.run_demo(tmp_path, p)
    sheet = cv2.imread(str(res.out / "contact_sheet.png"))
    model, camera = meshes.textured_box(seed=0), synthetic.rbot_camera()
    raw = [f.bgr for f in synthetic.make_sequence(model, camera, 4, 0, background_name="moon")]
    plain = viz.contact_sheet(raw, cols=demo.SHEET_COLS, width=demo.SHEET_WIDTH)
    assert sheet.shape == plain.shape
    assert orange_pixels(sheet) - orange_pixels(plain) > 4 * 300, (orange_pixels(sheet), orange_pixels(plain))
    assert res.summary["rot_err_mean_deg"] < 2.0  # the estimate lies on the ground truth, yet it shows


# -- 8: the cache command --------------------------------------------------------------------------
def test_cache_list_and_clear(tmp_path, monkeypatch):
    env = dict(os.environ, GOTRACK_CV_CACHE=str(tmp_path))
    for kind, n in (("viewpoints", 2), ("templates", 1)):
        (tmp_path / kind).mkdir()
        for i in range(n):
            np.savez(tmp_path / kind / f"{kind}{i}.npz", a=np.zeros(1000))
    r = run_cli("cache", "list", env=env)
    assert r.returncode == 0 and str(tmp_path) in r.stdout and "3 files" in r.stdout, r.stdout
    assert r.stdout.count("viewpoints ") == 2 and "GOTRACK_CV_CACHE_MAX_MB" in r.stdout
    r = run_cli("cache", "clear", "--kind", "viewpoints", env=env)
    assert r.returncode == 0 and "removed 2 files" in r.stdout
    assert not list((tmp_path / "viewpoints").glob("*.npz")) and len(list((tmp_path / "templates").glob("*"))) == 1
    assert "removed 1 files" in run_cli("cache", "clear", env=env).stdout


@needs_model
def test_cache_lists_every_kind_by_mesh_name_and_clears_dinov2_templates(tmp_path, monkeypatch):
    """Issue 29, item 3: what pose from a box and the cues build, DINOv2 templates included, is
    listed with the name of its mesh and can be cleared by kind."""
    from gotrack_cv.cues.viewpoints import sparse_views
    from gotrack_cv.learned.dinov2 import Encoder
    from gotrack_cv.pose.foundpose import FeatureParams, onboard_features
    from gotrack_cv.pose.onboarding import OnboardingParams, onboard

    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))
    model = meshes.textured_box(seed=0)
    model.name = "my box-v2"                               # a user's file name
    sparse_views(model, 20, 20, distance=7.0)
    onboard(model, OnboardingParams(n_views=4, n_inplane=1))
    onboard_features(model, Encoder(MODEL, block=8), FeatureParams(n_views=1, n_inplane=1, crop_px=56, model=str(MODEL)))
    copy = meshes.textured_box(seed=0)
    copy.name = "same content"                             # another name: shares the files, builds nothing
    sparse_views(copy, 20, 20, distance=7.0)
    r = run_cli("cache", "list")
    assert r.returncode == 0 and "3 files" in r.stdout, r.stdout
    listed = [ln for ln in r.stdout.splitlines() if ln.startswith("  ")]
    assert sorted(ln.split()[0] for ln in listed) == ["dinov2_templates", "templates", "viewpoints"], r.stdout
    assert all(ln.endswith("mesh my box-v2") for ln in listed), r.stdout
    r = run_cli("cache", "clear", "--kind", "dinov2_templates")
    assert r.returncode == 0 and "removed 1 files" in r.stdout, r.stdout + r.stderr
    assert not list((tmp_path / "dinov2_templates").glob("*.npz")) and len(list(tmp_path.glob("*/*.npz"))) == 2


# -- 5: every command documented -------------------------------------------------------------------
def test_every_command_and_box_option_is_documented():
    from gotrack_cv.app.cli import build_parser

    root = Path(__file__).resolve().parent.parent
    readme, usage = (root / "README.md").read_text(), (root / "docs" / "USAGE.md").read_text()
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in sub.choices:
        assert f"gotrack-cv {name}" in usage and f"`{name}`" in usage, name
    assert "--init-box" in usage and "--init-box=-10" in usage and "GOTRACK_CV_CACHE" in usage
    for name in ("demo", "track", "refine", "estimate", "eval", "info"):       # the README's short list
        assert f"gotrack-cv {name}" in readme, name
    assert "docs/USAGE.md" in readme


# -- 12: the refine message counts what --iterations sets ------------------------------------------
def test_refine_reports_the_iterations_it_was_given(user, tmp_path):
    d = user[0]
    r = run_cli("refine", "--mesh", d / "box.obj", "--camera", d / "camera.json", "--image", d / "frame0.png",
                "--pose", d / "pose_bop.json", "--iterations", "3", "--out", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    m = re.search(r"(\d+) scales x 3 Gauss-Newton steps \+ (\d+) registrations", r.stdout)
    assert m, r.stdout
    assert json.loads((tmp_path / "r.json").read_text())["iterations"] == 3 * int(m.group(1)) + int(m.group(2))
