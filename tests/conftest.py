"""Shared fixtures. Real-data tests skip cleanly when ../shared/data/lmo_sample is absent."""
import os
import pathlib

import pytest

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
LMO_SAMPLE = pathlib.Path(
    os.environ.get("LMO_SAMPLE", REPO_ROOT.parent / "shared" / "data" / "lmo_sample")
)

ORIGINAL_WEIGHTS = pathlib.Path(
    os.environ.get("ORIGINAL_WEIGHTS", REPO_ROOT.parent / "shared" / "data" / "original_weights")
)


@pytest.fixture(scope="session")
def original_weights_fixture():
    """Folder of the fixture written by the original EfficientPose code, or skip."""
    if not (ORIGINAL_WEIGHTS / "original_phi0_1class.h5").is_file():
        pytest.skip(f"original weights fixture not found at {ORIGINAL_WEIGHTS}")
    return ORIGINAL_WEIGHTS


@pytest.fixture(scope="session")
def lmo_sample():
    """Root of the real Occlusion-Linemod sample, or skip."""
    if not (LMO_SAMPLE / "linemod_preprocessed").is_dir():
        pytest.skip(f"real sample data not found at {LMO_SAMPLE}")
    return LMO_SAMPLE


# `make test` runs the files on two pytest-xdist workers, one file per worker at a time, in
# collection order. The slowest files (measured with --durations on 2 cores) go first, so that the
# two workers finish together instead of one running a long file alone at the end.
SLOWEST_FIRST = (
    "test_evaluate.py", "test_export.py", "test_custom_objects.py", "test_train.py", "test_training_parity.py",
    "test_debug.py", "test_resume.py", "test_cli_errors.py", "test_original_weights.py", "test_inference.py",
    "test_serialization.py",
    "test_gpu_check.py", "test_benchmark.py", "test_model.py",
)  # fmt: skip


def pytest_collection_modifyitems(session, config, items):
    rank = {name: index for index, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
