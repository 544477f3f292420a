import warnings

import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.meshes import textured_blob, textured_box
from gotrack_cv.data.synthetic import rbot_camera


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Tests never read or fill the user's cache folder (onboarding templates, viewpoint models).

    One folder for the whole session: what is built from a mesh (keyed by its content, whatever its
    name or file) is built once per session and read back by every later test, by the command lines
    run in this process (tests/cli_run.py) and by the few that start their own process (they inherit
    the variable).  Tests of the cache itself use a folder of their own."""
    mp = pytest.MonkeyPatch()
    mp.setenv("GOTRACK_CV_CACHE", str(tmp_path_factory.mktemp("gotrack_cv_cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def box():
    return textured_box(seed=0)


@pytest.fixture(scope="session")
def blob():
    return textured_blob(triangles=8000, seed=1)


@pytest.fixture(scope="session")
def grey_blob():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return textured_blob(triangles=8000, seed=2, textured=False)


@pytest.fixture(scope="session")
def camera():
    return rbot_camera()


@pytest.fixture(scope="session")
def box_renderer(box):
    return g.RaycastRenderer(box)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
