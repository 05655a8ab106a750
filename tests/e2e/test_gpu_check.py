"""scripts/gpu_check.sh in its dry mode (no GPU here): the command works and its JSON has every section."""
import json
import math
import subprocess
import sys

import pytest

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    import tensorflow as tf

    if tf.config.list_physical_devices("GPU"):
        pytest.skip("a GPU is present: the dry mode is what CPU-only CI runs")
    out = tmp_path_factory.mktemp("gpu_check")
    completed = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh"), str(out)], cwd=REPO,
                               env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin", "TF_CPP_MIN_LOG_LEVEL": "3"},
                               capture_output=True, text=True, timeout=300, check=False)
    assert completed.returncode == 0, completed.stdout[-2000:] + completed.stderr[-2000:]
    return json.loads((out / "gpu_check.json").read_text()), (out / "gpu_check.log").read_text()


def test_dry_mode_json_has_every_section_with_sane_values(dry_run):
    result, log = dry_run
    assert result["mode"] == "dry" and result["device"]["gpus"] == []
    assert result["settings"]["input_size"] == 128 and result["settings"]["train_steps"] == 2
    assert result["paper_2080ti_ms"] == {"network": 28.2, "end_to_end": 36.4}
    rows = {(row["model"], row["backend"], row["objects"]): row for row in result["table5"]["rows"]}
    assert set(rows) == {("EfficientPose", "keras", 1)}
    for row in rows.values():
        assert row["detections"] == [1]
        assert 0 < row["network_ms"]["median"] <= row["end_to_end_ms"]["median"]
    share = result["table5"]["ratios"]["keras"]["preprocessing_share_single"]
    assert 0 < share < 1
    training = {(entry["batch_size"], entry["policy"]): entry for entry in result["training"]}
    assert set(training) == {(1, "float32"), (2, "mixed_float16")}
    for entry in training.values():
        assert entry["peak_gpu_memory_mib"] is None  # no GPU: no memory figure rather than a made-up one
        # Both policies train (the decoding layers stay float32 under mixed_float16).
        assert entry["error"] is None, entry["error"]
        assert entry["steps_per_s"] > 0 and math.isfinite(entry["loss"])
    loss = result["xla"]["loss"]
    assert loss["status"] in ("works", "fails", "differs") and math.isfinite(loss["graph_loss"])
    if loss["status"] == "works":
        assert loss["xla_loss"] == pytest.approx(loss["graph_loss"], rel=1e-4)
    assert "mode: dry" in log and "training batch 2 mixed_float16" in log
