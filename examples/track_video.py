"""Track an object through a video file and write an overlay video.

    python examples/track_video.py [VIDEO MESH CAMERA.json INIT_POSE.json [OUT.mp4]]

INIT_POSE.json: the object's pose in the first frame, in any form gotrack_cv.load_pose reads (4x4,
R/t, BOP cam_R_m2c/cam_t_m2c, rvec/tvec).  Without arguments it tracks a generated clip (see
_demo_inputs.py) and writes into $GOTRACK_CV_EXAMPLES_OUT (else a temporary folder, deleted at the end).
"""
import cv2

import gotrack_cv as gt
from gotrack_cv import viz
from _demo_inputs import fail, make_demo_inputs, parse_inputs

args = parse_inputs(__doc__, ["VIDEO", "MESH", "CAMERA.json", "INIT_POSE.json"], "tracked.mp4")
if args.generated:
    d = make_demo_inputs()
    args.video, args.mesh, args.camera, args.init_pose = d["video"], d["mesh"], d["camera"], d["init_pose"]
    args.out = d["folder"] + "/tracked.mp4"
try:
    model, camera, pose = gt.load_mesh(args.mesh), gt.load_camera(args.camera), gt.load_pose(args.init_pose)
    cap = cv2.VideoCapture(args.video)
    ok, frame = cap.read()
    if not ok:
        raise gt.InputFileError(f"{args.video}: no frame could be read")
    tracker = gt.TrackerGoTrack.create(model, camera)
    found, pose = tracker.init(frame, pose), tracker.pose
except (gt.GoTrackError, OSError) as exc:
    fail(args, exc)
writer = cv2.VideoWriter(args.out, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, camera.size)
while ok:
    overlay = viz.draw_pose(frame, model, camera, pose, color=(0, 255, 0) if found else (0, 0, 255))
    writer.write(viz.draw_status(overlay, f"score {tracker.score:.2f}", found))
    ok, frame = cap.read()
    if ok:
        found, pose = tracker.update(frame)  # (ok, 4x4 pose); never raises for a lost object
writer.release()
st = tracker.stats
print(f"wrote {args.out}: {st.frames + 1} frames, {st.mean_ms:.1f} ms per update, "
      f"{st.frames - st.lost_frames} of {st.frames} updates ok, {st.registrations} registrations")
