"""Demo scale of docs/custom_objects.md: LM-O models -> synthetic data -> training -> ADD(-S), synthetic and real.

Runs ``SCALE=demo scripts/custom_objects.sh`` (3 LM-O models rendered at 600-800 mm within 30° of a
canonical view, the ``cpu-custom`` recipe: 2800 steps of 2 images at input 256) with REAL_DATA set
to the real LM-O sample, then prints one summary of both evaluations: ADD(-S) per object,
detections, box mAP, translation and rotation errors and the BOP19 AR, with the wall time of each
stage. Not run in CI (45-51 minutes on 2 cores, 2026-12-22):

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_custom_objects.py --out /tmp/custom_bench [--object-ids 8,9,10]
"""

import argparse
import json
import os
import pathlib
import re
import subprocess
import sys

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
LMO_SAMPLE = pathlib.Path(os.environ.get("LMO_SAMPLE", REPO_ROOT.parent / "shared" / "data" / "lmo_sample"))


def summary(path):
    """The headline figures of an evaluate.py --output file."""
    result = json.loads(pathlib.Path(path).read_text())
    average, bop = result["average"], result.get("bop19") or {}
    per_object = {key: round(value["metrics"]["ADD(-S)"], 4) for key, value in result["per_object"].items()}
    return {"ADD(-S)": round(average["ADD(-S)"], 4), "per_object": per_object,
            "detected": f"{average['num_detected']}/{average['num_instances']}", "box_mAP": average.get("mAP"),
            "translation_error_mm": average.get("TranslationErrorMean_in_mm"),
            "rotation_error_deg": average.get("RotationErrorMean_in_degree"),
            "AR": bop.get("AR"), "AR_VSD": bop.get("AR_VSD"), "AR_MSSD": bop.get("AR_MSSD"), "AR_MSPD": bop.get("AR_MSPD")}  # fmt: skip


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="work folder (dataset, snapshots, evaluations, log.txt)")
    parser.add_argument("--object-ids", default="1,5,6", help="the 3 LM-O object ids to render (default: 1,5,6)")
    args = parser.parse_args(argv)
    if not (LMO_SAMPLE / "bop" / "models").is_dir():
        print(f"skipped: no LM-O sample at {LMO_SAMPLE}")
        return None
    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    environment = dict(os.environ, SCALE="demo", OBJECT_IDS=args.object_ids, REAL_DATA=str(LMO_SAMPLE / "bop"),
                       TF_CPP_MIN_LOG_LEVEL="3")  # fmt: skip
    command = ["bash", "scripts/custom_objects.sh", sys.executable, str(out), str(LMO_SAMPLE / "bop" / "models")]
    print("$", " ".join(command), f"(log: {out / 'log.txt'})", flush=True)
    with open(out / "log.txt", "w") as log:
        subprocess.run(command, cwd=REPO_ROOT, env=environment, stdout=log, stderr=subprocess.STDOUT, check=True)
    # The script prints "== STAGE (N s so far)" before each stage: the stage times are the differences.
    marks = re.findall(r"^== (.+) \((\d+)s so far\)$", (out / "log.txt").read_text(), re.MULTILINE)
    total = int(re.findall(r"done in (\d+)s", (out / "log.txt").read_text())[-1])
    ends = [int(seconds) for _, seconds in marks[1:]] + [total]
    seconds = {name: end - int(start) for (name, start), end in zip(marks, ends)}
    report = {"object_ids": args.object_ids, "seconds": seconds,
              "synthetic test split": summary(out / "evaluation.json"),
              "real images": summary(out / "evaluation_real.json")}  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
