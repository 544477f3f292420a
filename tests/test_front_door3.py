"""Front door, third pass (issue 29): what a new user hit.  Each test names its item; items 1-3, 8
and 9 are tested where their command is (test_cli.py test_info and test_demo_files_..., the
cache and onboarding-bar tests of test_front_door2.py, test_examples.py)."""
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.model import ObjectModel
from gotrack_cv.learned import dinov2

from cli_run import run_cli, write_user_files

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A box mesh in mm and the same mesh in metres, a camera, one image and its true pose (mm)."""
    d = tmp_path_factory.mktemp("user29")
    model, _, (frame,) = write_user_files(d, 1, seed=2)
    (d / "box.obj").rename(d / "box_mm.obj")
    ObjectModel(model.vertices / 1000.0, model.faces, model.vertex_colors, model.triangle_uvs, model.texture,
                name="box_m").save(d / "box_m.obj")
    cv2.imwrite(str(d / "image.png"), frame.bgr)
    (d / "frames").mkdir()
    cv2.imwrite(str(d / "frames" / "0000.png"), frame.bgr)
    behind = frame.pose.copy()
    behind[:3, 3] *= -1
    (d / "behind.json").write_text(json.dumps({"pose": behind.tolist()}))
    return d, frame


def _refine(d, mesh, pose, *extra):
    return run_cli("refine", "--mesh", d / mesh, "--camera", d / "camera.json", "--image", d / "image.png",
                   "--pose", d / pose, *extra)


# -- 4: refine says when mesh and pose disagree about units ----------------------------------------
def test_refine_warns_about_a_mesh_in_metres_with_a_pose_in_mm(user, tmp_path):
    d, _ = user
    r = _refine(d, "box_m.obj", "pose.json", "--out", tmp_path / "r.json")
    warning = [ln for ln in r.stderr.splitlines() if ln.startswith("gotrack-cv: warning: ")]
    assert len(warning) == 1 and "pose.json" in warning[0] and "same units" in warning[0], r.stderr
    r = _refine(d, "box_mm.obj", "pose.json", "--out", tmp_path / "r.json")      # the same units: quiet
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


# -- 7: an object behind the camera: the error names the file --------------------------------------
def test_behind_the_camera_names_the_pose_file(user, tmp_path):
    d, _ = user
    for r in (_refine(d, "box_mm.obj", "behind.json"),
              run_cli("track", "--mesh", d / "box_mm.obj", "--camera", d / "camera.json", "--frames", d / "frames",
                      "--init-pose", d / "behind.json", "--out", tmp_path / "p.jsonl")):
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"{d / 'behind.json'}: the object is behind the camera" in r.stderr and "pose0" not in r.stderr


# -- 5: models fetch checks for onnx before downloading ------------------------------------------
def test_models_fetch_without_onnx_names_the_extra_before_downloading(tmp_path, monkeypatch):
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))           # nothing fetched there
    monkeypatch.setitem(sys.modules, "onnx", None)                  # `import onnx` fails, as after `pip install .`

    def no_download(*a, **k):
        raise AssertionError("downloaded before checking for onnx")
    monkeypatch.setattr(dinov2.subprocess, "run", no_download)
    r = run_cli("models", "fetch", "dinov2")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "onnx package" in r.stderr and 'pip install "gotrack_cv[dinov2]"' in r.stderr
    setup = (ROOT / "setup.py").read_text()
    assert re.search(r'"dinov2": \[[^]]*"onnx', setup), "the extra the message names installs onnx"


# -- 6: what the docs' commands write stays out of git; output folders are made ------------------
def _documented_outputs():
    for doc in ("README.md", "docs/USAGE.md"):
        for line in (ROOT / doc).read_text().replace("\\\n", " ").splitlines():
            if line.lstrip().startswith("gotrack-cv "):
                words = shlex.split(line.split("#")[0])
                yield from (words[i + 1] for i, w in enumerate(words[:-1]) if w in ("--out", "--overlay"))


def test_documented_outputs_and_the_virtualenv_are_git_ignored():
    paths = sorted(set(_documented_outputs())) + [".venv/bin/python", "gotrack_demo/demo.mp4"]
    assert len(paths) > 8
    r = subprocess.run(["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True)
    ignored = set(r.stdout.split())
    assert ignored == set(paths), f"not git-ignored: {sorted(set(paths) - ignored)}"


def test_track_creates_its_output_folders(user, tmp_path):
    d, _ = user
    out, ov = tmp_path / "a" / "poses.jsonl", tmp_path / "b" / "c" / "tracked.mp4"
    r = run_cli("track", "--mesh", d / "box_mm.obj", "--camera", d / "camera.json", "--frames", d / "frames",
                "--init-pose", d / "pose.json", "--out", out, "--overlay", ov)
    assert r.returncode == 0, r.stderr
    assert len(out.read_text().splitlines()) == 1 and ov.is_file()


# -- 10: the README says what ships and what ok=False returns ---------------------------------------
def test_readme_names_every_matcher_and_the_shipped_network():
    readme = (ROOT / "README.md").read_text()
    listed = re.search(r"the (\d+) matchers \(([^)]*)\)", readme)
    assert listed, "the README lists the matchers"
    names = re.findall(r"`([\w+]+)`", listed.group(2))
    assert sorted(names) == sorted(g.available_matchers()) and int(listed.group(1)) == len(names)
    assert "not available" not in readme and "`gotrack`" in readme and (ROOT / "models/gotrack_decoder.onnx").is_file()


def test_ok_false_promise_matches_the_refiners_options():
    """The README and the result's docstring promise that ok=False returns the given pose unchanged;
    an option that breaks that promise (the former learned_ok gate) must be named where it is made."""
    from gotrack_cv.pose.base import Refinement

    readme = " ".join((ROOT / "README.md").read_text().split())
    doc = " ".join(Refinement.__doc__.split())
    gates = [f for f in ("learned_ok",) if hasattr(g.JointRefiner.Params(), f)]
    for text in (readme, doc):
        assert re.search(r"ok\W{0,4}False.{0,200}(unchanged|exactly the input pose)", text), text
        assert all(f in text for f in gates) and ("learned_ok" in text) == bool(gates), (gates, text)


# -- 11: pose helpers at the top level, in OpenCV's terms --------------------------------------------
def test_pose_helpers_are_gt_names_that_agree_with_opencv(user):
    _, frame = user
    rvec, tvec = g.rvec_tvec_from_pose(frame.pose)
    R, _ = cv2.Rodrigues(rvec)
    np.testing.assert_allclose(R, frame.pose[:3, :3], atol=1e-9)
    np.testing.assert_allclose(g.pose_from_rvec_tvec(rvec, tvec), frame.pose, atol=1e-9)
    np.testing.assert_allclose(g.pose_from_rt(R, tvec.ravel()), frame.pose, atol=1e-9)
    # a camera at eye looking at target: target on the optical axis, at the eye's distance
    T = g.look_at_pose(eye=(0.0, -300.0, 400.0), target=(10.0, 20.0, 30.0))
    p = T[:3, :3] @ np.array([10.0, 20.0, 30.0]) + T[:3, 3]
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-9)
    assert p[2] == pytest.approx(np.linalg.norm(np.array([10.0, 320.0, -370.0])))
    readme = (ROOT / "README.md").read_text()
    assert all(f"gt.{n}" in readme for n in ("pose_from_rvec_tvec", "rvec_tvec_from_pose", "look_at_pose"))
