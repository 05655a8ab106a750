"""Hand-built BOP folders for the eval/bop tests: a box and a plane, one scene, depth on request."""
import json
import pathlib

import cv2
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from eval.bop.results_io import Estimate
from generators.object_models import model_diameter, write_ply
from synthesis.dataset import camera_matrix_for
from synthesis.rasteriser import render_depth

BOX = np.array([[x, y, z] for x in (-30.0, 30.0) for y in (-20.0, 20.0) for z in (-10.0, 10.0)])
PLANE = np.array([[x, y, 0.0] for x in (-40.0, 40.0) for y in (-40.0, 40.0)])
CAMERA = (500.0, 500.0, 160.0, 120.0)
WIDTH, HEIGHT = 320, 240
TURN_Z_180 = Rotation.from_euler("z", 180, degrees=True).as_matrix()


def outward_faces(points):
    """Triangles of the convex hull, wound counter-clockwise seen from outside."""
    hull = ConvexHull(points)
    faces = hull.simplices.copy()
    centre = points.mean(axis=0)
    corners = points[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    inward = np.einsum("fk,fk->f", normals, corners[:, 0] - centre) < 0
    faces[inward] = faces[inward][:, ::-1]
    return faces


def write_dataset(root, objects, images, width=WIDTH, height=HEIGHT, camera=CAMERA, depth=False, targets=None):
    """A one-scene BOP test split.

    Args:
        objects: {obj_id: (points, faces or None, extra models_info keys)}.
        images: {im_id: [(obj_id, R, t, visib_fract), ...]}.
        depth: render depth/ images of the ground truth with the project's rasteriser.
        targets: list of target dicts written as test_targets_bop19.json.
    """
    root = pathlib.Path(root)
    (root / "models").mkdir(parents=True)
    info = {}
    for obj_id, (points, faces, extra) in objects.items():
        write_ply(root / "models" / f"obj_{obj_id:06d}.ply", points, faces)
        minimum, size = points.min(0), points.max(0) - points.min(0)
        info[str(obj_id)] = {"diameter": model_diameter(points), "min_x": minimum[0], "min_y": minimum[1],
                             "min_z": minimum[2], "size_x": size[0], "size_y": size[1], "size_z": size[2], **extra}  # fmt: skip
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    fx, fy, cx, cy = camera
    camera_file = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": width, "height": height, "depth_scale": 1.0}
    (root / "camera.json").write_text(json.dumps(camera_file))
    scene = root / "test" / "000000"
    scene.mkdir(parents=True)
    matrix = camera_matrix_for(width, height, camera)
    gt, cameras, gt_info = {}, {}, {}
    for im_id, instances in images.items():
        gt[str(im_id)] = [{"cam_R_m2c": np.asarray(R).reshape(-1).tolist(), "cam_t_m2c": list(t), "obj_id": o}
                          for o, R, t, _ in instances]  # fmt: skip
        cameras[str(im_id)] = {"cam_K": matrix.reshape(-1).tolist(), "depth_scale": 1.0}
        gt_info[str(im_id)] = [{"visib_fract": v} for *_, v in instances]
        if depth:
            (scene / "depth").mkdir(exist_ok=True)
            renders = [render_depth(objects[o][0], objects[o][1], R, t, matrix, width, height)
                       for o, R, t, _ in instances]  # fmt: skip
            stacked = np.where(np.stack(renders) > 0, np.stack(renders), np.inf).min(axis=0)
            image = np.where(np.isfinite(stacked), np.rint(stacked), 0).astype(np.uint16)
            cv2.imwrite(str(scene / "depth" / f"{im_id:06d}.png"), image)
    for name, content in (("scene_gt", gt), ("scene_camera", cameras), ("scene_gt_info", gt_info)):
        (scene / f"{name}.json").write_text(json.dumps(content))
    if targets is not None:
        (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return root


def estimate(im_id, obj_id, rotation, translation, score=1.0, time=0.25):
    """One results row of scene 0."""
    return Estimate(0, im_id, obj_id, score, np.asarray(rotation, float), np.asarray(translation, float), time)


def four_by_four(rotation):
    """A rotation as the flattened 4x4 matrix of ``symmetries_discrete``."""
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    return matrix.reshape(-1).tolist()


BOX_MODEL = {1: (BOX, outward_faces(BOX), {})}
BOX_POSE = (Rotation.from_euler("xyz", [20, -30, 40], degrees=True).as_matrix(), (10.0, -5.0, 600.0))
