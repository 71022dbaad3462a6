"""Fresh rollouts: the demo runs `native eval ... --out DIR` and pairs what it wrote."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import pytest

from macaw_viser import cli
from macaw_viser.sources import DEFAULT_NATIVE, eval_command, native_command, run_eval

FAKE = Path(__file__).resolve().parent / "fake_native.py"
FAKE_CMD = f"{shlex.quote(sys.executable)} {shlex.quote(str(FAKE))}"


@pytest.fixture
def model(tmp_path: Path) -> Path:
    m = tmp_path / "models" / "cheetah-vel" / "model.safetensors"
    m.parent.mkdir(parents=True)
    m.write_bytes(b"stand-in")
    return m


def test_default_command_is_cargo(monkeypatch) -> None:
    monkeypatch.delenv("MACAW_NATIVE", raising=False)
    cmd = eval_command(native_command(None), Path("models/cheetah-vel/model.safetensors"), [2, 7], Path("out"))
    assert shlex.join(cmd) == (
        "cargo run -p native --release -- eval --model models/cheetah-vel/model.safetensors "
        "--tasks 2,7 --out out"
    )
    assert DEFAULT_NATIVE.startswith("cargo run -p native --release")
    monkeypatch.setenv("MACAW_NATIVE", "target/release/native")
    assert native_command(None) == ["target/release/native"]
    assert native_command("/opt/native --models-dir x") == ["/opt/native", "--models-dir", "x"]
    cmd = eval_command(["n"], Path("m"), None, Path("d"), env="ant-dir", rollouts=3)
    assert cmd == ["n", "eval", "--model", "m", "--env", "ant-dir", "--rollouts", "3", "--out", "d"]


def test_run_eval_pairs_the_written_files(model: Path, tmp_path: Path, capfd) -> None:
    pairs = run_eval(model, [3, 6], tmp_path / "rec", native=FAKE_CMD)
    assert [p.key for p in pairs] == ["cheetah-vel task 3", "ant-dir task 6"]
    assert all(p.adapted is not None and p.unadapted is not None for p in pairs)
    out = capfd.readouterr().out
    assert f"eval --model {model} --tasks 3,6 --out {tmp_path / 'rec'}" in out
    # Without --tasks: every pair the command wrote.
    pairs = run_eval(model, None, tmp_path / "rec2", env="cheetah-vel", native=FAKE_CMD)
    # (the stand-in writes task 3 when no tasks are asked for)
    assert [p.key for p in pairs] == ["cheetah-vel task 3"]


def test_run_eval_failures(model: Path, tmp_path: Path, monkeypatch) -> None:
    from macaw_viser.rollout import RolloutError

    with pytest.raises(RolloutError, match="no such model file"):
        run_eval(tmp_path / "nope.safetensors", [3], tmp_path / "r", native=FAKE_CMD)
    with pytest.raises(RolloutError, match=r"cannot run '/no/such/native'.*--native or \$MACAW_NATIVE"):
        run_eval(model, [3], tmp_path / "r", native="/no/such/native")
    monkeypatch.setenv("FAKE_NATIVE_EXIT", "3")
    with pytest.raises(RolloutError, match="native eval failed with exit status 3"):
        run_eval(model, [3], tmp_path / "r", native=FAKE_CMD)
    monkeypatch.delenv("FAKE_NATIVE_EXIT")
    monkeypatch.setenv("FAKE_NATIVE_SKIP", "1")
    with pytest.raises(RolloutError, match=r"wrote no \*-task3-\*.json"):
        run_eval(model, [3], tmp_path / "r", native=FAKE_CMD)


def test_cli_check_and_errors(fixtures: Path, models_dir: Path, tmp_path: Path, capsys) -> None:
    assert cli.main(["check", str(fixtures), "--models-dir", str(models_dir)]) == 0
    assert "cheetah-vel-task3-adapted.json: cheetah-vel task 3, adapted" in capsys.readouterr().out
    cut = tmp_path / "cheetah-vel-task3-adapted.json"
    cut.write_text((fixtures / cut.name).read_text()[:500])
    assert cli.main(["show", str(cut), "--models-dir", str(models_dir), "--port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("macaw-viser: error: ") and "truncated" in err
    assert cli.main(["eval", "--model", str(tmp_path / "none"), "--native", FAKE_CMD]) == 1
    assert "no such model file" in capsys.readouterr().err


def test_cli_eval_passes_one_rollout_by_default(model: Path, tmp_path: Path, monkeypatch, capfd) -> None:
    import macaw_viser.app as app

    shown = {}

    class FakeViewer:
        def __init__(self, pairs, models_dir, **kw):
            shown["pairs"], shown["kw"] = pairs, kw
            self.port = 1234

        def serve_forever(self):
            shown["served"] = True

    monkeypatch.setattr(app, "Viewer", FakeViewer)
    rc = cli.main(["eval", "--model", str(model), "--tasks", "3", "--record", str(tmp_path / "r"),
                   "--native", FAKE_CMD, "--port", "0", "--paused"])
    assert rc == 0 and shown["served"]
    assert [p.key for p in shown["pairs"]] == ["cheetah-vel task 3"]
    assert shown["kw"]["play"] is False
    out = capfd.readouterr().out
    assert "--tasks 3 --rollouts 1 --out" in out
