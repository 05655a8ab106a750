"""runtime.predictors: the common predict() contract, the score threshold a predictor applies on top of
an export's own, and the threads each runtime reports it was given."""
import numpy as np
import pytest

from runtime.predictors import ModelLoadError, OnnxPredictor, OpenVinoPredictor, Predictor
from tests.runtime_models import constant_image, tiny_onnx


class _FixedPredictor(Predictor):
    """Returns the same three padded detections for every image (scores 0.9, 0.4, padding)."""

    backend = "test"
    graph_score_threshold = 0.2

    def _run(self, image, camera_parameters):
        batch = image.shape[0]
        return {"boxes:0": np.tile(np.arange(12, dtype=np.float32).reshape(1, 3, 4), (batch, 1, 1)),
                "scores": np.tile([[0.9, 0.4, -1.0]], (batch, 1)), "labels": np.tile([[2.0, 0.0, -1.0]], (batch, 1))}


def test_predict_names_the_outputs_and_applies_the_requested_threshold():
    predictor = _FixedPredictor("fixed", 4)
    image, camera = np.zeros((2, 4, 4, 3)), np.zeros((2, 6))
    outputs = predictor.predict(image, camera)
    assert outputs["labels"].dtype == np.int32 and outputs["labels"].tolist() == [[2, 0, -1]] * 2
    assert outputs["boxes"].shape == (2, 3, 4)  # "boxes:0" (a graph's tensor name) is "boxes"
    predictor.request_score_threshold(0.5)
    assert predictor.effective_score_threshold == 0.5
    outputs = predictor.predict(image, camera)
    assert outputs["labels"].tolist() == [[2, -1, -1]] * 2 and outputs["scores"][0].tolist() == [0.9, -1.0, -1.0]
    np.testing.assert_array_equal(outputs["boxes"][0, 1], 0.0)  # a dropped detection is padding
    predictor.request_score_threshold(None)
    assert predictor.effective_score_threshold == 0.2


def test_a_threshold_below_the_exports_own_is_refused_naming_both():
    predictor = _FixedPredictor("model.onnx", 4)
    with pytest.raises(ModelLoadError, match=r"model.onnx: score threshold 0.1 is below the export's own NMS score "
                                             r"threshold 0.2.*--score-threshold 0.1"):  # fmt: skip
        predictor.request_score_threshold(0.1)
    predictor.request_score_threshold(0.2 - 1e-7)  # float32 and text round trips count as equal


def test_predict_checks_the_input_shapes():
    predictor = _FixedPredictor("fixed", 4)
    with pytest.raises(ValueError, match=r"image must be \(B, S, S, 3\)"):
        predictor.predict(np.zeros((4, 4, 3)), np.zeros((1, 6)))
    with pytest.raises(ValueError, match=r"camera_parameters must be \(2, 6\)"):
        predictor.predict(np.zeros((2, 4, 4, 3)), np.zeros((1, 6)))


@pytest.mark.parametrize("threads", [1, 2])
def test_onnx_and_openvino_report_the_threads_they_were_given(tmp_path, threads):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("openvino")
    path = tiny_onnx(tmp_path / "tiny.onnx")
    image = np.random.default_rng(1).uniform(0, 255, (1, 8, 8, 3)).astype(np.float32)
    camera = np.arange(6, dtype=np.float32)[None]
    onnx_predictor = OnnxPredictor(path, threads=threads)
    openvino_predictor = OpenVinoPredictor(path, threads=threads)  # OpenVINO reads ONNX files too
    assert onnx_predictor.thread_settings()["ort_intra_op"] == threads
    assert onnx_predictor.thread_settings()["ort_inter_op"] == 1
    assert openvino_predictor.thread_settings()["ov_inference_num_threads"] == str(threads)
    for predictor in (onnx_predictor, openvino_predictor):
        outputs = predictor.predict(image, camera)
        np.testing.assert_allclose(outputs["scores"][0, 0], image.mean(), rtol=1e-5)
        np.testing.assert_array_equal(outputs["boxes"][0, 0], [0, 1, 2, 3])
    assert onnx_predictor.graph_score_threshold is None  # an export that records none: unknown
    np.testing.assert_allclose(onnx_predictor.predict(constant_image(0.25), camera)["scores"], [[0.25]])
