"""A bad model file or output path, on the command line: exit code 1 and one line that names the file
and what is wrong; never a traceback, "unexpected error", or a device or pipe read as an output.

The ONNX and OpenVINO cases run only where onnx / openvino import (they skip cleanly otherwise).
"""
import os
import stat
import subprocess
import sys

import pytest

import synthesize
from tests.conftest import REPO_ROOT
from tests.runtime_models import tiny_onnx


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_model_files")
    dataset = root / "occlusion"
    synthesize.synthesize(dataset, layout="occlusion", num_objects=2, num_images=2, seed=0, train_fraction=0.5,
                          width=160, height=120)  # fmt: skip
    return {"root": root, "dataset": dataset}


@pytest.fixture(scope="module")
def truncated_onnx(files):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    path = tiny_onnx(files["root"] / "complete.onnx")
    data = path.read_bytes()
    cut = files["root"] / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    return cut


@pytest.fixture(scope="module")
def xml_without_bin(files):
    pytest.importorskip("onnx")
    openvino = pytest.importorskip("openvino")
    source = tiny_onnx(files["root"] / "for_openvino.onnx")
    xml = files["root"] / "lone.xml"
    openvino.save_model(openvino.convert_model(str(source)), str(xml))
    (files["root"] / "lone.bin").unlink()
    return xml


def _fails_with_one_line(arguments, named, expected):
    result = subprocess.run([sys.executable, *map(str, arguments)], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=300, check=False)  # fmt: skip
    stderr = result.stderr
    assert result.returncode == 1, (result.returncode, stderr[-3000:])
    assert "Traceback" not in stderr and "unexpected error" not in stderr, stderr[-3000:]
    naming = [line for line in stderr.splitlines() if str(named) in line]
    assert len(naming) == 1, stderr[-3000:]
    assert expected in naming[0], naming[0]
    return naming[0]


def _evaluate(weights, files, *extra):
    return ["evaluate.py", "--weights", weights, *extra, "occlusion", files["dataset"]]


def _inference(weights, files, output):
    return ["inference.py", "--weights", weights, "--input", files["dataset"] / "data" / "02" / "rgb", "--camera",
            "572.4,573.6,325.3,242.0", "--models-info", files["dataset"] / "models" / "models_info.yml", "--output",
            output]  # fmt: skip


def test_evaluate_names_a_truncated_onnx_file(files, truncated_onnx):
    size = truncated_onnx.stat().st_size
    _fails_with_one_line(_evaluate(truncated_onnx, files), truncated_onnx, f"an ONNX model, truncated ({size} bytes")


def test_inference_names_a_truncated_onnx_file(files, truncated_onnx):
    output = files["root"] / "out_onnx"
    _fails_with_one_line(_inference(truncated_onnx, files, output), truncated_onnx, "an ONNX model, truncated")
    assert not output.exists()


def test_evaluate_names_the_missing_bin_of_an_openvino_xml(files, xml_without_bin):
    _fails_with_one_line(_evaluate(xml_without_bin, files), xml_without_bin, "its weights file lone.bin is missing")


def test_inference_names_the_missing_bin_of_an_openvino_xml(files, xml_without_bin):
    output = files["root"] / "out_openvino"
    _fails_with_one_line(_inference(xml_without_bin, files, output), xml_without_bin, "lone.bin is missing")
    assert not output.exists()


def test_evaluate_refuses_a_pipe_as_its_output_without_reading_it(files):
    """Reading it would block for ever (a device such as /dev/full would be read without end)."""
    pipe = files["root"] / "metrics.json"
    os.mkfifo(pipe)
    _fails_with_one_line(_evaluate(files["root"] / "absent.weights.h5", files, "--output", pipe), pipe,
                         "a named pipe (fifo), not a file or folder")  # fmt: skip
    assert stat.S_ISFIFO(os.stat(pipe).st_mode)


@pytest.mark.parametrize("given", ["curve", "curve.png"])
def test_evaluate_plot_without_extension_refuses_the_users_png_before_the_evaluation(files, tmp_path, given):
    """``--plot curve`` writes ``curve.png``: a user's curve.png there is refused before any work, by
    the name that would have been written, and stays byte for byte."""
    user_png = tmp_path / "curve.png"
    user_png.write_bytes(b"\x89PNG\r\n\x1a\n my own figure")
    result = subprocess.run([sys.executable, "evaluate.py", "--weights", str(tmp_path / "absent.weights.h5"), "--plot",
                             str(tmp_path / given), "occlusion", str(files["dataset"])], cwd=REPO_ROOT,
                            capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert f"--plot {user_png}" in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert user_png.read_bytes() == b"\x89PNG\r\n\x1a\n my own figure"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["curve.png"]
