"""The GoTrack network as a hypothesis source (issue 32): the joint refiner's extra start
(``JointRefiner.Params.hypotheses.network``) and the lost tracker's search hypothesis
(``SearchParams.network_every``), both off by default.  Known ground truth: rendered textured
scenes with exact poses."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gotrack_cv as g
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, turned_about_center
from gotrack_cv.core.metrics import cm_deg_success
from gotrack_cv.data import images
from gotrack_cv.data.synthetic import make_refinement_samples
from gotrack_cv.learned import dinov2
from gotrack_cv.tracking.search import SearchParams

DINO = dinov2.model_path()  # resolved before conftest redirects the cache (see test_dinov2.py)
needs_net = pytest.mark.skipif(not DINO.is_file(), reason=f"DINOv2 not fetched: run `{dinov2.FETCH_COMMAND}`")


def network_params(n: int, min_q: float = 0.1) -> g.JointRefiner.Params:
    p = g.JointRefiner.Params()
    p.hypotheses.network, p.hypotheses.network_min_q = n, min_q
    p.hypotheses.network_kwargs = dict(encoder=str(DINO))
    return p


def test_network_settings_are_checked_and_off_by_default():
    assert g.JointRefiner.Params().hypotheses.network == 0 and SearchParams().network_every == 0
    with pytest.raises(InvalidInputError, match="network"):
        g.JointRefiner.Params().hypotheses.__class__(network=-1)
    with pytest.raises(InvalidInputError, match="network_every"):
        SearchParams(network_every=-2)


@pytest.mark.slow
@needs_net
def test_network_hypothesis_recovers_starts_30_deg_off(box, camera):
    """Textured box, starts 30 deg / 10 mm off that the joint refiner alone does not bring back
    (it returns them unchanged or ends far off).  With three network registrations as one more
    hypothesis, the start whose registration is confident (q 0.9) ends within 2 deg under the
    default q gate (0.1), and with the gate at 0.05 so does the one registered to 2 deg at q 0.09;
    no start ends worse than without the network."""
    rng = np.random.default_rng(5)
    samples = list(make_refinement_samples(box, camera, n=5, seed=11))
    starts = [perturb_pose(s.pose, rng, 30.0, 30.0 * box.diameter / 200) for s in samples]
    off = g.JointRefiner.create(box, camera)
    on = {q: g.JointRefiner.create(box, camera, network_params(3, q)) for q in (0.1, 0.05)}
    err = {k: [] for k in ("off", 0.1, 0.05)}
    for s, P in list(zip(samples, starts))[2:5]:
        err["off"].append(rotation_error_deg(off.refine(s.bgr, P).pose, s.pose))
        for q, ref in on.items():
            err[q].append(rotation_error_deg(ref.refine(s.bgr, P).pose, s.pose))
    assert min(err["off"]) > 25.0, err
    assert sum(e < 2.0 for e in err[0.1]) >= 1 and sum(e < 2.0 for e in err[0.05]) >= 2, err
    assert all(a <= b + 0.5 for q in on for a, b in zip(err[q], err["off"])), err


@pytest.mark.slow
@needs_net
def test_network_hypothesis_does_no_harm_on_a_blank_image(box, camera):
    s = next(iter(make_refinement_samples(box, camera, n=1, seed=11)))
    P = perturb_pose(s.pose, np.random.default_rng(1), 10.0, 5.0)
    for img in (np.zeros_like(s.bgr), np.full_like(s.bgr, 128)):
        res = g.JointRefiner.create(box, camera, network_params(1)).refine(img, P)
        assert not res.ok
        np.testing.assert_array_equal(res.pose, P)


def _scene(model, camera, pose):
    img = images.background(camera.width, camera.height, seed=3).copy()
    r = g.RaycastRenderer(model).render(pose, camera)
    img[r.mask] = r.bgr[r.mask]
    return img


@pytest.mark.slow
@needs_net
def test_search_with_the_network_finds_an_object_that_came_back_turned(box, camera):
    """The textured box is tracked, hidden for four frames, and comes back in place turned 50 deg
    about a diagonal axis: with the network's registration from the last good pose as a search
    hypothesis (three registrations, every searching update) the tracker is back on it (5 cm /
    5 deg) at the first frame it is seen again; without, not within eight frames.  While the object
    is gone, the network's hypotheses restart nothing."""
    A = g.geometry.look_at_pose([120.0, -180.0, 420.0])
    A[:3, 3] += [-80.0, 0.0, 0.0]
    axis = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    B = turned_about_center(A, box.center, Rotation.from_rotvec(np.radians(50.0) * axis).as_matrix())
    at_a, at_b = _scene(box, camera, A), _scene(box, camera, B)
    empty = images.background(camera.width, camera.height, seed=3)
    back = {}
    for on in (False, True):
        p = g.TrackerGoTrack.Params()
        if on:
            p.recovery.search = SearchParams(network_every=1, network_iterations=3, network_kwargs=dict(encoder=str(DINO)))
        tr = g.TrackerGoTrack.create(box, camera, p)
        assert tr.init(at_a, A)
        for _ in range(3):
            assert tr.update(at_a)[0]
        for _ in range(4):
            assert not tr.update(empty)[0]
        assert tr.state == "searching" and tr.stats.reacquisitions == 0
        back[on] = [ok and cm_deg_success(pose, B) for ok, pose in (tr.update(at_b) for _ in range(8 if not on else 1))]
    assert back[True] == [True]
    assert not any(back[False]), back
