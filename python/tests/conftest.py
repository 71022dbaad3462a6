"""Shared fixtures: repository paths, the committed Cheetah-Vel model, the native binary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from macaw_model.conformance import conformance_batch, find_native, read_batch, run_conformance

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "cheetah-vel" / "model.safetensors"
BATCHES = ROOT / "models" / "cheetah-vel" / "batches"
FIXTURE = ROOT / "web" / "tests" / "fixtures" / "cheetah-vel.expected.json"


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def expected() -> dict:
    """Native actions of the committed model (web/examples/cheetah_reference.rs)."""
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="session")
def model():
    from macaw_model import load_model

    return load_model(MODEL)


@pytest.fixture(scope="session")
def native() -> Path:
    """The native binary ($MACAW_NATIVE, else target/debug/native); skips when neither."""
    exe = find_native(ROOT)
    if exe is None:
        pytest.skip(
            "no native binary: set MACAW_NATIVE or run `cargo build -p native` "
            "(scripts/test-python.sh does)"
        )
    if not exe.is_file():
        pytest.fail(f"MACAW_NATIVE={exe} is not a file")
    return exe


@pytest.fixture(scope="session")
def conformance_task15(native, expected, tmp_path_factory) -> Path:
    """`native conformance` of the committed model on the fixture's task batch."""
    out_dir = tmp_path_factory.mktemp("conformance")
    batch = read_batch(ROOT / expected["batch"])
    batch_file = conformance_batch([batch], out_dir / "batch.safetensors")
    return run_conformance(MODEL, batch_file, out_dir / "out.safetensors", native=native)
