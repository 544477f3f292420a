"""Generated scenes shared by several test modules (known ground truth)."""
import numpy as np

from gotrack_cv.core.geometry import look_at_pose
from gotrack_cv.core.model import ObjectModel
from gotrack_cv.core.render import RaycastRenderer
from gotrack_cv.data import images, meshes


def orange_box(camera):
    """(box mesh, the box coloured plain orange, an image of the orange box over a photo, its
    model->camera pose): a flat-coloured object whose silhouette the region cue must find."""
    box = meshes.textured_box(size=(100.0, 60.0, 40.0), texture_size=64)
    orange = ObjectModel(box.vertices, box.faces, np.tile([[0.95, 0.55, 0.1]], (len(box.vertices), 1)))
    pose = look_at_pose([160.0, -220.0, 300.0])
    pose[:3, 3] += [15.0, 10.0, 60.0]
    r = RaycastRenderer(orange).render(pose, camera)
    img = images.background(camera.width, camera.height, seed=3).copy()
    img[r.mask] = r.bgr[r.mask]
    return box, orange, img, pose
