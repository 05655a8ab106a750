"""Demo scale of docs/custom_objects.md: LM-O models -> synthetic data -> cpu-demo training -> ADD(-S).

Renders 3 real LM-O models (ape, can, cat) with ``synthesize.py --models`` and easy poses (within
20° of the canonical view, 850-950 mm, the LM-O camera at 640x480), trains φ=0 with the
``cpu-demo`` recipe (at most 11 minutes of training on 2 cores), evaluates on the synthetic test
split, and then evaluates the same model on the real LM-O sample images of the same objects: the
sim-to-real gap, whatever it is. Not run in CI (about 15 minutes):

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_custom_objects.py --out /tmp/custom_bench
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
LMO_SAMPLE = pathlib.Path(os.environ.get("LMO_SAMPLE", REPO_ROOT.parent / "shared" / "data" / "lmo_sample"))
OBJECT_IDS = (1, 5, 6)
SYNTHESIS_OPTIONS = (
    "--num-images", "300", "--train-fraction", "0.9", "--seed", "0", "--min-depth", "850", "--max-depth", "950",
    "--occlusion", "0", "--max-rotation-deg", "20", "--lighting", "varied", "--blur", "1.0", "--noise", "2",
)  # fmt: skip


def _run(arguments, log):
    start = time.perf_counter()
    print("$", " ".join(arguments), flush=True)
    with open(log, "a") as stream:
        subprocess.run(arguments, cwd=REPO_ROOT, check=True, stdout=stream, stderr=subprocess.STDOUT,
                       env=dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3"))  # fmt: skip
    return time.perf_counter() - start


def real_subset(out):
    """The real LM-O sample (BOP layout) restricted to ``OBJECT_IDS``: a model of 3 classes needs
    a reader of the same 3 classes, and the reader refuses instances of unknown objects. Instances
    are renumbered, so their masks are linked under their new index; images are linked."""
    source = LMO_SAMPLE / "bop"
    root = out / "lmo_real_subset"
    (root / "models").mkdir(parents=True, exist_ok=True)
    info = json.loads((source / "models" / "models_info.json").read_text())
    (root / "models" / "models_info.json").write_text(json.dumps({str(i): info[str(i)] for i in OBJECT_IDS}))
    for object_id in OBJECT_IDS:
        _link(root / "models" / f"obj_{object_id:06d}.ply", source / "models" / f"obj_{object_id:06d}.ply")
    _link(root / "camera.json", source / "camera.json")
    targets = [t for t in json.loads((source / "test_targets_bop19.json").read_text()) if t["obj_id"] in OBJECT_IDS]
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    for scene in sorted((source / "test").iterdir()):
        _filtered_scene(scene, root / "test" / scene.name)
    return root


def _filtered_scene(scene, target):
    for sub in ("mask", "mask_visib"):
        (target / sub).mkdir(parents=True, exist_ok=True)
    _link(target / "rgb", scene / "rgb")
    _link(target / "scene_camera.json", scene / "scene_camera.json")
    scene_gt = json.loads((scene / "scene_gt.json").read_text())
    gt_info = json.loads((scene / "scene_gt_info.json").read_text())
    kept_gt, kept_info = {}, {}
    for key, instances in scene_gt.items():
        kept = [k for k, instance in enumerate(instances) if instance["obj_id"] in OBJECT_IDS]
        kept_gt[key] = [instances[k] for k in kept]
        kept_info[key] = [gt_info[key][k] for k in kept]
        for new, old in enumerate(kept):
            for sub in ("mask", "mask_visib"):
                _link(target / sub / f"{int(key):06d}_{new:06d}.png", scene / sub / f"{int(key):06d}_{old:06d}.png")
    (target / "scene_gt.json").write_text(json.dumps(kept_gt))
    (target / "scene_gt_info.json").write_text(json.dumps(kept_info))


def _link(link, target):
    if not link.exists():
        link.symlink_to(target)


def _summary(path):
    result = json.loads(pathlib.Path(path).read_text())
    per_object = {key: round(value["metrics"]["ADD(-S)"], 4) for key, value in result["per_object"].items()}
    bop = result.get("bop19") or {}
    return {"ADD(-S)": round(result["average"]["ADD(-S)"], 4), "per_object": per_object,
            "AR": bop.get("AR"), "AR_MSSD": bop.get("AR_MSSD"), "AR_MSPD": bop.get("AR_MSPD"),
            "AR_VSD": bop.get("AR_VSD"), "detected": f"{result['average']['num_detected']}/{result['average']['num_instances']}"}  # fmt: skip


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="work folder (dataset, snapshots, logs)")
    args = parser.parse_args(argv)
    if not (LMO_SAMPLE / "bop" / "models").is_dir():
        print(f"skipped: no LM-O sample at {LMO_SAMPLE}")
        return None
    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    log, python = out / "log.txt", sys.executable
    data, snapshots = out / "dataset", out / "snapshots"
    seconds = {"synthesize": _run([python, "synthesize.py", "--out", str(data), "--models", str(LMO_SAMPLE / "bop" / "models"),
                                   "--object-ids", ",".join(map(str, OBJECT_IDS)), *SYNTHESIS_OPTIONS, "--quiet"], log)}  # fmt: skip
    seconds["train"] = _run([python, "train.py", "--recipe", "cpu-demo", "--seed", "0", "--verbose", "2",
                             "--snapshot-path", str(snapshots), "--overwrite", "--tensorboard-dir", "", "bop", str(data)],
                            log)  # fmt: skip
    weights = sorted(snapshots.glob("phi_0_bop_best_*.weights.h5")) or [snapshots / "last.weights.h5"]
    figures = {}
    for name, root in (("synthetic test split", data), ("real LM-O sample", real_subset(out))):
        output = out / f"evaluation_{name.split()[0]}.json"
        seconds[f"evaluate {name}"] = _run([python, "evaluate.py", "--weights", str(weights[0]), "--no-progress",
                                            "--output", str(output), "bop", str(root), "--test-split", "test"], log)  # fmt: skip
        figures[name] = _summary(output)
    report = {"weights": str(weights[0]), "seconds": {k: round(v, 1) for k, v in seconds.items()}, "figures": figures}
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
