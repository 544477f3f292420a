import cv2
import numpy as np
import pytest

from gotrack_cv.core.errors import InvalidInputError
from gotrack_cv.core.geometry import pose_from_rt
from gotrack_cv.core.metrics import (MSPD_THRESHOLDS, MSSD_THRESHOLDS, add, adds, auc, average_recall,
                                cm_deg_success, mspd, mspd_recall, mssd, mssd_recall,
                                symmetries_from_models_info)

K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
T_GT = pose_from_rt(np.eye(3), [0, 0, 1000.0])


def rot(axis, deg):
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def ring(n=360, r=50.0):
    """Points on a circle about the z axis: symmetric under any rotation about z."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], 1)


CUBE = np.array([[x, y, z] for x in (-10, 10) for y in (-10, 10) for z in (-10, 10)], float)


def test_add_pure_translation_is_exact():
    T = T_GT.copy()
    T[:3, 3] += [3.0, 0, 0]
    assert add(T, T_GT, CUBE) == pytest.approx(3.0, abs=1e-12)
    assert adds(T, T_GT, CUBE) == pytest.approx(3.0, abs=1e-12)
    assert add(T_GT, T_GT, CUBE) == 0.0


def test_adds_symmetric_object_rotated_about_axis():
    T = T_GT @ pose_from_rt(rot([0, 0, 1], 90.5), [0, 0, 0])  # not a multiple of the 1 deg sampling
    assert adds(T, T_GT, ring()) < 0.5
    assert add(T, T_GT, ring()) == pytest.approx(2 * 50 * np.sin(np.radians(90.5) / 2))


def test_auc_edges_and_hand_values():
    assert auc(np.zeros(7), 100) == 100.0
    assert auc([101, 150, np.inf, np.nan], 100) == 0.0
    assert auc([0, 25, 50, 75], 100) == pytest.approx(62.5)  # mean(1, .75, .5, .25)
    assert auc([50, np.inf, np.nan, 200], 100) == pytest.approx(12.5)
    # uniform errors on [0, max]: accuracy(t) = t / max, area = 1/2
    e = np.linspace(0, 100, 100001)
    assert auc(e, 100) == pytest.approx(50.0, abs=1e-3)
    assert auc(e, 100, n_steps=1000) == pytest.approx(50.0, abs=0.1)
    # grid integration converges to the exact one
    assert auc([10, 30, 90], 100, n_steps=100000) == pytest.approx(auc([10, 30, 90], 100), abs=1e-2)


def test_auc_bad_inputs():
    with pytest.raises(InvalidInputError, match="errors"):
        auc([], 100)
    with pytest.raises(InvalidInputError, match="max_threshold"):
        auc([1.0], 0)
    with pytest.raises(InvalidInputError, match="n_steps"):
        auc([1.0], 100, n_steps=0)


def test_cm_deg_edges():
    T = T_GT.copy()
    T[:3, 3] += [49.9, 0, 0]
    assert cm_deg_success(T, T_GT)
    T[:3, 3] = T_GT[:3, 3] + [50.0, 0, 0]
    assert not cm_deg_success(T, T_GT)  # strictly less than 5 cm
    assert cm_deg_success(pose_from_rt(rot([1, 2, 3], 4.9), [0, 0, 1000]), T_GT)
    assert not cm_deg_success(pose_from_rt(rot([1, 2, 3], 5.1), [0, 0, 1000]), T_GT)
    # metres: 4 cm = 0.04 m
    Tm = pose_from_rt(np.eye(3), [0.04, 0, 1.0])
    assert cm_deg_success(Tm, pose_from_rt(np.eye(3), [0, 0, 1.0]), units_per_cm=0.01)


def test_mssd_discrete_symmetry_picks_min():
    S = pose_from_rt(rot([0, 0, 1], 180), [0, 0, 0])
    T = T_GT @ S  # the object flipped by its own symmetry
    assert mssd(T, T_GT, CUBE) == pytest.approx(2 * np.sqrt(200))  # max distance: corners swap
    assert mssd(T, T_GT, CUBE, symmetries=[np.eye(4), S]) == pytest.approx(0.0, abs=1e-9)
    T2 = T.copy()
    T2[:3, 3] += [0, 2.0, 0]
    assert mssd(T2, T_GT, CUBE, symmetries=[np.eye(4), S]) == pytest.approx(2.0)


def test_mspd_known_translation():
    T = T_GT.copy()
    T[:3, 3] += [2.0, 0, 0]  # 2 mm at z = 1000 mm with f = 500 px -> 1 px
    assert mspd(T, T_GT, CUBE, K) == pytest.approx(500 * 2 / 990)  # max at the nearest face, z = 990
    pts = np.array([[0.0, 0, 0]])
    assert mspd(T, T_GT, pts, K) == pytest.approx(1.0)


def test_bop_recalls():
    assert np.allclose(MSSD_THRESHOLDS, np.arange(1, 11) * 0.05)
    assert np.allclose(MSPD_THRESHOLDS, np.arange(1, 11) * 5)
    # errors 0.12 * diameter: below thresholds 0.15..0.5 -> 8 of 10
    assert mssd_recall([12.0], 100.0) == pytest.approx(0.8)
    assert mssd_recall([12.0, np.inf], [100.0, 100.0]) == pytest.approx(0.4)
    assert mspd_recall([12.0], 640) == pytest.approx(0.8)
    assert mspd_recall([12.0], 1280) == pytest.approx(0.9)  # thresholds 10..100
    assert mspd_recall([5.0]) == pytest.approx(0.9)  # strict: 5 is not < 5
    assert average_recall([1, 2, 3, 4], [2.5]) == pytest.approx(0.5)
    with pytest.raises(InvalidInputError, match="diameter"):
        mssd_recall([1.0], 0)
    with pytest.raises(InvalidInputError, match="thresholds"):
        average_recall([1, 2, 3], np.ones((2, 2)))


def test_symmetries_from_models_info():
    flip = pose_from_rt(rot([0, 0, 1], 180), [0, 0, 0])
    syms = symmetries_from_models_info({"symmetries_discrete": [flip.reshape(-1).tolist()]})
    assert syms.shape == (2, 4, 4) and np.allclose(syms[0], np.eye(4)) and np.allclose(syms[1], flip)
    assert np.allclose(symmetries_from_models_info({}), np.eye(4)[None])
    cont = symmetries_from_models_info({"symmetries_continuous": [{"axis": [0, 0, 2], "offset": [5, 0, 0]}]},
                                       n_continuous=4)
    assert cont.shape == (4, 4, 4) and np.allclose(cont[0], np.eye(4))
    assert np.allclose(cont[2][:3, :3], flip[:3, :3])
    assert np.allclose(cont[2] @ [5, 0, 7, 1], [5, 0, 7, 1])  # the axis passes through the offset
    both = symmetries_from_models_info({"symmetries_discrete": [flip.reshape(-1).tolist()],
                                        "symmetries_continuous": [{"axis": [1, 0, 0], "offset": [0, 0, 0]}]})
    assert both.shape == (72, 4, 4)
    # a ring rotated about its axis has MSSD ~0 with the discretised continuous symmetry
    T = T_GT @ pose_from_rt(rot([0, 0, 1], 30), [0, 0, 0])
    ring_syms = symmetries_from_models_info({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    assert mssd(T, T_GT, ring(), ring_syms) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InvalidInputError, match="symmetries_continuous"):
        symmetries_from_models_info({"symmetries_continuous": [{"axis": [0, 0, 0]}]})
    with pytest.raises(InvalidInputError, match="symmetries_discrete"):
        symmetries_from_models_info({"symmetries_discrete": [[1] * 16]})


@pytest.mark.parametrize("fn", [add, adds, mssd])
def test_bad_inputs_name_the_argument(fn):
    with pytest.raises(InvalidInputError, match="points"):
        fn(T_GT, T_GT, np.zeros((0, 3)))
    with pytest.raises(InvalidInputError, match="points"):
        fn(T_GT, T_GT, [[0, 0, np.nan]])
    with pytest.raises(InvalidInputError, match="points"):
        fn(T_GT, T_GT, np.zeros((4, 2)))
    with pytest.raises(InvalidInputError, match="pose_est"):
        fn(np.eye(3), T_GT, CUBE)
    with pytest.raises(InvalidInputError, match="pose_gt"):
        fn(T_GT, np.full((4, 4), np.nan), CUBE)


def test_mspd_bad_inputs():
    with pytest.raises(InvalidInputError, match="K"):
        mspd(T_GT, T_GT, CUBE, np.eye(2))
    with pytest.raises(InvalidInputError, match=r"symmetries\[1\]"):
        mspd(T_GT, T_GT, CUBE, K, symmetries=[np.eye(4), np.zeros((4, 4))])
