import warnings

import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.data.meshes import textured_blob, textured_box
from gotrack_cv.data.synthetic import rbot_camera


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Tests never read or fill the user's cache folder (onboarding templates, viewpoint models)."""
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
