"""runtime.benchmark_report: Table 5's ratios and the side-by-side rows from hand-made runs, their printed
form, and the charts."""
import pytest

from runtime.benchmark_report import (
    KERAS_VARIANTS,
    format_side_by_side,
    format_table5,
    save_plot,
    save_side_by_side_plot,
    side_by_side,
    table5,
)


def _run(backend, variant, median, batch_size=1, precision="f32", objects=2):
    return {"model": "EfficientPose", "backend": backend, "precision": precision, "variant": variant,
            "objects": objects, "batch_size": batch_size, "detections": [objects],
            "end_to_end": {"median": median, "min": median - 1.0, "max": median + 2.0},
            "images_per_s": 1000.0 * batch_size / median, "threads_used": {"tf_intra_op": 2}}


def test_side_by_side_rows_pair_batch_one_with_throughput_and_give_the_keras_ratios():
    runs = [_run("keras", "folded-fixed", 50.0), _run("keras", "folded-free", 65.0), _run("keras", "built-fixed", 60.0),
            _run("keras", "built-free", 78.0), _run("keras", "folded-fixed", 320.0, batch_size=8),
            _run("openvino", "export", 40.0), _run("openvino", "export", 30.0, precision="bf16"),
            _run("openvino", "export", 200.0, batch_size=8), _run("keras", "folded-fixed", 51.0, objects=8)]
    block = side_by_side(runs, 8)
    rows = {(row["backend"], row["precision"], row["variant"]): row for row in block["rows"]}
    assert set(rows) == {("keras", "f32", v) for v in KERAS_VARIANTS} | {
        ("openvino", "f32", "export"), ("openvino", "bf16", "export")}
    assert rows["keras", "f32", "folded-fixed"]["images_per_s_throughput"] == pytest.approx(25.0)  # 8 images / 320 ms
    assert rows["openvino", "f32", "export"]["images_per_s_throughput"] == pytest.approx(40.0)
    assert rows["openvino", "bf16", "export"]["images_per_s_throughput"] is None  # not timed at batch 8
    assert rows["keras", "f32", "built-free"]["median"] == 78.0 and rows["keras", "f32", "built-free"]["max"] == 80.0
    assert block["keras_ratios"] == {"folded_free_over_fixed_batch": pytest.approx(1.3),
                                     "as_built_free_over_fixed_batch": pytest.approx(1.3),
                                     "as_built_over_folded_fixed_batch": pytest.approx(1.2)}
    results = {"side_by_side": block, "settings": {"throughput_batch": 8, "runs": 30, "threads": 2},
               "unavailable": [{"backend": "onnx", "precision": "bf16", "reason": "no bf16 mode"}]}
    printed = format_side_by_side(results)
    assert "onnx        bf16      not available: no bf16 mode" in printed
    assert "keras f32: tf_intra_op=2" in printed and "folded free over fixed batch: 1.300x" in printed


def _stages(median):
    return {stage: {"median": median * share, "min": median * share, "max": median * share}
            for stage, share in (("preprocessing", 0.1), ("network", 0.8), ("end_to_end", 1.0))}


def test_table5_gives_the_papers_ratios():
    runs = [{**_run("keras", "folded-fixed", median, objects=objects), "model": model, **_stages(median),
             "fps": 1000.0 / median}
            for model, objects, median in (("EfficientPose", 1, 40.0), ("EfficientPose", 8, 44.0),
                                           ("EfficientDet", 1, 30.0), ("EfficientDet", 8, 31.0))]  # fmt: skip
    ratios = table5(runs)["keras"]["ratios"]
    assert ratios == {"pose_over_vanilla_single": pytest.approx(40 / 30), "pose_over_vanilla_multi": pytest.approx(44 / 31),
                      "pose_multi_over_single": pytest.approx(1.1), "preprocessing_share_single": pytest.approx(0.1)}
    results = {"table5": table5(runs), "runs": runs, "settings": {"runs": 30, "phi": 0, "throughput_batch": 1},
               "machine": {"cpu": "test CPU", "threads_requested": 2}}
    printed = format_table5(results)
    assert "Table 5 layout, backend keras" in printed and "pose_multi_over_single: 1.100" in printed
    assert "EfficientDet         8" in printed


def test_charts_are_written(tmp_path):
    runs = [{**_run("keras", "folded-fixed", 40.0 + objects, objects=objects), **_stages(40.0 + objects)}
            for objects in (1, 2)]
    results = {"runs": runs, "side_by_side": side_by_side(runs, 1), "machine": {"cpu": "test CPU", "threads_requested": None},
               "settings": {"phi": 0, "throughput_batch": 1}}
    save_plot(results, tmp_path / "curve.png")
    save_side_by_side_plot(results, tmp_path / "bars.png")
    for name in ("curve.png", "bars.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
