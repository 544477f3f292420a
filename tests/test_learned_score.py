"""gotrack_cv.pose.learned_score (DINOv2 feature agreement of render and photo) and the refiner's
``learned_ok`` check built on it, on rendered scenes with known poses."""
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg
from gotrack_cv.data.images import background
from gotrack_cv.data.synthetic import random_pose
from gotrack_cv.learned.dinov2 import Encoder
from gotrack_cv.pose.learned_score import FeatureAgreement
from test_dinov2 import MODEL, needs_model

pytestmark = needs_model


@pytest.fixture
def fetched_model(monkeypatch):
    """The fetched backbone where the library looks for it (the suite's private cache has none)."""
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(MODEL.parent.parent))


def _scene(model, camera, seed):
    T = random_pose(model, camera, np.random.default_rng(seed))
    r = g.RaycastRenderer(model).render(T, camera)
    img = np.where(r.mask[..., None], r.bgr, background(camera.width, camera.height, seed=seed))
    return np.ascontiguousarray(img), T


def test_agreement_ranks_the_true_pose_above_wrong_ones(box, camera):
    agree = FeatureAgreement(box, camera, Encoder(MODEL, block=8))
    for seed in (1, 2):
        img, T = _scene(box, camera, seed)
        rng = np.random.default_rng(seed)
        wrong = [perturb_pose(T, rng, 25.0, 0.1 * box.diameter) for _ in range(3)]
        s = agree.score(img, [T] + wrong)
        assert s[0] > s[1:].max() and -1.0 <= s.min() and s.max() <= 1.0


def test_refiner_learned_ok_gates_ok_but_keeps_the_refined_pose(box, camera, fetched_model):
    img, T = _scene(box, camera, 3)
    T0 = perturb_pose(T, np.random.default_rng(3), 4.0, 0.02 * box.diameter)
    plain = g.Refiner.create(box, camera).refine(img, T0)
    gated = g.Refiner.create(box, camera, g.Refiner.Params(learned_ok=1.1)).refine(img, T0)
    assert plain.ok and plain.learned is None
    assert gated.ok and gated.learned > 0.3 and np.allclose(gated.pose, plain.pose)
    strict = g.Refiner.create(box, camera, g.Refiner.Params(learned_ok=3.0)).refine(img, T0)  # unreachable: score + agreement <= 2
    assert not strict.ok and "learned_ok" in strict.reason
    assert rotation_error_deg(strict.pose, T) < rotation_error_deg(T0, T)  # refined, only not trusted


def test_learned_ok_without_the_model_names_the_fetch_command(box, camera, tmp_path, monkeypatch):
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))
    with pytest.raises(g.ModelFileError, match="models fetch dinov2"):
        g.Refiner.create(box, camera, g.Refiner.Params(learned_ok=1.1))
