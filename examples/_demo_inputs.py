"""Generated inputs for the examples when none are given: a textured box (100 x 70 x 50 mm)
moving over a real photo, written as the files a user would have (video, mesh, camera, pose).

Where the examples write: the folder named by the environment variable GOTRACK_CV_EXAMPLES_OUT, else
gotrack_examples/<example> in the system's temporary folder; either is created when missing and kept,
so every file an example says it wrote is there when it ends.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import cv2

from gotrack_cv.data.synthetic import make_sequence
from gotrack_cv.data import meshes, synthetic


OUT_ENV = "GOTRACK_CV_EXAMPLES_OUT"


def parse_inputs(doc: str, inputs: list, out_default: str, argv=None) -> argparse.Namespace:
    """The example's command line: all of ``inputs`` (positional names) and an optional OUT, or none
    of them (then the example runs on generated inputs).  ``--help`` prints ``doc`` and exits; any
    other number of arguments is an error (status 2)."""
    ap = argparse.ArgumentParser(usage=f"%(prog)s [-h] [{' '.join(inputs)} [OUT]]", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Poses: any form of gotrack_cv.load_pose (4x4 list, {'pose': 4x4}, "
                                        "{'R', 't'}, BOP {'cam_R_m2c', 'cam_t_m2c'}, {'rvec', 'tvec'}), "
                                        "model->camera in the mesh's units.")
    ap.add_argument("files", nargs="*", metavar="FILE",
                    help=f"{' '.join(inputs)}, then optionally OUT (default {out_default}); none: a generated clip")
    args = ap.parse_args(argv)
    if args.files and not len(inputs) <= len(args.files) <= len(inputs) + 1:
        ap.error(f"expected {len(inputs)} inputs ({' '.join(inputs)}) and optionally OUT, or none to run on "
                 f"generated data; got {len(args.files)}: {' '.join(args.files)}")
    args.generated = not args.files
    args.out = args.files[len(inputs)] if len(args.files) > len(inputs) else out_default
    for name, value in zip(inputs, args.files):
        setattr(args, name.split(".")[0].lower(), value)
    args.parser = ap
    if args.generated:
        print("no inputs given: running on a generated clip (--help shows how to run it on your files)")
    return args


def fail(args, exc) -> None:
    """One line naming the bad input, exit status 2 (as gotrack-cv does)."""
    args.parser.exit(2, f"{os.path.basename(sys.argv[0])}: error: {' '.join(str(exc).split())}\n")


def output_folder() -> str:
    """$GOTRACK_CV_EXAMPLES_OUT, else <temporary folder>/gotrack_examples/<example name> (said on
    stdout); created when missing, kept after the example ends."""
    chosen = os.environ.get(OUT_ENV)
    if not chosen:
        name = os.path.splitext(os.path.basename(sys.argv[0]))[0] or "example"
        chosen = os.path.join(tempfile.gettempdir(), "gotrack_examples", name)
        print(f"writing into {chosen} (set {OUT_ENV}=FOLDER to choose another)")
    os.makedirs(chosen, exist_ok=True)
    return chosen


def make_demo_inputs(folder: str | None = None, n_frames: int = 30, seed: int = 0, scale: float = 0.5) -> dict:
    """Write video.mp4, box.obj (+ texture), camera.json, init_pose.json (+ gt_poses.json) into
    ``folder`` (default: :func:`output_folder`); returns their paths.  ``scale`` shrinks the RBOT camera
    (640 x 512) to keep the examples fast."""
    folder = folder or output_folder()
    model = meshes.textured_box(seed=seed)
    camera = synthetic.rbot_camera().scaled(scale)
    frames = list(make_sequence(model, camera, n_frames, seed=seed))
    p = {k: os.path.join(folder, v) for k, v in dict(video="video.mp4", mesh="box.obj", camera="camera.json",
                                                      init_pose="init_pose.json", gt="gt_poses.json").items()}
    w = cv2.VideoWriter(p["video"], cv2.VideoWriter_fourcc(*"mp4v"), 30.0, camera.size)
    for f in frames:
        w.write(f.bgr)
    w.release()
    model.save(p["mesh"])
    with open(p["camera"], "w") as f:
        json.dump(camera.to_dict(), f)
    with open(p["init_pose"], "w") as f:
        json.dump({"pose": frames[0].pose.tolist()}, f)
    with open(p["gt"], "w") as f:
        json.dump([fr.pose.tolist() for fr in frames], f)
    p["folder"] = folder
    return p
