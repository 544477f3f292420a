import json

import cv2
import numpy as np
import pytest

from gotrack_cv.core.camera import Camera
from gotrack_cv.data.bop import (BopSceneWriter, read_camera_json, read_models_info, read_results_csv,
                                 read_scene, write_models_info, write_results_csv, write_scene)
from gotrack_cv.core.errors import InvalidInputError, ModelFileError
from gotrack_cv.core.geometry import pose_from_rt, random_rotation

W, H = 64, 48
CAM = Camera(np.array([[80.0, 0, 31.5], [0, 82.0, 23.5], [0, 0, 1]]), W, H)


def pose(rng):
    return pose_from_rt(random_rotation(rng, 180), rng.uniform(-100, 100, 3) + [0, 0, 800])


def frames(rng, n=3):
    for im_id in range(0, 2 * n, 2):  # non-contiguous ids
        yield {"im_id": im_id, "image": rng.integers(0, 256, (H, W, 3), dtype=np.uint8), "camera": CAM,
               "objects": [(1, pose(rng)), (5, pose(rng))],
               "gt_info": [{"visib_fract": 0.5, "bbox_obj": np.array([1, 2, 3, 4])},
                           {"visib_fract": np.float64(1.0), "bbox_obj": [0, 0, 10, 10]}],
               "depth": rng.uniform(300, 1500, (H, W)), "depth_scale": 0.1}


def test_scene_round_trip(tmp_path):
    written = list(frames(np.random.default_rng(0)))
    write_scene(tmp_path / "000001", iter(written))
    sc = read_scene(tmp_path / "000001")
    assert sc.im_ids == [0, 2, 4]
    for f in written:
        cam = sc.camera(f["im_id"])
        assert np.allclose(cam.K, CAM.K, atol=0) and (cam.width, cam.height) == (W, H)
        gt = sc.gt(f["im_id"])
        assert [o for o, _ in gt] == [1, 5]
        for (_, T), (_, T0) in zip(gt, f["objects"]):
            assert np.abs(T - T0).max() < 1e-6
        assert sc.gt_info(f["im_id"])[0] == {"visib_fract": 0.5, "bbox_obj": [1, 2, 3, 4]}
        assert np.array_equal(sc.image(f["im_id"]), f["image"])
        assert sc.rgb_path(f["im_id"]).name == f"{f['im_id']:06d}.png"
        assert np.abs(sc.depth(f["im_id"]) - f["depth"]).max() <= 0.05 + 1e-4  # half a 0.1 mm step


def test_writer_streams_and_context_manager(tmp_path):
    rng = np.random.default_rng(1)
    with BopSceneWriter(tmp_path) as w:
        w.add_frame(7, np.zeros((H, W), np.uint8), CAM, [(3, pose(rng))])
        assert (tmp_path / "rgb" / "000007.png").is_file()  # image written before close()
        assert not (tmp_path / "scene_gt.json").exists()
        with pytest.raises(InvalidInputError, match="im_id"):
            w.add_frame(7, np.zeros((H, W), np.uint8), CAM)
        with pytest.raises(InvalidInputError, match="image"):
            w.add_frame(8, np.zeros((H + 1, W), np.uint8), CAM)
        with pytest.raises(InvalidInputError, match=r"objects\[0\] pose"):
            w.add_frame(9, np.zeros((H, W), np.uint8), CAM, [(3, np.eye(3))])
        with pytest.raises(InvalidInputError, match="gt_info"):
            w.add_frame(10, np.zeros((H, W), np.uint8), CAM, [(3, np.eye(4))], gt_info=[])
        with pytest.raises(InvalidInputError, match="depth"):
            w.add_frame(11, np.zeros((H, W), np.uint8), CAM, depth=np.zeros((2, 2)))
    sc = read_scene(tmp_path)
    assert sc.im_ids == [7]
    assert sc.image(7).shape == (H, W, 3)
    assert not (tmp_path / "scene_gt_info.json").exists()
    with pytest.raises(FileNotFoundError, match="scene_gt_info.json"):
        sc.gt_info(7)
    with pytest.raises(InvalidInputError, match="im_id"):
        sc.gt(99)


def test_real_bop_layout(tmp_path):
    """scene_camera.json without width/height, a gray jpg, R slightly off SO(3)."""
    (tmp_path / "gray").mkdir()
    cv2.imwrite(str(tmp_path / "gray" / "000003.jpg"), np.full((H, W), 128, np.uint8))
    R = np.eye(3) + 1e-3 * np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    (tmp_path / "scene_camera.json").write_text(json.dumps(
        {"3": {"cam_K": CAM.K.reshape(-1).tolist(), "depth_scale": 1.0}}))
    (tmp_path / "scene_gt.json").write_text(json.dumps(
        {"3": [{"cam_R_m2c": R.reshape(-1).tolist(), "cam_t_m2c": [1, 2, 3], "obj_id": 2}]}))
    sc = read_scene(tmp_path)
    assert (sc.camera(3).width, sc.camera(3).height) == (W, H)
    (obj, T), = sc.gt(3)
    assert obj == 2 and np.allclose(T[:3, 3], [1, 2, 3])
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12) and np.abs(T[:3, :3] - R).max() < 1e-3
    assert sc.image(3).shape == (H, W, 3)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        read_scene(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="scene_camera.json"):
        read_scene(tmp_path)
    (tmp_path / "scene_camera.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="scene_camera.json"):
        read_scene(tmp_path)
    (tmp_path / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": CAM.K.reshape(-1).tolist(),
                                                                  "width": W, "height": H}}))
    sc = read_scene(tmp_path)
    with pytest.raises(FileNotFoundError, match="scene_gt.json"):
        sc.gt(0)
    with pytest.raises(FileNotFoundError, match="000000"):
        sc.image(0)
    with pytest.raises(FileNotFoundError, match="models_info.json"):
        read_models_info(tmp_path / "models_info.json")
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 1.0}))
    with pytest.raises(ModelFileError, match="camera.json"):
        read_camera_json(tmp_path / "camera.json")


def test_camera_json(tmp_path):
    p = tmp_path / "camera.json"
    p.write_text(json.dumps({"cx": 325.26, "cy": 242.05, "depth_scale": 0.1, "fx": 572.4, "fy": 573.57,
                             "height": 480, "width": 640}))
    cam = read_camera_json(p)
    assert np.allclose(cam.K, [[572.4, 0, 325.26], [0, 573.57, 242.05], [0, 0, 1]])
    assert (cam.width, cam.height) == (640, 480)


def test_models_info_round_trip(tmp_path):
    info = {1: {"diameter": 102.1, "min_x": -37.9, "size_x": 75.9,
                "symmetries_discrete": [np.eye(4).reshape(-1)]},
            7: {"diameter": 50.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}
    write_models_info(tmp_path / "models_info.json", info)
    back = read_models_info(tmp_path / "models_info.json")
    assert sorted(back) == [1, 7]
    assert back[1]["diameter"] == 102.1 and back[1]["symmetries_discrete"] == [np.eye(4).reshape(-1).tolist()]
    assert back[7]["symmetries_continuous"] == info[7]["symmetries_continuous"]


def test_results_csv_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    T = pose(rng)
    rows = [{"scene_id": 48, "im_id": 1, "obj_id": 2, "score": 0.9, "pose": T, "time": 0.25},
            {"scene_id": 48, "im_id": 1, "obj_id": 5, "score": 0.5, "R": T[:3, :3], "t": T[:3, 3], "time": 0.25},
            {"scene_id": 49, "im_id": 0, "obj_id": 5, "score": 1.0, "pose": T}]
    p = tmp_path / "res.csv"
    write_results_csv(p, rows)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = read_results_csv(p)
    assert [(r["scene_id"], r["im_id"], r["obj_id"], r["score"], r["time"]) for r in back] == [
        (48, 1, 2, 0.9, 0.25), (48, 1, 5, 0.5, 0.25), (49, 0, 5, 1.0, -1.0)]
    for r in back:
        assert np.abs(r["R"] - T[:3, :3]).max() < 1e-12 and np.abs(r["t"] - T[:3, 3]).max() < 1e-12


def test_results_csv_errors(tmp_path):
    T = np.eye(4)
    base = {"scene_id": 1, "im_id": 1, "obj_id": 1, "score": 1.0, "pose": T}
    with pytest.raises(InvalidInputError, match="time"):
        write_results_csv(tmp_path / "a.csv", [dict(base, time=1.0), dict(base, time=2.0)])
    with pytest.raises(InvalidInputError, match=r"rows\[0\].*score"):
        write_results_csv(tmp_path / "a.csv", [{k: v for k, v in base.items() if k != "score"}])
    with pytest.raises(InvalidInputError, match=r"rows\[0\] t"):
        write_results_csv(tmp_path / "a.csv", [dict({k: v for k, v in base.items() if k != "pose"},
                                                    R=np.eye(3), t=[1, 2])])
    (tmp_path / "b.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,1,1,0.5,1 0 0,0 0 0,-1\n")
    with pytest.raises(ModelFileError, match="b.csv: line 2"):
        read_results_csv(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("a,b\n")
    with pytest.raises(ModelFileError, match="header"):
        read_results_csv(tmp_path / "c.csv")


def test_synthetic_sequence_round_trips_through_bop(tmp_path):
    import gotrack_cv as g
    from gotrack_cv.data import bop, meshes, synthetic

    model = meshes.textured_box()
    cam = synthetic.rbot_camera().scaled(0.5)
    frames = list(synthetic.make_sequence(model, cam, n_frames=3, seed=2, variant="occlusion"))
    scene_dir = synthetic.write_bop(frames, tmp_path, model, cam, obj_id=5)
    scene = bop.read_scene(scene_dir)
    assert scene.im_ids == [0, 1, 2]
    for f in frames:
        (obj_id, pose), = scene.gt(f.index)
        assert obj_id == 5 and np.allclose(pose, f.pose, atol=1e-6)
        np.testing.assert_array_equal(scene.image(f.index), f.bgr)
        assert scene.gt_info(f.index)[0]["visib_fract"] == pytest.approx(f.visib_fract)
    np.testing.assert_allclose(scene.camera(0).K, cam.K)
    info = bop.read_models_info(tmp_path / "models" / "models_info.json")
    assert info[5]["diameter"] == pytest.approx(model.diameter)
    loaded = g.ObjectModel.load(tmp_path / "models" / "obj_000005.obj")
    assert loaded.diameter == pytest.approx(model.diameter, rel=1e-6)
