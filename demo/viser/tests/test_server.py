"""The viser application on a loopback port: it answers HTTP and websocket, plays, stops."""

from __future__ import annotations

import asyncio
import urllib.request
from pathlib import Path

import pytest
import viser
import websockets.asyncio.client

from macaw_viser.app import Viewer
from macaw_viser.sources import collect


@pytest.fixture(scope="module")
def viewer(fixtures: Path, models_dir: Path):
    v = Viewer(collect([fixtures]), models_dir, host="127.0.0.1", port=0, play=False, verbose=False)
    yield v
    v.close()


def test_http_answers(viewer: Viewer) -> None:
    assert viewer.port > 0
    with urllib.request.urlopen(f"http://127.0.0.1:{viewer.port}/", timeout=10) as resp:
        assert resp.status == 200
        assert b"<html" in resp.read().lower()


def test_websocket_sends_the_scene(viewer: Viewer) -> None:
    async def first_message() -> bytes:
        async with websockets.asyncio.client.connect(
            f"ws://127.0.0.1:{viewer.port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            open_timeout=10,
        ) as ws:
            return await asyncio.wait_for(ws.recv(), timeout=10)

    msg = asyncio.run(first_message())
    assert len(msg) > 0


def test_pairs_side_by_side_and_timeline(viewer: Viewer) -> None:
    viewer.load("cheetah-vel task 3")
    roles = [v.rollout.role for v in viewer.views]
    assert roles == ["unadapted", "adapted"]
    ys = [v.offset[1] for v in viewer.views]
    assert ys[0] > 0 > ys[1] and ys[0] == pytest.approx(-ys[1])
    assert viewer.frames == 21 and viewer.slider.max == 20
    viewer.slider.value = 7  # scrubbing the timeline shows that state
    assert viewer.frame == 7 and all(v.frame == 7 for v in viewer.views)
    assert "step **7**" in viewer.readout.content
    # The reward plot: steps, then one series per rollout.
    x, *ys_plot = viewer.plot.data
    assert len(x) == 20 and len(ys_plot) == 2
    assert list(ys_plot[1]) == pytest.approx(list(viewer.views[1].rollout.rewards))
    assert "0.300 m/s" in viewer.info.content


def test_playback_loops_and_stops(viewer: Viewer) -> None:
    viewer.load("walker-params task 2")  # 11 and 5 steps: the shorter one holds its end
    viewer.set_frame(viewer.frames - 1)
    assert viewer.views[1].frame == 5
    viewer.loop.value = True
    viewer.set_playing(True)
    viewer.tick()
    assert viewer.frame == 0 and viewer.playing
    viewer.set_frame(viewer.frames - 1)
    viewer.loop.value = False
    viewer.tick()
    assert viewer.frame == viewer.frames - 1 and not viewer.playing
    assert viewer.play_button.label == "Play"


def test_playback_thread_advances(viewer: Viewer) -> None:
    import time

    viewer.load("cheetah-vel task 3")
    viewer.speed.value = 4.0
    viewer.loop.value = True
    viewer.set_playing(True)
    viewer.start()
    deadline = time.monotonic() + 5.0
    while viewer.frame < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    viewer.set_playing(False)
    assert viewer.frame >= 3


def test_server_stops(fixtures: Path, models_dir: Path) -> None:
    v = Viewer(collect([fixtures], task=3), models_dir, host="127.0.0.1", port=0, play=False, verbose=False)
    port = v.port
    urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).close()
    v.close()
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)


def test_camera_follow_shifts_the_world(viewer: Viewer) -> None:
    import numpy as np

    viewer.load("cheetah-vel task 3")
    viewer.follow.value = True
    viewer.set_frame(viewer.frames - 1)
    moved = np.mean([v.world_position(viewer.frame) - v.world_position(0) for v in viewer.views], axis=0)
    np.testing.assert_allclose(viewer.world.position, [-moved[0], -moved[1], 0.0], atol=1e-12)
    viewer.follow.value = False
    np.testing.assert_allclose(viewer.world.position, [0.0, 0.0, 0.0])
    assert all(v.root.name.startswith("/world/") for v in viewer.views)
