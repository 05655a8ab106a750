"""Writers of the on-disk layouts: Linemod (with the Occlusion folder) and BOP."""

import json

import cv2
import numpy as np

from generators.object_models import write_ply
from synthesis.scenes import POSE_DECIMALS

OCCLUSION_FOLDER = "02"
BOP_SCENE_ID = 0
# BOP stores depth as uint16 PNGs, depth in mm = value * depth_scale. 0.1 mm steps (as YCB-V and
# T-LESS) keep the quantisation far below VSD's 15 mm tolerance and reach 6.5 m.
BOP_DEPTH_SCALE = 0.1


def _format_floats(values, fmt="{:.8f}"):
    return "[" + ", ".join(fmt.format(float(value)) for value in values) + "]"


def _png(image):
    """PNG bytes of an RGB or single-channel uint8 image (encoded once, written many times)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return encoded.tobytes()


def _write_bytes(path, data):
    with open(path, "wb") as file:
        file.write(data)


def _write_text(path, text):
    with open(path, "w", encoding="utf-8", newline="\n") as file:
        file.write(text)


def _camera_k_list(camera_matrix):
    return [float(value) for value in camera_matrix.reshape(-1)]


def _models_info(objects):
    info = {}
    for obj in objects:
        minimum, maximum = obj.mesh.points.min(0), obj.mesh.points.max(0)
        info[obj.object_id] = {
            "diameter": obj.diameter,
            "min_x": minimum[0], "min_y": minimum[1], "min_z": minimum[2],
            "size_x": maximum[0] - minimum[0], "size_y": maximum[1] - minimum[1], "size_z": maximum[2] - minimum[2],
        }  # fmt: skip
    return info


def _write_objects_json(models_dir, objects):
    table = {
        str(obj.object_id): {"name": obj.name, "symmetric": obj.symmetric, "mask_value": obj.mask_value}
        for obj in objects
    }
    _write_text(models_dir / "objects.json", json.dumps(table, indent=2) + "\n")


class LinemodWriter:
    """Writes the ``Linemod_preprocessed`` layout (and, with ``occlusion=True``, ``data/02``)."""

    def __init__(self, root, objects, camera_matrix, occlusion=False):
        self.root, self.objects, self.camera_matrix, self.occlusion = root, objects, camera_matrix, occlusion
        self.scenes = []
        for obj in objects:
            for sub in ("rgb", "mask", "mask_visib"):
                (self._object_dir(obj.object_id) / sub).mkdir(parents=True, exist_ok=True)
        if occlusion:
            for sub in ("rgb", "merged_masks"):
                (self._occlusion_dir() / sub).mkdir(parents=True, exist_ok=True)
            for obj in objects:
                (self._occlusion_dir() / "valid_poses" / obj.name).mkdir(parents=True, exist_ok=True)
        (root / "models").mkdir(parents=True, exist_ok=True)

    def _object_dir(self, object_id):
        return self.root / "data" / f"{object_id:02d}"

    def _occlusion_dir(self):
        return self.root / "data" / OCCLUSION_FOLDER

    def add(self, scene, result):
        name = f"{scene.image_id:04d}.png"
        rgb = _png(result.image)
        for index, object_id in enumerate(scene.object_ids):
            folder = self._object_dir(object_id)
            _write_bytes(folder / "rgb" / name, rgb)
            _write_bytes(folder / "mask" / name, _png(result.masks[index].astype(np.uint8) * 255))
            _write_bytes(folder / "mask_visib" / name, _png(result.visible_masks[index].astype(np.uint8) * 255))
        if self.occlusion:
            _write_bytes(self._occlusion_dir() / "rgb" / name, rgb)
            merged = np.zeros(result.image.shape[:2], dtype=np.uint8)
            values = {obj.object_id: obj.mask_value for obj in self.objects}
            for index, object_id in enumerate(scene.object_ids):
                merged[result.visible_masks[index]] = values[object_id]
            _write_bytes(self._occlusion_dir() / "merged_masks" / name, _png(merged))
        self.scenes.append(scene)

    def finish(self):
        for obj in self.objects:
            self._write_folder(self._object_dir(obj.object_id), only_object=obj.object_id)
        if self.occlusion:
            self._write_folder(self._occlusion_dir(), only_object=None)
            self._write_valid_poses()
        self._write_models()

    def _write_folder(self, folder, only_object):
        gt_lines, info_lines = [], []
        for scene in self.scenes:
            gt_lines.append(f"{scene.image_id}:")
            for index, object_id in enumerate(scene.object_ids):
                if only_object is not None and object_id != only_object:
                    continue
                gt_lines += [
                    f"- cam_R_m2c: {_format_floats(scene.rotations[index].reshape(-1))}",
                    f"  cam_t_m2c: {_format_floats(scene.translations[index])}",
                    f"  obj_bb: [{', '.join(str(int(v)) for v in scene.boxes[index])}]",
                    f"  obj_id: {object_id}",
                ]
            info_lines += [
                f"{scene.image_id}:",
                f"  cam_K: [{', '.join(repr(v) for v in _camera_k_list(self.camera_matrix))}]",
                "  depth_scale: 1.0",
            ]
        _write_text(folder / "gt.yml", "\n".join(gt_lines) + "\n")
        _write_text(folder / "info.yml", "\n".join(info_lines) + "\n")
        for split, train in (("train", True), ("test", False)):
            ids = [f"{scene.image_id:04d}\n" for scene in self.scenes if scene.train == train]
            _write_text(folder / f"{split}.txt", "".join(ids))

    def _write_valid_poses(self):
        for obj in self.objects:
            image_ids = [scene.image_id for scene in self.scenes if obj.object_id in scene.object_ids]
            for k, image_id in enumerate(image_ids):
                _write_text(self._occlusion_dir() / "valid_poses" / obj.name / f"{k}.txt", f"{image_id}\n")

    def _write_models(self):
        models_dir = self.root / "models"
        for obj in self.objects:
            mesh = obj.mesh
            write_ply(models_dir / f"obj_{obj.object_id:02d}.ply", mesh.points, mesh.faces, mesh.colors, mesh.normals)
        lines = []
        for object_id, entry in _models_info(self.objects).items():
            fields = ", ".join(f"{key}: {value:.8f}" for key, value in entry.items())
            lines.append(f"{object_id}: {{{fields}}}")
        _write_text(models_dir / "models_info.yml", "\n".join(lines) + "\n")
        _write_objects_json(models_dir, self.objects)


class BopWriter:
    """Writes the BOP layout: split folders ``train/000000`` and ``test/000000``."""

    def __init__(self, root, objects, camera_matrix, width, height):
        self.root, self.objects, self.camera_matrix = root, objects, camera_matrix
        self.width, self.height = width, height
        self.scenes = []
        for split in ("train", "test"):
            for sub in ("rgb", "depth", "mask", "mask_visib"):
                (self._scene_dir(split) / sub).mkdir(parents=True, exist_ok=True)
        (root / "models").mkdir(parents=True, exist_ok=True)

    def _scene_dir(self, split):
        return self.root / split / f"{BOP_SCENE_ID:06d}"

    def add(self, scene, result):
        folder = self._scene_dir("train" if scene.train else "test")
        _write_bytes(folder / "rgb" / f"{scene.image_id:06d}.png", _png(result.image))
        _write_bytes(folder / "depth" / f"{scene.image_id:06d}.png", _png(_depth_png_values(result.depth)))
        for index in range(len(scene.object_ids)):
            name = f"{scene.image_id:06d}_{index:06d}.png"
            _write_bytes(folder / "mask" / name, _png(result.masks[index].astype(np.uint8) * 255))
            _write_bytes(folder / "mask_visib" / name, _png(result.visible_masks[index].astype(np.uint8) * 255))
        self.scenes.append(scene)

    def finish(self):
        for split, train in (("train", True), ("test", False)):
            self._write_scene_files(self._scene_dir(split), [scene for scene in self.scenes if scene.train == train])
        fx, fy, cx, cy = (
            self.camera_matrix[0, 0],
            self.camera_matrix[1, 1],
            self.camera_matrix[0, 2],
            self.camera_matrix[1, 2],
        )
        camera = {
            "cx": cx,
            "cy": cy,
            "depth_scale": BOP_DEPTH_SCALE,
            "fx": fx,
            "fy": fy,
            "height": self.height,
            "width": self.width,
        }
        _write_text(self.root / "camera.json", json.dumps({k: _plain(v) for k, v in camera.items()}, indent=2) + "\n")
        targets = []
        for scene in self.scenes:
            if scene.train:
                continue
            for object_id in sorted(set(scene.object_ids)):
                count = scene.object_ids.count(object_id)
                targets.append(
                    {"im_id": scene.image_id, "inst_count": count, "obj_id": object_id, "scene_id": BOP_SCENE_ID}
                )
        _write_text(self.root / "test_targets_bop19.json", json.dumps(targets) + "\n")
        self._write_models()

    def _write_scene_files(self, folder, scenes):
        scene_gt, scene_camera, scene_gt_info = {}, {}, {}
        for scene in scenes:
            key = str(scene.image_id)
            scene_gt[key] = [
                {
                    "cam_R_m2c": [_plain(v) for v in scene.rotations[index].reshape(-1)],
                    "cam_t_m2c": [_plain(v) for v in scene.translations[index]],
                    "obj_id": object_id,
                }
                for index, object_id in enumerate(scene.object_ids)
            ]
            scene_camera[key] = {"cam_K": _camera_k_list(self.camera_matrix), "depth_scale": BOP_DEPTH_SCALE}
            scene_gt_info[key] = [
                {
                    "bbox_obj": [int(v) for v in scene.boxes[index]],
                    "bbox_visib": [int(v) for v in scene.visible_boxes[index]],
                    "px_count_all": int(scene.pixel_counts[index]),
                    # The depth image has a value on every silhouette pixel: all are valid.
                    "px_count_valid": int(scene.pixel_counts[index]),
                    "px_count_visib": int(scene.visible_pixel_counts[index]),
                    "visib_fract": float(scene.visible_pixel_counts[index] / scene.pixel_counts[index]),
                }
                for index in range(len(scene.object_ids))
            ]
        for name, content in (("scene_gt", scene_gt), ("scene_camera", scene_camera), ("scene_gt_info", scene_gt_info)):
            _write_text(folder / f"{name}.json", json.dumps(content, indent=1) + "\n")

    def _write_models(self):
        models_dir = self.root / "models"
        lines = []
        for obj in self.objects:
            mesh = obj.mesh
            write_ply(models_dir / f"obj_{obj.object_id:06d}.ply", mesh.points, mesh.faces, mesh.colors, mesh.normals)
        for object_id, entry in _models_info(self.objects).items():
            entry = {key: _plain(value) for key, value in entry.items()}
            obj = next(obj for obj in self.objects if obj.object_id == object_id)
            if obj.symmetric and obj.symmetries is not None:
                entry.update(obj.symmetries)
            elif obj.symmetric:
                entry["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
            lines.append(f'  "{object_id}": {json.dumps(entry)}')
        _write_text(models_dir / "models_info.json", "{\n" + ",\n".join(lines) + "\n}\n")
        _write_objects_json(models_dir, self.objects)


def _depth_png_values(depth):
    """Depth in mm as BOP's uint16 PNG values (``value * BOP_DEPTH_SCALE`` mm)."""
    return np.clip(np.rint(depth / BOP_DEPTH_SCALE), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def _plain(value):
    """A JSON number rounded like the written poses (ints stay ints)."""
    if isinstance(value, (int, np.integer)):
        return int(value)
    return round(float(value), POSE_DECIMALS)
