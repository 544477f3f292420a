"""Embed TrackerGoTrack in an existing cv2.VideoCapture loop, next to a cv2 2D tracker.

    python examples/opencv_loop.py [VIDEO MESH CAMERA.json INIT_POSE.json [OUT.mp4]]

An OpenCV app that already runs a 2D tracker (here cv2.TrackerKCF from contrib, else cv2.TrackerMIL,
in every opencv-python build) adds 6DoF tracking with three calls: TrackerGoTrack.create once,
init(frame, pose) once, update(frame) per frame.  Both results are drawn on the same frame: the 2D
tracker's box in yellow, the 6DoF contour and axes in green (red when lost), and the 6DoF tracker's
own 2D box (tracker.box, thin green).  The 2D tracker starts from gt.box_from_pose at the initial pose
(or from cv2.selectROI / a detector in a real app).  INIT_POSE.json: any form of gotrack_cv.load_pose.
Without arguments it runs on a generated clip and writes into $GOTRACK_CV_EXAMPLES_OUT (else a
temporary folder, deleted at the end).
"""
import time

import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv import viz
from _demo_inputs import fail, make_demo_inputs, parse_inputs


def main():
    args = parse_inputs(__doc__, ["VIDEO", "MESH", "CAMERA.json", "INIT_POSE.json"], "opencv_loop.mp4")
    if args.generated:
        d = make_demo_inputs()
        args.video, args.mesh, args.camera, args.init_pose = d["video"], d["mesh"], d["camera"], d["init_pose"]
        args.out = d["folder"] + "/opencv_loop.mp4"
    try:
        model, camera, pose = gt.load_mesh(args.mesh), gt.load_camera(args.camera), gt.load_pose(args.init_pose)
        tracker6d = gt.TrackerGoTrack.create(model, camera)   # + 6DoF
    except (gt.GoTrackError, OSError) as exc:
        fail(args, exc)

    cap = cv2.VideoCapture(args.video)         # --- the app's existing loop ---
    writer = None
    make2d = getattr(cv2, "TrackerKCF_create", None) or cv2.TrackerMIL_create  # KCF: contrib; MIL: any build
    tracker2d = make2d()                       # its 2D tracker
    name2d = "KCF" if "KCF" in make2d.__name__ else "MIL"
    ms2d, ms6d, i = [], [], 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if i == 0:
            try:
                found6d = tracker6d.init(frame, pose)
            except gt.GoTrackError as exc:     # e.g. a frame that does not match the camera's size
                fail(args, exc)
            box = gt.box_from_pose(model, camera, pose)  # or a box from cv2.selectROI / a detector
            tracker2d.init(frame, box)
            pose, found2d = tracker6d.pose, True
        else:
            t0 = time.perf_counter()
            found2d, box = tracker2d.update(frame)
            t1 = time.perf_counter()
            found6d, pose = tracker6d.update(frame)
            t2 = time.perf_counter()
            ms2d.append(1e3 * (t1 - t0))
            ms6d.append(1e3 * (t2 - t1))
        vis = viz.draw_pose(frame, model, camera, pose, color=(0, 255, 0) if found6d else (0, 0, 255))
        if tracker6d.box is not None:
            x, y, w, h = tracker6d.box
            cv2.rectangle(vis, (x, y), (x + w - 1, y + h - 1), (0, 160, 0), 1)
        if found2d:
            x, y, w, h = (int(v) for v in box)
            cv2.rectangle(vis, (x, y), (x + w - 1, y + h - 1), (0, 255, 255), 2)
        vis = viz.draw_status(vis, [f"{name2d} 2D: {'ok' if found2d else 'lost'}",
                                    f"GoTrack 6D: {'ok' if found6d else 'lost'} q={tracker6d.score:.2f}"], found6d)
        if writer is None:
            writer = cv2.VideoWriter(args.out, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (vis.shape[1], vis.shape[0]))
        writer.write(vis)                      # (an interactive app would cv2.imshow(...) here)
        i += 1
    cap.release()
    if writer is None:
        fail(args, f"{args.video}: no frame could be read")
    writer.release()
    st = tracker6d.stats
    print(f"{i} frames -> {args.out}")
    print(f"{name2d} 2D tracker: {np.mean(ms2d or [0]):.1f} ms/frame; GoTrack 6DoF: {np.mean(ms6d or [0]):.1f} "
          f"ms/frame, {st.registrations} model-to-frame registrations in {st.frames} updates")


if __name__ == "__main__":
    main()
