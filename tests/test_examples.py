"""The examples: each runs with no arguments on generated data, prints help for --help, refuses a
wrong number of arguments, and runs on the user's own files with a BOP-format pose file."""
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ALL = ["track_video.py", "opencv_loop.py", "swap_backends.py", "refine_image.py"]
WITH_FILES = ["track_video.py", "opencv_loop.py", "refine_image.py"]


def outputs(folder) -> list:
    """What an example left in ``folder`` (its cwd and TMPDIR), hidden files aside."""
    return [p for p in Path(folder).iterdir() if not p.name.startswith(".")]


def run(name, *args, cwd, env=None):
    env = dict(os.environ, TMPDIR=str(cwd), **(env or {}))  # the examples' generated inputs go there
    return subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name", ALL)
def test_example_runs(name, tmp_path):
    r = run(name, cwd=tmp_path)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr
    assert r.stdout.strip()


@pytest.mark.parametrize("name", ALL)
def test_help_prints_help_and_runs_nothing(name, tmp_path):
    r = run(name, "--help", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("usage:"), r.stderr
    assert "wrote" not in r.stdout and not outputs(tmp_path)


@pytest.mark.parametrize("name", WITH_FILES)
def test_wrong_number_of_arguments_is_an_error(name, tmp_path):
    r = run(name, "a.mp4", "b.obj", cwd=tmp_path)
    assert r.returncode == 2 and "error: expected 4 inputs" in r.stderr, r.stderr
    assert "wrote" not in r.stdout and "generated" not in r.stdout and not outputs(tmp_path)


@pytest.fixture(scope="module")
def user_files(tmp_path_factory):
    """A user's files: video, mesh, camera, first frame, and the initial pose as BOP writes it."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        from _demo_inputs import make_demo_inputs
    finally:
        sys.path.remove(str(EXAMPLES))
    folder = tmp_path_factory.mktemp("user")
    d = make_demo_inputs(str(folder), n_frames=12)
    P = np.array(json.load(open(d["init_pose"]))["pose"])
    d["bop_pose"] = str(folder / "pose_bop.json")
    Path(d["bop_pose"]).write_text(json.dumps({"cam_R_m2c": P[:3, :3].ravel().tolist(), "cam_t_m2c": P[:3, 3].tolist()}))
    ok, frame = cv2.VideoCapture(d["video"]).read()
    d["image"] = str(folder / "frame0.png")
    cv2.imwrite(d["image"], frame)
    return d


@pytest.mark.parametrize("name", WITH_FILES)
def test_example_on_user_files_with_a_bop_pose(name, user_files, tmp_path):
    d = user_files
    first = d["image"] if name == "refine_image.py" else d["video"]
    out = tmp_path / ("out.png" if name == "refine_image.py" else "out.mp4")
    r = run(name, first, d["mesh"], d["camera"], d["bop_pose"], out, cwd=tmp_path)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr and "generated" not in r.stdout
    assert out.stat().st_size > 1000


@pytest.mark.parametrize("name", WITH_FILES)
def test_example_bad_pose_file_is_one_line(name, user_files, tmp_path):
    d = user_files
    bad = tmp_path / "bad.json"
    bad.write_text('{"cam_R_m2c": [1, 2, 3]}')
    first = d["image"] if name == "refine_image.py" else d["video"]
    r = run(name, first, d["mesh"], d["camera"], bad, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(bad) in r.stderr, r.stderr
