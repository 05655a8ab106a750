"""Renders a synthetic 6D-pose dataset on disk in the Linemod, Occlusion or BOP layout.

The dataset is the project's embedded default data: procedurally generated, vertex-coloured
meshes (in mm, 50-250 mm across like the Linemod objects) rendered with a vectorised NumPy
z-buffer rasteriser and Lambertian shading over real photographs from ``skimage.data``. The
same seed gives byte-identical files.

Every layout copies the real sample (``../shared/data/lmo_sample``) file for file, so the same
readers read both:

``linemod`` (``Linemod_preprocessed``)::

    models/obj_NN.ply, models/models_info.yml, models/objects.json
    data/NN/rgb/IIII.png, data/NN/mask/IIII.png (255 on the full silhouette),
    data/NN/mask_visib/IIII.png (255 where visible), data/NN/gt.yml, data/NN/info.yml,
    data/NN/train.txt, data/NN/test.txt

``occlusion``: everything of ``linemod`` plus the Occlusion folder ``data/02``::

    data/02/rgb/IIII.png, data/02/merged_masks/IIII.png (each object's ``mask_value`` where it is
    visible), data/02/valid_poses/<name>/<k>.txt, data/02/gt.yml (all objects per image),
    data/02/info.yml, data/02/train.txt, data/02/test.txt

``bop``::

    camera.json, models/obj_0000NN.ply, models/models_info.json, models/objects.json,
    test_targets_bop19.json (the test split),
    train/000000/ and test/000000/, each with rgb/IIIIII.png, depth/IIIIII.png (uint16,
    mm = value * depth_scale of scene_camera.json, 0 on the background),
    mask/IIIIII_KKKKKK.png and mask_visib/IIIIII_KKKKKK.png (K: instance index within the image),
    scene_gt.json, scene_camera.json, scene_gt_info.json

Conventions shared with the readers:

- Every scene shows all objects, so every ``data/NN`` folder holds all images; ``data/NN/gt.yml``
  lists only object NN (the others are unannotated clutter, as in Linemod).
- Object ids follow LM-O (1, 5, 6, 8, 9, 10, 11, 12, then 13, 14, ...) so that id 2 never
  exists and ``data/02`` stays the Occlusion folder, as in the real ``Linemod_preprocessed``.
- ``models/objects.json`` maps each object id to ``{"name", "symmetric", "mask_value"}``:
  the class name (also the ``valid_poses/<name>`` folder), whether the object is rotationally
  symmetric (Linemod's yml has no such field; BOP's ``models_info.json`` carries
  ``symmetries_continuous`` as well) and its value in ``merged_masks``.
- Image ids are 0..N-1 and unique across the train and test splits; ``train.txt``/``test.txt``
  list them as 4-digit ids; in the ``bop`` layout the split chooses the folder (``train/`` or
  ``test/``), scene id 0.
- ``obj_bb``/``bbox_obj``/``bbox_visib`` are ``[x, y, w, h]`` with ``w = x_max - x_min`` over
  the mask pixels, as bop_toolkit computes them; ``cam_R_m2c`` is row-major, ``cam_t_m2c`` in mm.
- The ``bop`` layout alone can hold several instances of one object per image
  (``instances_per_object``); merged masks could not tell them apart.

The work is done by the ``synthesis`` package: ``synthesis.meshes`` (procedural objects),
``synthesis.rasteriser`` (z-buffer, shading), ``synthesis.scenes`` (backgrounds, poses, one image),
``synthesis.writers`` (the layouts) and ``synthesis.dataset`` (the driver). This module is the
command line, and re-exports the names that callers used before the split.

Python: ``synthesize(out_dir, layout, num_objects, num_images, seed, ...)`` writes a dataset and
returns a summary dict; :class:`Synthesizer` does the same one image at a time (``add_image``
returns the :class:`Scene` written, which the tests compare against the readers).

Example:
    >>> summary = synthesize("/tmp/synthetic", layout="occlusion", num_objects=3)  # doctest: +SKIP

Command line::

    python synthesize.py --out DIR [--layout linemod|occlusion|bop] [--num-objects K]
        [--num-images N] [--seed S]
"""

import argparse

# Re-exported: tests, benchmarks and eval/bop_results.py (VSD) import these from ``synthesize``.
from synthesis.dataset import (  # noqa: F401
    LAYOUTS,
    LINEMOD_CAMERA,
    LINEMOD_IMAGE_SIZE,
    Synthesizer,
    camera_matrix_for,
    split_image_ids,
    synthesize,
)
from synthesis.meshes import MAX_OBJECTS, Mesh, SyntheticObject, _box, make_objects  # noqa: F401
from synthesis.rasteriser import RenderResult, render, render_depth  # noqa: F401
from synthesis.scenes import CANONICAL_ROTATION, Scene, mask_box, random_rotations, render_scene  # noqa: F401
from synthesis.writers import BOP_DEPTH_SCALE, BOP_SCENE_ID, OCCLUSION_FOLDER, BopWriter, LinemodWriter  # noqa: F401


def _camera_argument(text):
    try:
        values = [float(value) for value in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"--camera expects fx,fy,cx,cy (four numbers), got {text!r}")
    return tuple(values)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description="Render a synthetic 6D-pose dataset in the Linemod, Occlusion or BOP layout."
    )
    parser.add_argument("--out", required=True, help="output dataset root (created)")
    parser.add_argument("--layout", choices=LAYOUTS, default="linemod", help="on-disk layout (default: linemod)")
    parser.add_argument("--num-objects", type=int, default=3, help="number of distinct objects (default: 3)")
    parser.add_argument("--num-images", type=int, default=20, help="number of images (default: 20)")
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed; the same seed gives identical files (default: 0)"
    )
    parser.add_argument(
        "--train-fraction",
        type=float,
        default=0.15,
        help="share of images in the training split (default: 0.15, as Linemod)",
    )
    parser.add_argument("--width", type=int, default=640, help="image width in pixels (default: 640)")
    parser.add_argument("--height", type=int, default=480, help="image height in pixels (default: 480)")
    parser.add_argument(
        "--camera", type=_camera_argument, default=None,
        help="intrinsics fx,fy,cx,cy in pixels (default: Linemod's 572.4114,573.57043,325.2611,242.04899, scaled to --width/--height)",
    )  # fmt: skip
    parser.add_argument(
        "--instances-per-object",
        type=int,
        default=1,
        help="instances of each object per image; bop layout only (default: 1)",
    )
    parser.add_argument("--min-depth", type=float, default=600.0, help="nearest object depth in mm (default: 600)")
    parser.add_argument("--max-depth", type=float, default=1200.0, help="farthest object depth in mm (default: 1200)")
    parser.add_argument(
        "--occlusion", type=float, default=0.3,
        help="probability in [0, 1] of placing an object next to an earlier one, so that they overlap (default: 0.3)",
    )  # fmt: skip
    parser.add_argument(
        "--min-visible",
        type=float,
        default=0.5,
        help="minimum visible share of every object's silhouette (default: 0.5)",
    )
    parser.add_argument(
        "--max-rotation-deg", type=float, default=None,
        help="rotations within this angle of a canonical view (upright, top visible) instead of uniform "
             "over all rotations (default: all rotations)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    return parser.parse_args(argv)


def main(argv=None):
    """Command-line entry point; returns the summary dict."""
    args = parse_args(argv)
    summary = synthesize(
        args.out,
        layout=args.layout,
        num_objects=args.num_objects,
        num_images=args.num_images,
        seed=args.seed,
        train_fraction=args.train_fraction,
        width=args.width,
        height=args.height,
        camera=args.camera,
        instances_per_object=args.instances_per_object,
        min_depth=args.min_depth,
        max_depth=args.max_depth,
        occlusion=args.occlusion,
        min_visible_fraction=args.min_visible,
        max_rotation_deg=args.max_rotation_deg,
        progress=not args.quiet,
    )
    if not args.quiet:
        _print_summary(summary)
    return summary


def _print_summary(summary):
    print(f"layout {summary['layout']}: {summary['root']}")
    for obj in summary["objects"]:
        flag = " (symmetric)" if obj["symmetric"] else ""
        print(f"  object {obj['id']:2d} {obj['name']:<10s} diameter {obj['diameter']:.1f} mm{flag}")
    print(f"  symmetric ids: {summary['symmetric_ids']}")
    print(f"  images: {summary['num_images']} (train {len(summary['train_ids'])}, test {len(summary['test_ids'])})")
    for name, path in summary["paths"].items():
        print(f"  {name}: {path}")


if __name__ == "__main__":
    main()
