"""The README's Python snippets run as written, from a scratch folder laid out like the
repository root: `models/` (a link to the committed models) and a small
`data/cheetah-vel/task-3.safetensors` written here."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from helpers import write_small_task

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_the_two_snippets():
    blocks = python_blocks()
    assert len(blocks) == 2
    assert "adapted_policy" in blocks[0] and "load_dataset" in blocks[1]


@pytest.fixture()
def scratch(tmp_path, root, monkeypatch):
    (tmp_path / "models").symlink_to(root / "models", target_is_directory=True)
    write_small_task(tmp_path / "data" / "cheetah-vel" / "task-3.safetensors", 3)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "unused"))
    return tmp_path


def test_model_snippet_runs(scratch, native, monkeypatch, capsys):
    monkeypatch.setenv("MACAW_NATIVE", str(native))
    namespace: dict = {}
    exec(compile(python_blocks()[0], str(README), "exec"), namespace)
    assert namespace["adapted"].act(namespace["obs"]).shape == (4, 6)
    assert len(capsys.readouterr().out.splitlines()) >= 2


def test_minari_snippet_runs(scratch, capsys):
    pytest.importorskip("minari")
    namespace: dict = {}
    exec(compile(python_blocks()[1], str(README), "exec"), namespace)
    assert namespace["ids"] == ["macaw/cheetah-vel-task3-v0"]
    assert os.environ["MINARI_DATASETS_PATH"] == str((scratch / "minari-datasets").resolve())
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and lines[0].startswith("0 (8, 20) (7, 6)")
