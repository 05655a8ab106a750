"""docs/custom_objects.md: the walk-through runs, as scripts/custom_objects.sh, at a tiny scale.

The script renders 2 real LM-O models (24 images), trains 3 steps at input 128, evaluates (ADD(-S)
and BOP19) on the rendered test split and on the real LM-O sample of the same 2 objects, runs inference on 2 rendered images and exports a SavedModel: about 2 minutes on 2
cores. It skips when the LM-O sample is absent. A second test keeps the document and the script
in step: every command of the document is a command of the script.
"""

import json
import os
import pathlib
import re
import subprocess
import sys

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]

SCRIPT = REPO_ROOT / "scripts" / "custom_objects.sh"
DOCUMENT = REPO_ROOT / "docs" / "custom_objects.md"
WALK_THROUGH_SCRIPTS = ("synthesize.py", "debug.py", "train.py", "evaluate.py", "inference.py", "export.py")
SCRIPT_TIMEOUT_S = 600


def _commands(text, prefix):
    """Commands that start with ``prefix`` + one of the walk-through's scripts, continuation lines joined."""
    joined = re.sub(r"\\\n\s*", " ", text)
    pattern = re.compile(rf"^\s*{re.escape(prefix)} ({'|'.join(map(re.escape, WALK_THROUGH_SCRIPTS))})(.*)$", re.MULTILINE)
    return {(script, " ".join(rest.split())) for script, rest in pattern.findall(joined)}


def test_every_documented_command_is_in_the_script():
    documented = _commands(DOCUMENT.read_text(), "python")
    scripted = _commands(SCRIPT.read_text(), '"$PY"')
    assert {script for script, _ in documented} == set(WALK_THROUGH_SCRIPTS)
    assert documented <= scripted, sorted(documented - scripted)


def test_walk_through_script_runs_at_tiny_scale(lmo_sample, tmp_path):
    out = tmp_path / "walk"
    environment = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3", REAL_DATA=str(lmo_sample / "bop"))
    completed = subprocess.run(
        ["bash", str(SCRIPT), sys.executable, str(out), str(lmo_sample / "bop" / "models")],
        cwd=REPO_ROOT, env=environment, capture_output=True, text=True, timeout=SCRIPT_TIMEOUT_S, check=False,
    )  # fmt: skip
    assert completed.returncode == 0, completed.stdout[-3000:] + completed.stderr[-3000:]
    dataset = out / "dataset"
    assert sorted(json.loads((dataset / "models" / "models_info.json").read_text())) == ["1", "9"]
    assert len(list((dataset / "train" / "000000" / "rgb").glob("*.png"))) + len(
        list((dataset / "test" / "000000" / "rgb").glob("*.png"))
    ) == 24
    assert list((out / "debug").glob("*.png"))
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert "ADD(-S)" in evaluation["average"] and "AR" in evaluation["bop19"]
    # REAL_DATA: the real LM-O sample, restricted to the 2 rendered objects, in the same format.
    real = json.loads((out / "evaluation_real.json").read_text())
    assert sorted(real) == sorted(evaluation) and sorted(real["average"]) == sorted(evaluation["average"])
    assert [entry["object_id"] for entry in real["per_object"].values()] == [1, 9]
    assert real["average"]["num_instances"] == 39  # the sample's ape (20) and duck (19) instances
    header = (out / "bop").glob("*.csv").__next__().read_text().splitlines()[0]
    assert header == "scene_id,im_id,obj_id,score,R,t,time"
    detections = (out / "inference" / "detections.jsonl").read_text().splitlines()
    assert len(detections) == 2 and all("translations" in json.loads(line) for line in detections)
    assert (out / "saved_model" / "saved_model.pb").is_file()
    assert "walk-through done" in completed.stdout
