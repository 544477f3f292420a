"""Refine a coarse pose of an object in a single image.

    python examples/refine_image.py [IMAGE MESH CAMERA.json POSE.json [OUT.png]]

POSE.json: the coarse pose, in any form gotrack_cv.load_pose reads (4x4, R/t, BOP cam_R_m2c/cam_t_m2c,
rvec/tvec), model->camera in the mesh's units.  Without arguments it renders the textured box over a
real photo, perturbs the true pose by 10 deg / 10 mm and refines that, writing into
$GOTRACK_CV_EXAMPLES_OUT (else a temporary folder, deleted at the end).
"""
import cv2
import numpy as np

import gotrack_cv as gt
from gotrack_cv import viz
from gotrack_cv.data import meshes, synthetic
from gotrack_cv.core.geometry import perturb_pose, rotation_error_deg, translation_error
from _demo_inputs import fail, output_folder, parse_inputs

args = parse_inputs(__doc__, ["IMAGE", "MESH", "CAMERA.json", "POSE.json"], "refined.png")
gt_pose = None
if args.generated:
    model, camera = meshes.textured_box(), synthetic.rbot_camera()
    sample = next(synthetic.make_refinement_samples(model, camera, n=1, seed=3))
    image, gt_pose = sample.bgr, sample.pose
    pose0 = perturb_pose(gt_pose, np.random.default_rng(0), rot_deg=10.0, trans=10.0)
    args.out = output_folder() + "/refined.png"
else:
    try:
        image = cv2.imread(args.image)
        if image is None:
            raise gt.InputFileError(f"{args.image}: not found or not an image")
        model, camera, pose0 = gt.load_mesh(args.mesh), gt.load_camera(args.camera), gt.load_pose(args.pose)
    except (gt.GoTrackError, OSError) as exc:
        fail(args, exc)

refiner = gt.JointRefiner.create(model, camera, gt.JointRefiner.Params(matcher="flow"))
try:
    res = refiner.refine(image, pose0)        # -> RefineResult(pose, score, ok, timings, ...)
except gt.GoTrackError as exc:                # e.g. an image that does not match the camera's size
    fail(args, exc)
print(f"ok={res.ok} quality q={res.score:.3f} inliers {res.n_inliers}/{res.n_matches} "
      f"iterations {res.iterations} in {res.timings['total']:.0f} ms")
if gt_pose is not None:
    for name, P in (("coarse ", pose0), ("refined", res.pose)):
        print(f"{name} pose: rotation error {rotation_error_deg(P, gt_pose):5.2f} deg, "
              f"translation error {translation_error(P, gt_pose):5.2f} mm")
print("refined pose (4x4 model->camera, mesh units):\n" + np.array2string(res.pose, precision=4, suppress_small=True))

vis = viz.draw_pose(image, model, camera, pose0, color=(0, 0, 255), axes=False, thickness=1)  # coarse: red
vis = viz.draw_pose(vis, model, camera, res.pose, color=(0, 255, 0))                         # refined: green
cv2.imwrite(args.out, viz.draw_status(vis, [f"red: coarse, green: refined (q={res.score:.2f})"], res.ok))
print(f"wrote {args.out}")
