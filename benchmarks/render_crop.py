"""Renderer and virtual-crop timings (issue: foundation), against the raw Open3D ray cast.

    python benchmarks/render_crop.py --doc docs/BENCHMARKS.md

Reports median ms over ``--repeats`` runs of: the bare ``RaycastingScene.cast_rays`` (the floor
any ray-cast template pays), a full RGB-D template from :class:`gotrack_cv.RaycastRenderer`
(224 and 280 px crops, 50k-triangle textured mesh and a 12-triangle box), a full 640x512 frame
with ``roi=True`` and ``VirtualCrop.warp`` (warpPerspective, and remap with distortion).  Ratios
are against the bare cast in the same run.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import gotrack_cv as g
from gotrack_cv.data.meshes import textured_blob, textured_box
from gotrack_cv.data.synthetic import rbot_camera
from gotrack_cv.core.geometry import invert, look_at_pose

from common import markdown_table, publish

HEADING = "Rendering and crops (benchmarks/render_crop.py)"


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (caches, thread pools)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--doc", help=f"replace the '## {HEADING}' section of this markdown file")
    args = ap.parse_args()
    import open3d as o3d

    cam = rbot_camera()
    rows = []
    for model in (textured_blob(triangles=50000, seed=0), textured_box()):
        T = look_at_pose(model.center + np.array([0.6, -0.4, 0.7]) * model.diameter * 3.5, model.center)
        r = g.RaycastRenderer(model)
        for size in (224, 280):
            crop = g.make_crop(model, T, cam, size)
            Tc = crop.pose_to_crop(T)
            rays = np.empty((size * size, 6), np.float32)
            rays[:, :3] = invert(Tc)[:3, 3]
            rays[:, 3:] = r._ray_grid(crop.camera) @ invert(Tc)[:3, :3].T.astype(np.float32)
            base = median_ms(lambda: r.scene.cast_rays(o3d.core.Tensor.from_numpy(rays)), args.repeats)
            full = median_ms(lambda: r.render(Tc, crop.camera), args.repeats)
            rows.append([model.name, f"{len(model.faces)}", f"template {size}x{size} RGB-D", f"{full:.2f}",
                         f"{base:.2f}", f"{full / base:.2f}"])
        base = rows[-1][4]
        frame = median_ms(lambda: r.render(T, cam, roi=True), args.repeats)
        rows.append([model.name, f"{len(model.faces)}", "full 640x512 frame, roi=True", f"{frame:.2f}", base,
                     f"{frame / float(base):.2f}"])
    img = np.random.default_rng(0).integers(0, 255, (cam.height, cam.width, 3), dtype=np.uint8)
    box = textured_box()
    T = look_at_pose([300, -200, 400])
    crop = g.make_crop(box, T, cam, 224)
    dcam = g.Camera(cam.K, cam.width, cam.height, dist=[-0.2, 0.05, 0.001, 0.001, 0.0])
    dcrop = g.make_crop(box, T, dcam, 224)
    rows.append(["-", "-", "crop warp 640x512 -> 224 (warpPerspective)", f"{median_ms(lambda: crop.warp(img), args.repeats):.3f}", "-", "-"])
    rows.append(["-", "-", "crop warp with distortion (remap)", f"{median_ms(lambda: dcrop.warp(img), args.repeats):.3f}", "-", "-"])
    rows.append(["-", "-", "make_crop (camera + rotation)", f"{median_ms(lambda: g.make_crop(box, T, cam, 224), args.repeats):.3f}", "-", "-"])
    table = markdown_table(["mesh", "triangles", "operation", "median ms", "bare cast ms", "ratio"], rows)
    publish(args.doc, HEADING, ["Target (issue 2): a 224x224 RGB-D template of a 50k-triangle textured mesh in "
                                "about 10 ms or less on 2 cores."], [table])


if __name__ == "__main__":
    main()
