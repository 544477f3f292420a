"""Names agree across the library: the tracker's default flow is listed and accepted everywhere."""
import cv2
import numpy as np
import pytest

import gotrack_cv as gt
from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.tracking.track import tracker_flows


def test_the_trackers_default_flow_is_listed():
    default = gt.TrackerGoTrack.Params().points.flow
    assert default == "lk" and default in gt.available_flows() and tracker_flows() == gt.available_flows()


def test_unknown_flow_error_lists_lk(box, camera):
    with pytest.raises(InvalidInputError, match="'lk'"):
        gt.create_flow("nosuch")
    with pytest.raises(InvalidInputError, match="'lk'"):
        gt.TrackerGoTrack.create(box, camera, gt.TrackerGoTrack.Params(points=gt.TrackerGoTrack.PointParams(flow="nosuch")))


def test_lk_as_a_dense_backend_measures_a_known_shift():
    img = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, (160, 160)).astype(np.uint8), (5, 5), 1.5)
    moved = np.roll(img, (2, 3), (0, 1))  # content moves 3 px right, 2 px down
    flow = gt.create_flow("lk").calc(img, moved)
    assert flow.shape == (160, 160, 2) and flow.dtype == np.float32
    assert np.allclose(np.median(flow[20:-20, 20:-20].reshape(-1, 2), 0), (3.0, 2.0), atol=0.1)


def test_parse_pose_names_the_problem_once(tmp_path):
    with pytest.raises(gt.InputFileError) as e:
        gt.parse_pose([1, 2, 3])
    assert str(e.value).startswith("pose: expected shape") and "pose: pose" not in str(e.value)
    p = tmp_path / "p.json"
    p.write_text("[1, 2, 3]")
    with pytest.raises(gt.InputFileError) as e:
        gt.load_pose(p)
    assert str(e.value).startswith(f"{p}: expected shape")


def test_the_refiners_old_names_still_work_for_a_release_with_a_warning():
    """gt.Refiner (the joint fit) is now gt.JointRefiner, gt.RegistrationRefiner (the paper's render ->
    match -> PnP loop) gt.GoTrackRefiner; old code keeps running, told once where the name went."""
    from gotrack_cv.pose.refine import Refiner
    from gotrack_cv.pose.register import RegistrationRefiner

    for old, new in (("Refiner", gt.JointRefiner), ("RegistrationRefiner", gt.GoTrackRefiner)):
        with pytest.warns(DeprecationWarning, match=f"gotrack_cv.{old} is now gotrack_cv.{new.__name__}"):
            assert getattr(gt, old) is new
        assert old not in gt.__all__ and new.__name__ in gt.__all__
    assert Refiner is gt.JointRefiner and RegistrationRefiner is gt.GoTrackRefiner
    assert isinstance(gt.JointRefiner.Params(), Refiner.Params)  # old settings objects are the new ones
    with pytest.raises(AttributeError, match="no attribute 'Refinr'"):
        gt.Refinr
