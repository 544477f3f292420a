"""What a new user meets first: file errors, the demo video, truncated videos, noisy loaders,
the install script, the examples' output folder, the documented matchers, a wheel install."""
import json
import os
import re
import shutil
import site
import stat
import subprocess
import sys
import sysconfig
from pathlib import Path

import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv import viz
from gotrack_cv.app import demo
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.core.geometry import perturb_pose

from cli_run import run_cli, write_user_files

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 16-frame video of the box, the same video with data zeroed mid-file, mesh, camera, pose."""
    d = tmp_path_factory.mktemp("front")
    _, _, frames = write_user_files(d, 16, scale=0.25, seed=1)
    viz.write_video(d / "clip.mp4", (f.bgr for f in frames), fps=30.0)
    raw = bytearray((d / "clip.mp4").read_bytes())
    n = len(raw)
    raw[n // 2:n // 2 + n // 5] = bytes(n // 5)  # corrupt data mid-file; the header still says 16 frames
    (d / "corrupt.mp4").write_bytes(bytes(raw))
    return d, frames


# -- library: files name themselves ---------------------------------------------------------------
def test_camera_from_json_names_the_file(tmp_path):
    with pytest.raises(g.InputFileError, match="nope.json: camera file not found"):
        g.Camera.from_json(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text('{"K": [1, 2')
    with pytest.raises(g.InputFileError, match="bad.json: malformed JSON"):
        g.Camera.from_json(tmp_path / "bad.json")
    (tmp_path / "nok.json").write_text('{"width": 10, "height": 10}')
    with pytest.raises(g.InputFileError, match="nok.json: not a valid camera"):
        g.load_camera(tmp_path / "nok.json")
    cam = synthetic.rbot_camera()
    (tmp_path / "cam.json").write_text(json.dumps(cam.to_dict()))
    np.testing.assert_array_equal(g.load_camera(tmp_path / "cam.json").K, cam.K)


def test_load_pose_is_public(tmp_path):
    T = perturb_pose(np.eye(4) @ np.diag([1, 1, 1, 1.0]), np.random.default_rng(0), 10, 5)
    T[2, 3] += 500
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    (tmp_path / "p.json").write_text(json.dumps({"rvec": rvec.ravel().tolist(), "tvec": T[:3, 3].tolist()}))
    np.testing.assert_allclose(g.load_pose(tmp_path / "p.json"), T, atol=1e-9)
    with pytest.raises(g.InputFileError, match="missing.json"):
        g.load_pose(tmp_path / "missing.json")


def test_broken_mesh_is_quiet_and_names_the_reason(tmp_path):
    """RPly / Open3D print to the file descriptors directly; a load must print nothing there."""
    (tmp_path / "broken.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1 2\n")
    code = ("import gotrack_cv as g\ntry:\n    g.ObjectModel.load('broken.ply')\nexcept g.ModelFileError as e:\n"
            "    print('ERR', e)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.stderr == "" and "Open3D" not in r.stdout and "\x1b[" not in r.stdout, (r.stdout, r.stderr)
    assert r.stdout.startswith("ERR broken.ply:") and "RPly" in r.stdout  # the reader's reason is kept


# -- demo: colours and the video --------------------------------------------------------------------
def test_demo_overlay_colours_match_the_legend():
    model = meshes.textured_box(seed=0)
    camera = synthetic.rbot_camera().scaled(0.5)
    f = next(iter(synthetic.make_sequence(model, camera, 1, seed=0)))
    est = perturb_pose(f.pose, np.random.default_rng(1), 4.0, 6.0)
    row = dict(frame=0, ok=True, score=0.9, event="", pose=est)
    img = demo._overlay(f, row, g.RaycastRenderer(model), camera, np.zeros(1), np.zeros(1))
    near = lambda bgr: int((np.abs(img.reshape(-1, 3).astype(int) - bgr).sum(1) < 60).sum())  # noqa: E731
    assert "orange: ground truth" in demo.LEGEND and "green: estimate" in demo.LEGEND
    b, gr, r = demo.GROUND_TRUTH_BGR
    assert r > 200 and 120 < gr < 200 and b < 50  # orange in BGR
    assert near(demo.GROUND_TRUTH_BGR) > 100 and near(demo.ESTIMATE_BGR) > 100  # both outlines visible


def test_browser_codec_is_what_it_says(tmp_path):
    """browser_fourcc names a codec this OpenCV really writes (H.264 or VP9), or None."""
    fcc = viz.browser_fourcc()
    if fcc is None:
        pytest.skip("this OpenCV build writes neither H.264 nor VP9 (demo.mp4 stays MPEG-4 Part 2)")
    frames = [np.full((64, 96, 3), 40 * i, np.uint8) for i in range(4)]
    assert viz.write_video(tmp_path / "b.mp4", frames, fps=10, fourcc=fcc) == 4
    cap = cv2.VideoCapture(str(tmp_path / "b.mp4"))
    tag = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    assert tag.lower() in ("avc1", "h264", "vp09", "vp90"), tag  # H.264 or VP9, not MPEG-4 Part 2


# -- track: truncated video, nothing saved ---------------------------------------------------------
def test_frame_source_flags_a_truncated_video(clip):
    d, _ = clip
    src = g.FrameSource(video=d / "clip.mp4")
    assert len(list(src)) == 16 and not src.truncated
    src = g.FrameSource(video=d / "corrupt.mp4")
    with pytest.warns(UserWarning, match="corrupt.mp4: the video ended after"):
        n = len(list(src))
    assert src.truncated and src.total == 16 and 0 < n == src.n_read < 16


def test_track_truncated_video_without_outputs(clip):
    """Exit status 1 and a warning for the early end; a warning that nothing was saved."""
    d, _ = clip
    r = run_cli("track", "--mesh", d / "box.obj", "--camera", d / "camera.json", "--init-pose", d / "pose.json",
                "--video", d / "corrupt.mp4")
    assert r.returncode == 1, r.stderr
    m = re.search(r"warning: \S*corrupt.mp4: the video ended after (\d+) of its 16 frames", r.stderr)
    assert m and 0 < int(m.group(1)) < 16, r.stderr
    assert "nothing was saved" in r.stderr and "--out" in r.stderr
    assert f"tracked {m.group(1)} frames" in r.stdout


def test_debug_shows_traceback_and_exits_2(tmp_path):
    r = run_cli("--debug", "refine", "--mesh", tmp_path / "none.ply", "--camera", tmp_path / "c.json", "--image",
                tmp_path / "i.png", "--pose", tmp_path / "p.json")
    assert r.returncode == 2 and "Traceback" in r.stderr and "i.png: image file not found" in r.stderr


def test_refine_options_have_help():
    from gotrack_cv.app.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("refine", "track", "demo"):
        for action in sub.choices[name]._actions:
            if action.dest not in ("help", "seed"):
                assert action.help, f"{name} --{action.dest} has no help text"


# -- install.sh: apt only for what is missing ------------------------------------------------------
def _fake_bin(d: Path, name: str, body: str):
    p = d / name
    p.write_text("#!/bin/sh\n" + body + "\n")
    p.chmod(p.stat().st_mode | stat.S_IEXEC)


@pytest.mark.parametrize("libs_present", [True, False])
def test_install_sh_runs_apt_only_when_needed(tmp_path, libs_present):
    """Fake ldconfig / id / apt-get / sudo on PATH: with the libraries present apt is not run; with
    them missing and no root, the script stops with a message naming the packages."""
    fake = tmp_path / "bin"
    fake.mkdir()
    listing = "libusb-1.0.so.0 (libc6,x86-64) => /x\\nlibgomp.so.1 (libc6,x86-64) => /y" if libs_present else ""
    _fake_bin(fake, "ldconfig", f'printf "{listing}\\n"')
    _fake_bin(fake, "id", 'if [ "$1" = "-u" ]; then echo 1000; else /usr/bin/id "$@"; fi')
    _fake_bin(fake, "apt-get", f'echo "apt-get $*" >> {tmp_path}/apt.log')
    _fake_bin(fake, "sudo", "exit 1")  # no password-less sudo either
    env = dict(os.environ, PATH=f"{fake}:{os.environ['PATH']}", GOTRACK_CV_INSTALL_DRY_RUN="1")
    env.pop("SUDO_USER", None)
    r = subprocess.run(["bash", str(ROOT / "install.sh")], capture_output=True, text=True, env=env, timeout=60,
                       stdin=subprocess.DEVNULL)
    apt_ran = (tmp_path / "apt.log").exists()
    if libs_present:
        assert r.returncode == 0, r.stdout + r.stderr
        assert not apt_ran and "system libraries: present" in r.stdout
    else:
        assert r.returncode == 1 and not apt_ran
        assert "libusb-1.0-0" in r.stderr and "libgomp1" in r.stderr and "root" in r.stderr


# -- examples: the user picks the output folder, else one under the temporary folder; both are kept ----
def test_examples_output_folder(tmp_path):
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from _demo_inputs import output_folder\n"
            "d = output_folder(); open(d + '/out.txt', 'w').write('x'); print(d)")
    env = dict(os.environ, TMPDIR=str(tmp_path))
    env.pop("GOTRACK_CV_EXAMPLES_OUT", None)
    r = run_script_code(code, env)
    assert r.returncode == 0, r.stderr
    folder = Path(r.stdout.splitlines()[-1])
    assert folder.parent == tmp_path / "gotrack_examples" and f"writing into {folder}" in r.stdout
    assert (folder / "out.txt").is_file()                       # kept
    env["GOTRACK_CV_EXAMPLES_OUT"] = str(tmp_path / "mine")
    r = run_script_code(code, env)
    assert r.returncode == 0 and (tmp_path / "mine" / "out.txt").is_file(), r.stderr
    assert "writing into" not in r.stdout
    for name in ("track_video.py", "opencv_loop.py", "refine_image.py"):  # they all write there
        text = (ROOT / "examples" / name).read_text()
        assert "make_demo_inputs()" in text or "output_folder()" in text, name
        assert "mkdtemp" not in text, name


def run_script_code(code, env):
    return subprocess.run([sys.executable, "-c", code, str(ROOT / "examples")], env=env, capture_output=True,
                          text=True, timeout=60)


# -- docs: every registered matcher is documented ---------------------------------------------------
def test_every_matcher_is_documented():
    usage = (ROOT / "docs" / "USAGE.md").read_text()
    section = usage[usage.index("## Matchers"):]
    section = section[:section.find("\n## ", 5)] if "\n## " in section[5:] else section
    for name in g.available_matchers():
        assert f"`{name}`" in section, f"matcher {name!r} is not in docs/USAGE.md, section Matchers"


def test_install_docs_run_the_tests_with_the_environments_python():
    readme, usage = (ROOT / "README.md").read_text(), (ROOT / "docs" / "USAGE.md").read_text()
    assert 'python3 -m pytest -q -m "not slow"' in readme and "docs/USAGE.md#install" in readme
    assert "python -m pytest" in usage and "python3 -m venv" in usage


# -- a wheel, installed elsewhere, finds its model file --------------------------------------------
def _see_dependencies_only(py):
    """Let the virtualenv of `py` import this interpreter's installed packages (numpy, cv2, ...) as
    plain directories: unlike --system-site-packages, their .pth hooks do not run, so an editable
    gotrack_cv installed there (install.sh's, pointing at some other checkout) cannot shadow the
    copy under test."""
    dirs = {p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
            if Path(p).is_dir()}
    venv_site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True, timeout=60).stdout.strip()
    (Path(venv_site) / "zz_dependencies.pth").write_text("\n".join(sorted(dirs)) + "\n")


@pytest.mark.slow
def test_wheel_install_finds_the_shipped_model(tmp_path):
    """Build a wheel from a copy of the source, install it into a fresh virtualenv (that sees this
    interpreter's packages for the dependencies), and run the XFeat matcher from outside the source
    tree; a (PEP 660) editable install of the copy finds the model through importlib.resources too."""
    pytest.importorskip("wheel")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("setup.py", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "gotrack_cv", src / "gotrack_cv", ignore=ignore)
    shutil.copytree(ROOT / "models", src / "models", ignore=ignore)
    pip = ["-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([sys.executable, *pip, "wheel", "--no-deps", "--no-build-isolation", "-w", tmp_path / "dist",
                    src], check=True, capture_output=True, timeout=300)
    wheel = next((tmp_path / "dist").glob("gotrack_cv-*.whl"))
    check = ("import sys, importlib.util, numpy as np, gotrack_cv as g\n"
             "from gotrack_cv.learned.onnx import shipped_model\n"
             "from gotrack_cv.matchers import Template\n"
             "rng = np.random.default_rng(0)\n"
             "img = (rng.random((16, 16, 3)) * 255).astype(np.uint8).repeat(14, 0).repeat(14, 1)\n"
             "t = Template(img, None, np.ones(img.shape[:2], bool), None, np.eye(4))\n"
             "m = g.create_matcher('xfeat').match(t, np.roll(img, 3, axis=1))\n"
             "print(g.__file__); print(shipped_model('xfeat.onnx')); print(len(m))\n"
             "print(importlib.util.find_spec('gotrack_cv.models') is not None)\n"
             "print(shipped_model('gotrack_decoder.onnx'))\n")
    for mode in ("wheel", "editable"):
        venv = tmp_path / f"venv_{mode}"
        subprocess.run([sys.executable, "-m", "venv", venv], check=True, timeout=120)
        py = venv / "bin" / "python"
        _see_dependencies_only(py)
        target = ["--force-reinstall", wheel] if mode == "wheel" else ["--no-build-isolation", "--use-pep517", "-e", src]
        subprocess.run([py, *pip, "install", "--no-deps", "--no-index", *target], check=True, capture_output=True,
                       timeout=300)
        r = subprocess.run([py, "-c", check], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        pkg, model, n, found, decoder = r.stdout.split()  # decoder: the GoTrack network's (issue 20)
        home = venv if mode == "wheel" else src
        assert Path(pkg).is_relative_to(home) and Path(model).is_relative_to(home), r.stdout
        assert not Path(model).is_relative_to(ROOT) and Path(model).is_file()
        assert int(n) > 20 and found == "True"
        assert Path(decoder).is_relative_to(home) and Path(decoder).is_file()
