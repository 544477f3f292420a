"""gotrack_cv.pose.learned_score (DINOv2 feature agreement of render and photo, the learned score the
benchmarks measure), on rendered scenes with known poses."""
import numpy as np
import pytest

import gotrack_cv as g
from gotrack_cv.core.geometry import perturb_pose
from gotrack_cv.data.images import background
from gotrack_cv.data.synthetic import random_pose
from gotrack_cv.learned.dinov2 import Encoder
from gotrack_cv.pose.learned_score import FeatureAgreement
from test_dinov2 import MODEL, needs_model

pytestmark = needs_model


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


def test_agreement_without_the_model_names_the_fetch_command(box, camera, tmp_path, monkeypatch):
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))
    with pytest.raises(g.ModelFileError, match="models fetch dinov2"):
        FeatureAgreement(box, camera)
