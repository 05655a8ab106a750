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
    python synthesize.py --out DIR --models DIR_OF_PLY_AND_MODELS_INFO [--object-ids 1,5]
        [--backgrounds DIR] [--lighting varied] [--blur 1.0] [--noise 3]
"""

import argparse
import math
import os
import sys

from core import cli, outputs
from generators.object_models import ModelFileError

# Re-exported: tests, benchmarks and the VSD renders import these from ``synthesize``.
from synthesis.dataset import (  # noqa: F401
    LAYOUTS,
    LIGHTING_MODES,
    LINEMOD_CAMERA,
    LINEMOD_IMAGE_SIZE,
    Synthesizer,
    camera_matrix_for,
    split_image_ids,
    synthesize,
)
from synthesis.meshes import MAX_OBJECTS, Mesh, SyntheticObject, _box, make_objects  # noqa: F401
from synthesis.rasteriser import RenderResult, render, render_depth  # noqa: F401
from synthesis.scenes import (  # noqa: F401
    CANONICAL_ROTATION,
    Scene,
    mask_box,
    random_rotations,
    render_scene,
)
from synthesis.user_models import ModelInputError, load_user_objects  # noqa: F401
from synthesis.writers import (  # noqa: F401
    BOP_DEPTH_SCALE,
    BOP_SCENE_ID,
    OCCLUSION_FOLDER,
    BopWriter,
    LinemodWriter,
)


def _camera_argument(text):
    try:
        values = [float(value) for value in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not all(math.isfinite(value) for value in values):
        raise argparse.ArgumentTypeError(f"--camera expects fx,fy,cx,cy (four numbers), got {text!r}")
    if not (values[0] > 0 and values[1] > 0):
        raise argparse.ArgumentTypeError(f"{text}: the focal lengths fx, fy must be positive (pixels)")
    return tuple(values)


def _id_list(text):
    try:
        return [int(value) for value in text.split(",") if value.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integer ids, got {text!r}") from None


def _color_argument(text):
    try:
        values = [int(value) for value in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(0 <= value <= 255 for value in values):
        raise argparse.ArgumentTypeError(f"--object-color expects R,G,B in [0, 255], got {text!r}")
    return tuple(values)


def _add_dataset_options(parser):
    parser.add_argument("--out", required=True,
                        help="output dataset root; an existing folder that is not a dataset this command wrote is "
                             "refused")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out folder whatever it holds")
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument(
        "--layout", choices=LAYOUTS, default=None,
        help="on-disk layout (default: bop with --models, linemod without)",
    )  # fmt: skip
    parser.add_argument(
        "--num-objects", type=cli.number_in(1, MAX_OBJECTS, int), default=None,
        help="number of distinct procedural objects (default: 3; not with --models, see --object-ids)",
    )  # fmt: skip
    parser.add_argument("--num-images", type=cli.positive_int, default=20, help="number of images (default: 20)")
    parser.add_argument(
        "--seed", type=cli.seed, default=0, help="random seed; the same seed gives identical files (default: 0)"
    )
    parser.add_argument("--train-fraction", type=cli.probability, default=0.15,
                        help="share of images in the training split, in [0, 1] (default: 0.15, as Linemod)")
    parser.add_argument("--width", type=cli.positive_int, default=640, help="image width in pixels (default: 640)")
    parser.add_argument("--height", type=cli.positive_int, default=480, help="image height in pixels (default: 480)")
    parser.add_argument(
        "--camera", type=_camera_argument, default=None,
        help="intrinsics fx,fy,cx,cy in pixels (default: Linemod's 572.4114,573.57043,325.2611,242.04899, scaled to --width/--height)",
    )  # fmt: skip
    parser.add_argument("--instances-per-object", type=cli.positive_int, default=1,
                        help="instances of each object per image; bop layout only (default: 1)")
    parser.add_argument("--min-depth", type=cli.positive_float, default=600.0,
                        help="nearest object depth in mm (default: 600)")
    parser.add_argument("--max-depth", type=cli.positive_float, default=1200.0,
                        help="farthest object depth in mm, at least --min-depth (default: 1200)")
    parser.add_argument(
        "--occlusion", type=cli.probability, default=0.3,
        help="probability in [0, 1] of placing an object next to an earlier one, so that they overlap (default: 0.3)",
    )  # fmt: skip
    parser.add_argument("--min-visible", type=cli.probability, default=0.5,
                        help="minimum visible share of every object's silhouette, in [0, 1] (default: 0.5)")
    parser.add_argument(
        "--max-rotation-deg", type=cli.number_in(0, 180), default=None,
        help="rotations within this angle of a canonical view (upright, top visible) instead of uniform "
             "over all rotations (default: all rotations)",
    )  # fmt: skip


def _add_model_options(parser):
    group = parser.add_argument_group("your own models")
    group.add_argument(
        "--models", default=None, metavar="DIR",
        help="render your models instead of procedural ones: DIR holds BOP's obj_OOOOOO.ply with "
             "models_info.json, or Linemod's obj_NN.ply with models_info.yml (ids, diameters in mm and, "
             "for BOP, symmetries come from that file). Vertex colours are used; textures and UV "
             "coordinates are ignored (bake a texture into vertex colours first, e.g. in MeshLab)",
    )  # fmt: skip
    group.add_argument(
        "--object-ids", type=_id_list, default=None, metavar="ID,ID",
        help="render only these ids of the models_info file (default: all)",
    )  # fmt: skip
    group.add_argument(
        "--symmetric-ids", type=_id_list, default=None, metavar="ID,ID",
        help="exactly these objects are symmetric, overriding the models_info file (default: the file's "
             "symmetries_discrete/continuous; Linemod's yml has none); an id without symmetry fields "
             "gets a continuous one about the model z axis",
    )  # fmt: skip
    group.add_argument(
        "--object-color", type=_color_argument, default=None, metavar="R,G,B",
        help="uniform colour of models without vertex colours (default: 180,180,180)",
    )  # fmt: skip
    group.add_argument(
        "--model-scale", type=cli.positive_float, default=1.0,
        help="factor on the model coordinates and diameters; 1000 turns a model in metres into mm (default: 1)",
    )  # fmt: skip


def _add_photo_options(parser):
    group = parser.add_argument_group("backgrounds and photo realism")
    group.add_argument(
        "--backgrounds", default=None, metavar="DIR",
        help="your own photos as backgrounds (any size; random crops resized to the image) instead of "
             "the photographs bundled with scikit-image",
    )  # fmt: skip
    group.add_argument(
        "--lighting", choices=LIGHTING_MODES, default="standard",
        help="standard: a random light towards the camera side; varied: any direction facing the "
             "camera, a wider ambient range and an intensity factor per image (default: standard)",
    )  # fmt: skip
    group.add_argument(
        "--blur", type=cli.non_negative_float, default=0.0, metavar="SIGMA",
        help="Gaussian blur with a random sigma in [0, SIGMA] px per image (default: 0, none)",
    )  # fmt: skip
    group.add_argument(
        "--noise", type=cli.non_negative_float, default=0.0, metavar="STD",
        help="Gaussian sensor noise of this std in grey levels, 0-255 (default: 0, none)",
    )  # fmt: skip


def parse_args(argv=None):
    parser = cli.ArgumentParser(
        description="Render a synthetic 6D-pose dataset in the Linemod, Occlusion or BOP layout, from "
        "procedural objects or your own PLY models."
    )
    _add_dataset_options(parser)
    _add_model_options(parser)
    _add_photo_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    args = parser.parse_args(argv)
    if args.min_depth > args.max_depth:
        parser.error(f"--min-depth {args.min_depth:g} is beyond --max-depth {args.max_depth:g}")
    if args.instances_per_object > 1 and (args.layout or ("bop" if args.models else "linemod")) != "bop":
        parser.error("--instances-per-object above 1 needs --layout bop: the Linemod files cannot tell instances apart")
    if args.models is not None and args.num_objects is not None:
        parser.error("--num-objects is for procedural objects; with --models choose them with --object-ids")
    if args.models is None:
        for option in ("object_ids", "symmetric_ids", "object_color"):
            if getattr(args, option) is not None:
                parser.error(f"--{option.replace('_', '-')} needs --models")
    return args


def main(argv=None):
    """Command-line entry point; returns the summary dict.

    Errors in the user's files (a model, a models_info file, a background folder) end the
    program with one line that names the file.
    """
    args = parse_args(argv)
    try:
        outputs.check_output(args.out, is_previous_dataset, args.overwrite, option="--out")
        # Rendered beside the target and moved into place when complete: a failed run keeps the old data.
        with outputs.atomic_output(args.out, is_previous_dataset, args.overwrite, option="--out") as staged:
            summary = synthesize(staged, progress=not args.quiet, **_synthesize_options(args))
    except (ModelFileError, ValueError, FileNotFoundError, RuntimeError) as error:
        print(f"synthesize.py: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    summary = _moved(summary, staged, os.path.abspath(args.out))
    if not args.quiet:
        _print_summary(summary)
    return summary


def is_previous_dataset(path):
    """A dataset this command wrote: a ``models/`` folder with Linemod's ``data/`` or BOP's ``camera.json``."""
    return os.path.isdir(os.path.join(path, "models")) and (
        os.path.isdir(os.path.join(path, "data")) or os.path.isfile(os.path.join(path, "camera.json"))
    )


def _moved(value, staged, final):
    """``value`` (the summary) with every path under the staging folder pointing at the final one."""
    if isinstance(value, dict):
        return {key: _moved(item, staged, final) for key, item in value.items()}
    if isinstance(value, list):
        return [_moved(item, staged, final) for item in value]
    if isinstance(value, str) and value.startswith(staged):
        return final + value[len(staged):]
    return value


def _synthesize_options(args):
    return {
        "layout": args.layout,
        "num_objects": 3 if args.num_objects is None else args.num_objects,
        "num_images": args.num_images,
        "seed": args.seed,
        "train_fraction": args.train_fraction,
        "width": args.width,
        "height": args.height,
        "camera": args.camera,
        "instances_per_object": args.instances_per_object,
        "min_depth": args.min_depth,
        "max_depth": args.max_depth,
        "occlusion": args.occlusion,
        "min_visible_fraction": args.min_visible,
        "max_rotation_deg": args.max_rotation_deg,
        "models_dir": args.models,
        "object_ids": args.object_ids,
        "symmetric_ids": args.symmetric_ids,
        "object_color": args.object_color,
        "model_scale": args.model_scale,
        "backgrounds_dir": args.backgrounds,
        "lighting": args.lighting,
        "blur": args.blur,
        "noise": args.noise,
    }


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
    cli.run(main)
