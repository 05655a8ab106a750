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
