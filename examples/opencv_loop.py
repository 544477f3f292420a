"""Embed TrackerGoTrack in an existing cv2.VideoCapture loop, next to a cv2 2D tracker.

    python examples/opencv_loop.py [VIDEO MESH CAMERA.json INIT_POSE.json [OUT.mp4]]

An OpenCV app that already runs a 2D tracker (here cv2.TrackerMIL, in every opencv-python build;
cv2.TrackerKCF_create from contrib works the same) adds 6DoF tracking with three calls:
TrackerGoTrack.create once, init(frame, pose) once, update(frame) per frame.  Both results are
drawn on the same frame: the 2D box (KCF from contrib, else MIL) in yellow, the 6DoF contour and axes in green (red when lost),
plus the 2D box implied by the 6DoF pose (thin green).  Without arguments it runs on a generated clip
and writes into $GOTRACK_CV_EXAMPLES_OUT (else a temporary folder, deleted at the end).
"""
import json
import sys
import time

import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv import viz
from gotrack_cv.core.geometry import transform_points


def box_from_pose(model, camera, pose):
    """Axis-aligned 2D box (x, y, w, h) of the model's projected bounding-box corners."""
    corners = np.array([[x, y, z] for x in model.bbox[:, 0] for y in model.bbox[:, 1] for z in model.bbox[:, 2]])
    uv = camera.project(transform_points(pose, corners))
    (x0, y0), (x1, y1) = uv.min(0), uv.max(0)
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


def main(argv):
    if len(argv) >= 4:
        video, mesh, cam, init = argv[:4]
        out = argv[4] if len(argv) > 4 else "opencv_loop.mp4"
    else:
        from _demo_inputs import make_demo_inputs
        d = make_demo_inputs()
        video, mesh, cam, init, out = d["video"], d["mesh"], d["camera"], d["init_pose"], d["folder"] + "/opencv_loop.mp4"
    model, camera = gt.ObjectModel.load(mesh), gt.Camera.from_json(cam)
    pose = np.array(json.load(open(init))["pose"])

    cap = cv2.VideoCapture(video)              # --- the app's existing loop ---
    writer = None
    make2d = getattr(cv2, "TrackerKCF_create", None) or cv2.TrackerMIL_create  # KCF: contrib; MIL: any build
    tracker2d = make2d()                       # its 2D tracker
    tracker6d = gt.TrackerGoTrack.create(model, camera)   # + 6DoF
    renderer = gt.RaycastRenderer(model)       # only for drawing
    name2d = "KCF" if "KCF" in make2d.__name__ else "MIL"
    ms2d, ms6d, i = [], [], 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if i == 0:
            tracker2d.init(frame, box_from_pose(model, camera, pose))  # or a box from cv2.selectROI / a detector
            found6d = tracker6d.init(frame, pose)
            pose, found2d, box = tracker6d.pose, True, box_from_pose(model, camera, pose)
        else:
            t0 = time.perf_counter()
            found2d, box = tracker2d.update(frame)
            t1 = time.perf_counter()
            found6d, pose = tracker6d.update(frame)
            t2 = time.perf_counter()
            ms2d.append(1e3 * (t1 - t0))
            ms6d.append(1e3 * (t2 - t1))
        vis = viz.draw_pose(frame, renderer, camera, pose, color=(0, 255, 0) if found6d else (0, 0, 255))
        x, y, w, h = box_from_pose(model, camera, pose)
        cv2.rectangle(vis, (x, y), (x + w, y + h), (0, 160, 0), 1)
        if found2d:
            x, y, w, h = (int(v) for v in box)
            cv2.rectangle(vis, (x, y), (x + w, y + h), (0, 255, 255), 2)
        vis = viz.draw_status(vis, [f"{name2d} 2D: {'ok' if found2d else 'lost'}",
                                    f"GoTrack 6D: {'ok' if found6d else 'lost'} q={tracker6d.score:.2f}"], found6d)
        if writer is None:
            writer = cv2.VideoWriter(out, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (vis.shape[1], vis.shape[0]))
        writer.write(vis)                      # (an interactive app would cv2.imshow(...) here)
        i += 1
    cap.release()
    if writer is not None:
        writer.release()
    print(f"{i} frames -> {out}")
    print(f"{name2d} 2D tracker: {np.mean(ms2d):.1f} ms/frame; GoTrack 6DoF: {np.mean(ms6d):.1f} ms/frame, "
          f"registrations on {100 * tracker6d.stats.registration_share:.0f} % of frames")


if __name__ == "__main__":
    main(sys.argv[1:])
