"""Track an object through a video file and write an overlay video.

    python examples/track_video.py [VIDEO MESH CAMERA.json INIT_POSE.json [OUT.mp4]]

Without arguments it tracks a generated clip (see _demo_inputs.py) and writes into
$GOTRACK_CV_EXAMPLES_OUT (else a temporary folder, deleted at the end).  INIT_POSE.json holds
{"pose": 4x4 model->camera} in the mesh's units (the CLI also accepts R/t and rvec/tvec).
"""
import json
import sys

import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv import viz

if len(sys.argv) >= 5:
    video, mesh, cam, init, out = *sys.argv[1:5], (sys.argv[5] if len(sys.argv) > 5 else "tracked.mp4")
else:
    from _demo_inputs import make_demo_inputs
    d = make_demo_inputs()
    video, mesh, cam, init, out = d["video"], d["mesh"], d["camera"], d["init_pose"], d["folder"] + "/tracked.mp4"

model, camera = gt.ObjectModel.load(mesh), gt.Camera.from_json(cam)
pose = np.array(json.load(open(init))["pose"])
tracker = gt.TrackerGoTrack.create(model, camera)
renderer = gt.RaycastRenderer(model)
cap = cv2.VideoCapture(video)
writer = cv2.VideoWriter(out, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, camera.size)
ok, frame = cap.read()
found, pose = tracker.init(frame, pose), tracker.pose
while ok:
    overlay = viz.draw_pose(frame, renderer, camera, pose, color=(0, 255, 0) if found else (0, 0, 255))
    writer.write(viz.draw_status(overlay, f"score {tracker.score:.2f}", found))
    ok, frame = cap.read()
    if ok:
        found, pose = tracker.update(frame)  # (ok, 4x4 pose); never raises for a lost object
writer.release()
print(f"wrote {out}; {tracker.stats.as_dict()}")
