from __future__ import annotations

import shutil
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures"
REPO = HERE.parents[2]
MODELS = REPO / "models" / "mjcf"


@pytest.fixture(scope="session")
def fixtures() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def models_dir() -> Path:
    assert (MODELS / "half_cheetah.xml").is_file(), f"MJCF models not found in {MODELS}"
    return MODELS


@pytest.fixture
def copy_fixture(tmp_path: Path):
    """Copies a fixture file into a temporary folder (optionally under another name)."""

    def copy(name: str, as_name: str | None = None) -> Path:
        dst = tmp_path / (as_name or name)
        shutil.copy(FIXTURES / name, dst)
        return dst

    return copy
