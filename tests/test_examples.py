"""Smoke tests: every example runs with no arguments on generated data."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name", ["track_video.py", "opencv_loop.py", "swap_backends.py", "refine_image.py"])
def test_example_runs(name, tmp_path):
    env = dict(os.environ, TMPDIR=str(tmp_path))  # the examples' generated inputs go there
    r = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr
    assert r.stdout.strip()
