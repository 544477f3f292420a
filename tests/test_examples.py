"""The examples: each runs with no arguments on generated data, prints help for --help, refuses a
wrong number of arguments, and runs on the user's own files with a BOP-format pose file.  They run
in this process (tests/cli_run.py run_script); one runs as a script in a fresh interpreter, where
what it leaves behind when the interpreter exits shows."""
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_run import run_script

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ALL = ["track_video.py", "opencv_loop.py", "swap_backends.py", "refine_image.py"]
WITH_FILES = ["track_video.py", "opencv_loop.py", "refine_image.py"]


def outputs(folder) -> list:
    """What an example left in ``folder`` (its cwd and TMPDIR), hidden files aside."""
    return [p for p in Path(folder).iterdir() if not p.name.startswith(".")]


def run(name, *args, cwd, env=None):
    env = dict(os.environ, TMPDIR=str(cwd), **(env or {}))  # the examples' generated inputs go there
    env.pop("GOTRACK_CV_EXAMPLES_OUT", None)
    return run_script(EXAMPLES / name, *args, cwd=cwd, env=env)


@pytest.mark.parametrize("name", ALL)
def test_example_runs(name, tmp_path):
    r = run(name, *(["--frames", "3"] if name == "swap_backends.py" else []), cwd=tmp_path)  # its option: 20 by default
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr
    assert r.stdout.strip()


def test_what_an_example_says_it_wrote_is_there_when_it_ends(tmp_path):
    """In a fresh interpreter: every file the example says it wrote exists after the interpreter
    exits, in the folder it names (no environment variable needed)."""
    env = dict(os.environ, TMPDIR=str(tmp_path))
    env.pop("GOTRACK_CV_EXAMPLES_OUT", None)
    r = subprocess.run([sys.executable, str(EXAMPLES / "refine_image.py")], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wrote = [ln.split("wrote ", 1)[1].split(":")[0] for ln in r.stdout.splitlines() if ln.startswith("wrote ")]
    assert wrote and all(Path(p).is_file() and Path(p).stat().st_size > 1000 for p in wrote), r.stdout
    folder = tmp_path / "gotrack_examples" / "refine_image"
    assert all(Path(p).parent == folder for p in wrote) and f"writing into {folder}" in r.stdout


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
